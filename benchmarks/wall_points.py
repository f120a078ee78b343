"""What the wall points of a points-only cloud cost the fitted roofs, and what the outline costs.

    python benchmarks/wall_points.py [--dataset denhaag] [--limit 100] -o docs/bench/wall_points.json

The paper's points-only protocol samples a building's whole surface (``arcpro bench quality``'s
cases, seed 0): its walls as well as its roofs. The fitted roofs (``outline_fit.fitted_roofs``,
what ``arcpro predict`` keeps on most buildings) fit roof heights; a wall point is, to them, a
point of a lower roof along the outline. The parts fit's facade rule (``parts_fit.facade_points``:
a point under a higher one within about a metre) was made for airborne scans and catches only
part of a sparse cloud's wall points. Here, per building, the fitted roofs on two outlines (the
reference's own ground outline, as a footprint file would give it, and the cloud's concave outline,
``cloud_outline``, from every point) are fitted to the points:

* ``all points``: as the code does now;
* ``walls known``: without the points whose nearest reference face is a wall (an oracle: what a
  perfect wall detector would give, the bound of this lever);
* ``walls by PCA``: without the points whose 8 nearest neighbours (3D) span a plane within about
  17 degrees of vertical (a detector that needs no reference).

Each scored by the benchmark's Hausdorff distance (unit cube), flat and pitched roofs apart, with
the share of the wall points each detector finds and of the other points it drops.
"""
from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

#: A point whose neighbourhood's plane has a normal with a vertical component below this is a wall.
PCA_NORMAL_Z = 0.3
PCA_NEIGHBOURS = 8


def pca_walls(pts: np.ndarray, k: int = PCA_NEIGHBOURS, nz: float = PCA_NORMAL_Z) -> np.ndarray:
    """(N,) bool: the points whose ``k`` nearest neighbours' best plane is near vertical."""
    from scipy.spatial import cKDTree

    if len(pts) <= k:
        return np.zeros(len(pts), dtype=bool)
    _, idx = cKDTree(pts).query(pts, k=k + 1)
    nb = pts[idx] - pts[idx].mean(axis=1, keepdims=True)
    _, vec = np.linalg.eigh(np.einsum("nki,nkj->nij", nb, nb))
    return np.abs(vec[:, 2, 0]) < nz  # the z of the smallest eigenvector: the plane's normal


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--dataset", default="denhaag", choices=("denhaag", "rotterdam"))
    ap.add_argument("--limit", type=int, default=100)
    ap.add_argument("-o", "--out", type=Path, default=None)
    args = ap.parse_args()

    import trimesh

    from arcpro_geo.bench.cases import load_cases
    from arcpro_geo.bench.methods import Prediction
    from arcpro_geo.bench.quality import QualitySettings, environment, score_case
    from arcpro_geo.compiler import CompileError, compile_program
    from arcpro_geo.refine.outline import simplify_outline
    from arcpro_geo.refine.outline_fit import MIN_OUTLINE_POINTS, cloud_outline, fitted_roofs

    t0 = time.perf_counter()
    cases, _ = load_cases(args.dataset, limit=args.limit, seed=0)
    settings = QualitySettings()
    outlines = {"reference outline": lambda c, g: simplify_outline(c.footprint),
                "cloud outline": lambda c, g: cloud_outline(c.points_m, g)}
    detectors = ("all points", "walls known", "walls by PCA")
    hd: dict[tuple, dict[str, list]] = {(o, d): {"flat": [], "pitched": []} for o in outlines for d in detectors}
    found = {d: [] for d in detectors}
    for c in cases:
        g = float(c.ground_z if c.ground_z is not None else c.points_m[:, 2].min())
        _, _, tri = trimesh.proximity.closest_point(c.reference, c.points_m)
        truth = np.abs(np.asarray(c.reference.face_normals)[tri][:, 2]) < 0.1
        masks = {"all points": np.zeros(len(c.points_m), dtype=bool), "walls known": truth,
                 "walls by PCA": pca_walls(c.points_m)}
        for d, wall in masks.items():
            found[d].append((float((wall & truth).sum() / max(truth.sum(), 1)),
                             float((wall & ~truth).sum() / max((~truth).sum(), 1))))
            pts = c.points_m[~wall] if (~wall).sum() >= MIN_OUTLINE_POINTS else c.points_m
            for o, ring in outlines.items():
                got = fitted_roofs(pts, ring(c, g), g)
                try:
                    mesh = None if got is None else compile_program(got[0]).to_trimesh()
                except CompileError:
                    mesh = None
                h = None if mesh is None else score_case(c, "x", Prediction(mesh, None, 0.0), settings)["hd_unit"]
                hd[(o, d)][c.group].append(h)
    rows = []
    for (o, d), groups in hd.items():
        row = {"outline": o, "points": d}
        for name, values in (*groups.items(), ("all", groups["flat"] + groups["pitched"])):
            ok = [v for v in values if v is not None]
            row[f"{name}_n"] = len(values)
            row[f"{name}_hd_unit_mean"] = round(float(np.mean(ok)), 4) if ok else None
        row["wall_points_found"] = round(float(np.mean([f[0] for f in found[d]])), 3)
        row["other_points_dropped"] = round(float(np.mean([f[1] for f in found[d]])), 3)
        rows.append(row)
        print(f"{o:18s} {d:13s} HD flat {row['flat_hd_unit_mean']}  pitched {row['pitched_hd_unit_mean']}  "
              f"all {row['all_hd_unit_mean']}   walls found {row['wall_points_found']:.0%}, "
              f"other points dropped {row['other_points_dropped']:.0%}")
    if args.out:
        doc = {"kind": "wall_points", "command": "python benchmarks/wall_points.py " + " ".join(sys.argv[1:]),
               "dataset": args.dataset, "limit": args.limit, "environment": environment(),
               "pca": {"neighbours": PCA_NEIGHBOURS, "normal_z": PCA_NORMAL_Z},
               "seconds": round(time.perf_counter() - t0, 1), "rows": rows}
        args.out.parent.mkdir(parents=True, exist_ok=True)
        args.out.write_text(json.dumps(doc, indent=1) + "\n")
        print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
