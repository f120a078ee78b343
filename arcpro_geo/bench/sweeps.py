"""The paper's Figure 6 analysis: HD against point count, incompleteness and noise.

Each sweep fixes one augmentation parameter of the held-out synthetic set (the others keep the
paper's random ranges) and measures every method on the same buildings at every value. HD is
normalised by the *reference's* unit-cube scale (``QualitySettings(scale_by="reference")``), not
by the corrupted input's: dropping half of a building's points shrinks the input's extent, and
dividing by it would inflate the distance by the corruption itself. Each setting is run for
several seeds (independent sets of buildings); a point of the sweep is the mean over seeds of
the per-seed means, with the standard deviation across seeds and the per-seed values kept.
The buildings of one seed are the same at every value (their programs are), only their point
clouds change.
"""
from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path
from typing import Callable, Sequence

import numpy as np

from arcpro_geo.bench.cases import load_cases
from arcpro_geo.bench.quality import QualitySettings, environment, run_quality

DEFAULT_SEEDS = (0, 1, 2)

#: name -> (SynthConfig field, values, x-axis label, value -> override)
SWEEPS: dict[str, tuple[str, tuple[float, ...], str, Callable]] = {
    "points": ("n_points", (200, 500, 1000, 1500, 2000), "number of input points",
               lambda v: (int(v), int(v))),
    "incompleteness": ("incomplete_ratio", (0.0, 0.1, 0.3, 0.5, 0.7), "incompleteness ratio (share dropped)",
                       lambda v: (float(v), float(v))),
    "noise": ("noise_scale", (0.0, 0.01, 0.02, 0.04, 0.08), "noise scale (fraction of the extent)",
              lambda v: float(v)),
}


@dataclass(frozen=True)
class SweepResult:
    name: str
    label: str
    values: tuple[float, ...]
    methods: tuple[str, ...]
    n_buildings: int           # per seed
    seeds: tuple[int, ...]
    points: tuple[dict, ...]   # one per (value, method): means over seeds, spreads, per-seed values
    settings: dict | None = None
    command: str | None = None
    environment: dict | None = None
    model: dict | None = None

    def to_json(self) -> dict:
        return {"kind": "sweep", "command": self.command, "name": self.name, "label": self.label,
                "values": list(self.values), "methods": list(self.methods), "n_buildings": self.n_buildings,
                "seeds": list(self.seeds), "settings": self.settings, "model": self.model,
                "environment": self.environment, "points": list(self.points)}


def sweep_command(name: str, methods: Sequence[str], n_buildings: int, seeds: Sequence[int],
                  model_path: str | None = None) -> str:
    cmd = (f"arcpro bench sweep --name {name} --buildings {n_buildings} --methods {','.join(methods)} "
           f"--seeds {','.join(str(s) for s in seeds)}")
    return cmd + (f" --model {model_path}" if model_path is not None else "")


def _spread(per_seed: list) -> tuple[float | None, float | None]:
    v = [x for x in per_seed if x is not None]
    if not v:
        return None, None
    return float(np.mean(v)), (float(np.std(v, ddof=1)) if len(v) > 1 else 0.0)


