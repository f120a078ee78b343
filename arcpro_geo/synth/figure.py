"""A picture of synthetic samples: point clouds with their programs' prism outlines (matplotlib).

    python -m arcpro_geo.synth.figure docs/images/synthesis_examples.png [--preset paper]
    python -m arcpro_geo.synth.figure docs/images/synthesis_roofs.png --roofed

One panel per tree mode (the first seeds that produced it) plus one panel per preset, each
showing the points coloured by height and the layer solids (roofs included) as black edges;
``--roofed`` renders compiled synthetic buildings with pitched roofs instead.
"""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

from .config import MODE_NAMES, preset
from .sample import Sample, make_sample


def _prism_edges(program):
    """Polylines of every layer's solid: bottom ring, eave ring or roof edges, vertical corners."""
    base = program.base_z()
    for layer in program.layers:
        xy = np.asarray(layer.contour + (layer.contour[0],))
        z0, z1 = base[layer.name], base[layer.name] + layer.h
        yield xy[:, 0], xy[:, 1], np.full(len(xy), z0)
        if not layer.pitched:
            yield xy[:, 0], xy[:, 1], np.full(len(xy), z1)
            for x, y in layer.contour:
                yield np.array([x, x]), np.array([y, y]), np.array([z0, z1])
            continue
        from ..compiler.roofs import roof_shape

        o = np.asarray(layer.contour[0])
        shape = roof_shape(np.asarray(layer.contour) - o, layer.roof)
        pts = shape.points + o
        for _, ring in shape.regions:
            ids = list(ring) + [ring[0]]
            yield pts[ids, 0], pts[ids, 1], z1 + shape.height[ids]
        for k, (x, y) in enumerate(layer.contour):
            yield np.array([x, x]), np.array([y, y]), np.array([z0, z1 + shape.height[k]])


def _panel(ax, sample: Sample, title: str) -> None:
    p = sample.points
    ax.scatter(p[:, 0], p[:, 1], p[:, 2], c=p[:, 2], s=1.5, cmap="viridis", depthshade=False, linewidths=0)
    for x, y, z in _prism_edges(sample.program):
        ax.plot(x, y, z, color="black", lw=0.5, alpha=0.7)
    lo, hi = p.min(axis=0), p.max(axis=0)
    mid, half = (lo + hi) / 2, (hi - lo).max() / 2
    ax.set_xlim(mid[0] - half, mid[0] + half)
    ax.set_ylim(mid[1] - half, mid[1] + half)
    ax.set_zlim(mid[2] - half, mid[2] + half)
    ax.set_box_aspect((1, 1, 1))
    ax.set_axis_off()
    ax.set_title(title, fontsize=8)


def pick_samples(per_mode: int = 2, seed0: int = 0) -> list[tuple[Sample, str]]:
    """The first ``per_mode`` seeds of each mode (paper preset), then one airborne and one SfM."""
    cfg = preset("paper")
    found: dict[str, list[Sample]] = {m: [] for m in MODE_NAMES}
    seed = seed0
    while any(len(v) < per_mode for v in found.values()) and seed < seed0 + 2000:
        s = make_sample(seed, cfg)
        if len(found[s.mode]) < per_mode:
            found[s.mode].append(s)
        seed += 1
    out = [(s, f"{s.mode} (seed {s.seed}, {len(s.program.layers)} layers, N={len(s.points)})")
           for m in MODE_NAMES for s in found[m]]
    for name, seed in (("airborne", seed0 + 3), ("sfm", seed0 + 5)):
        s = make_sample(seed, preset(name, ground_prob=1.0, outlier_prob=1.0) if name == "sfm" else preset(name))
        out.append((s, f"{name} preset: {s.mode} (seed {s.seed}, N={len(s.points)})"))
    return out


def render_examples(path, per_mode: int = 2, seed0: int = 0, cols: int = 4) -> Path:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    items = pick_samples(per_mode, seed0)
    rows = (len(items) + cols - 1) // cols
    fig = plt.figure(figsize=(3.2 * cols, 3.0 * rows), dpi=110)
    for k, (sample, title) in enumerate(items):
        ax = fig.add_subplot(rows, cols, k + 1, projection="3d")
        ax.view_init(elev=28, azim=-60 + 17 * k)
        _panel(ax, sample, title)
    fig.tight_layout()
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path)
    plt.close(fig)
    return path


def render_roofed(path, count: int = 9, seed0: int = 0, cols: int = 3) -> Path:
    """The first ``count`` synthesised buildings with a pitched roof, compiled and rendered side by
    side (pyvista): the roofs as the compiler builds them."""
    from ..compiler import compile_program
    from ..compiler.render import render_models
    from .trees import synth_program

    found, seed = [], seed0
    while len(found) < count and seed < seed0 + 5000:
        program, _ = synth_program(np.random.default_rng(seed))
        seed += 1
        if any(l.pitched for l in program.layers) and program.max_height <= 25:
            found.append((seed - 1, program))
    boxes = [np.concatenate([np.asarray(l.contour) for l in p.layers]) for _, p in found]
    step = max(float(np.ptp(b, axis=0).max()) for b in boxes) + 6.0
    models = []
    for slot, ((s, program), xy) in enumerate(zip(found, boxes)):
        centre = 0.5 * (xy.min(axis=0) + xy.max(axis=0))
        dx, dy = (slot % cols) * step - centre[0], -(slot // cols) * step - centre[1]
        models.append(compile_program(program.affine(1.0, dx, dy, -program.ground_z), str(s)))
    return render_models(models, path, window_size=(1400, 1100))


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("output", type=Path)
    ap.add_argument("--per-mode", type=int, default=2)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--roofed", action="store_true", help="compiled buildings with pitched roofs instead")
    args = ap.parse_args(argv)
    if args.roofed:
        print(render_roofed(args.output, seed0=args.seed))
        return 0
    print(render_examples(args.output, args.per_mode, args.seed))
    return 0


if __name__ == "__main__":
    sys.exit(main())
