"""Do the training clouds look like the input? Statistics of real and synthetic building clouds.

    python benchmarks/cloud_stats.py [--n 300] [-o docs/bench/cloud_stats.json]

Per building cloud, the same measurements for every source:

* ``points_per_m2``: points per square metre of the footprint (real: the BGT footprint; synthetic:
  the union of the program's root contours);
* ``wall_share``: share of points whose local surface is near-vertical (|normal z| < 0.3, normal
  of the 12 nearest neighbours by PCA);
* ``height_q10/q50/q90``: 10/50/90th percentiles of the points' height above the building's
  ground, as a share of the building's height (99th percentile of its points);
* ``points``: points per building.

Sources: Delft (real AHN3, the building-class points of each BGT footprint, as ``arcpro run``
tiles them), the synthetic airborne scans (``arcpro_geo.synth.airborne``) and the paper's
augmentation (``arcpro_geo.synth.make_sample``), ``--n`` synthetic buildings each (seeds 0..n-1).
"""
from __future__ import annotations

import argparse
import json
import platform
import sys
from pathlib import Path

import numpy as np


def stats(points: np.ndarray, ground_z: float, area_m2: float) -> dict | None:
    from scipy.spatial import cKDTree

    p = np.asarray(points, dtype=np.float64)
    if len(p) < 15 or area_m2 <= 0:
        return None
    k = min(12, len(p))
    _, idx = cKDTree(p).query(p, k=k)
    nb = p[idx] - p[idx].mean(axis=1, keepdims=True)
    cov = np.einsum("nki,nkj->nij", nb, nb)
    _, vec = np.linalg.eigh(cov)
    nz = np.abs(vec[:, 2, 0])  # z of the eigenvector of the smallest eigenvalue
    h = p[:, 2] - ground_z
    top = float(np.percentile(h, 99))
    if top <= 0.5:
        return None
    q = np.percentile(h / top, [10, 50, 90])
    return {"points": int(len(p)), "points_per_m2": len(p) / area_m2, "wall_share": float((nz < 0.3).mean()),
            "height_q10": float(q[0]), "height_q50": float(q[1]), "height_q90": float(q[2])}


def summarise(rows: list[dict]) -> dict:
    keys = ["points", "points_per_m2", "wall_share", "height_q10", "height_q50", "height_q90"]
    return {"n": len(rows), **{k: {"median": float(np.median([r[k] for r in rows])),
                                   "p10": float(np.percentile([r[k] for r in rows], 10)),
                                   "p90": float(np.percentile([r[k] for r in rows], 90))} for k in keys}}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=int, default=300, help="synthetic buildings per source")
    ap.add_argument("-o", "--out", type=Path, default=None)
    args = ap.parse_args()

    import shapely
    from shapely.geometry import Polygon

    from arcpro_geo.bench.datasets import shared_data_root
    from arcpro_geo.synth import make_sample
    from arcpro_geo.synth.airborne import make_airborne_sample
    from arcpro_geo.tiling import TilingOptions, TilingPlan

    sources: dict[str, list[dict]] = {"delft (real AHN3)": [], "synthetic airborne": [], "synthetic paper augmentation": []}
    delft = shared_data_root() / "delft"
    plan = TilingPlan.prepare([str(delft / "ahn3_cropped_1.laz"), str(delft / "ahn3_cropped_2.laz")],
                              str(delft / "bgt_pand.sqlite"), TilingOptions(points_crs="EPSG:28992"))
    for tile in plan.iter_building_tiles():
        s = stats(tile.xyz_local, 0.0, tile.footprint.polygon.area)
        if s:
            sources["delft (real AHN3)"].append(s)
    for seed in range(args.n):
        for name, make in (("synthetic airborne", make_airborne_sample), ("synthetic paper augmentation", make_sample)):
            smp = make(seed)
            area = shapely.union_all([Polygon(l.contour) for l in smp.program.roots()]).area
            s = stats(smp.points, smp.program.ground_z, area)
            if s:
                sources[name].append(s)
    result = {"settings": {"command": " ".join(["python", "benchmarks/cloud_stats.py", *sys.argv[1:]]), "n": args.n,
                           "python": platform.python_version()},
              "sources": {k: summarise(v) for k, v in sources.items()}}
    cols = ["points", "points_per_m2", "wall_share", "height_q10", "height_q50", "height_q90"]
    print(f"{'source':32s} {'n':>5s} " + " ".join(f"{c:>14s}" for c in cols))
    for name, s in result["sources"].items():
        cells = [f"{s[c]['median']:.3g} [{s[c]['p10']:.2g}-{s[c]['p90']:.2g}]" for c in cols]
        print(f"{name:32s} {s['n']:5d} " + " ".join(f"{c:>14s}" for c in cells))
    if args.out:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        args.out.write_text(json.dumps(result, indent=1) + "\n")


if __name__ == "__main__":
    main()