def run_sweep(name: str, methods: Sequence[str], predictor=None, n_buildings: int = 12,
              values: Sequence[float] | None = None, settings: QualitySettings = QualitySettings(lfd_limit=0),
              seeds: Sequence[int] = DEFAULT_SEEDS, log: Callable[[str], None] | None = None,
              model_info: dict | None = None, command: str | None = None) -> SweepResult:
    if name not in SWEEPS:
        raise ValueError(f"unknown sweep {name!r}; known: {', '.join(SWEEPS)}")
    if not seeds:
        raise ValueError("a sweep needs at least one seed")
    field, default_values, label, as_override = SWEEPS[name]
    values = tuple(values) if values is not None else default_values
    settings = QualitySettings(**{**settings.__dict__, "lfd_limit": 0, "scale_by": "reference"})
    out = []
    for v in values:
        per: dict[str, list[dict]] = {}
        for seed in seeds:
            cases, spec = load_cases("synthetic", limit=n_buildings, seed=seed, synth_overrides={field: as_override(v)})
            res = run_quality("synthetic", methods, predictor, None,
                              settings=QualitySettings(**{**settings.__dict__, "seed": seed}), cases=cases, spec=spec)
            for row in res.rows:
                if row["group"] == "all":
                    per.setdefault(row["method"], []).append(row)
        for m, rows in per.items():
            point = {"value": v, "method": m, "n": int(sum(r["n"] for r in rows)), "n_seeds": len(rows)}
            for key in ("hd_unit", "hd_sq_unit", "success_rate"):
                mean, sd = _spread([r[key] for r in rows])
                point[key], point[f"{key}_sd"] = mean, sd
                point[f"{key}_per_seed"] = [r[key] for r in rows]
            out.append(point)
        if log:
            log(f"  {name} = {v}: " + ", ".join(f"{p['method']} {p['hd_unit']:.4f} ± {p['hd_unit_sd']:.4f}"
                                                  for p in out[-len(per):] if p["hd_unit"] is not None))
    ran = tuple(dict.fromkeys(p["method"] for p in out))
    return SweepResult(name, label, values, ran, n_buildings, tuple(seeds), tuple(out),
                       settings={k: getattr(settings, k) for k in ("samples", "scale_by", "batch_size")},
                       command=command, environment=environment(), model=model_info)


def plot_sweep(result, path: str | Path) -> Path:
    """Two panels (linear HD, HD²) of mean unit-cube distance against the swept value."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    d = result if isinstance(result, dict) else result.to_json()
    fig, axes = plt.subplots(1, 2, figsize=(10, 4))
    for ax, key, title in ((axes[0], "hd_unit", "Hausdorff distance (linear, unit cube)"),
                           (axes[1], "hd_sq_unit", "HD² (unit cube)")):
        for m in d["methods"]:
            pts = [(p["value"], p[key], p.get(f"{key}_sd") or 0.0) for p in d["points"]
                   if p["method"] == m and p[key] is not None]
            if pts:
                x, y, e = zip(*pts)
                ax.errorbar(x, y, yerr=e, marker="o", capsize=3, label=m)
        ax.set_xlabel(d["label"])
        ax.set_title(title)
        ax.grid(alpha=0.3)
    axes[0].legend(fontsize=8)
    fig.suptitle(f"HD vs {d['name']}: {d['n_buildings']} held-out synthetic buildings x {len(d['seeds'])} seeds "
                 "per value (mean, error bar = sd across seeds)")
    fig.tight_layout()
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def write_sweep(result, out_dir: str | Path, image_dir: str | Path | None = None) -> dict[str, Path]:
    from arcpro_geo.bench.report import _atomic_write

    d = result if isinstance(result, dict) else result.to_json()
    out = Path(out_dir)
    paths = {"json": out / f"sweep_{d['name']}.json"}
    _atomic_write(paths["json"], json.dumps(d, indent=1) + "\n")
    paths["png"] = plot_sweep(d, Path(image_dir or out) / f"bench_sweep_{d['name']}.png")
    return paths


def sweep_markdown(result) -> str:
    """Mean ± standard deviation across seeds of HD (linear), HD² and R_s per value and method."""
    d = result if isinstance(result, dict) else result.to_json()
    methods = d["methods"]
    lines = [f"| {d['label']} | " + " | ".join(f"{m} HD / HD² / R_s" for m in methods) + " |",
             "|---|" + "---|" * len(methods)]
    for v in d["values"]:
        cells = []
        for m in methods:
            p = next((p for p in d["points"] if p["value"] == v and p["method"] == m), None)
            if p is None or p["hd_unit"] is None:
                cells.append("–")
            else:
                cells.append(f"{p['hd_unit']:.4f} ± {p['hd_unit_sd']:.4f} / {p['hd_sq_unit']:.4f} ± "
                             f"{p['hd_sq_unit_sd']:.4f} / {100 * p['success_rate']:.0f}%")
        lines.append(f"| {v:g} | " + " | ".join(cells) + " |")
    return "\n".join(lines)
