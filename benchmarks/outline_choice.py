"""How ``arcpro predict`` derives a cloud's outline for the fitted roofs, and how it chooses
between them and the model's program, measured on the paper's points-only protocol.

    python benchmarks/outline_choice.py [--dataset denhaag] [--limit 100] -o docs/bench/outline_choice.json

Per building of the data set (the same cases as ``arcpro bench quality``, seed 0): the fitted
roofs alone (``arcpro_geo.refine.outline_fit.fitted_roofs``, up to 6 parts) on five outlines —
the reference's own ground outline (what a footprint file would give), the convex hull of the
points, their concave hull at ratios 0.3 (the default, ``CONCAVE_RATIO``: ``cloud_outline``) and
0.15, and the 0.3 hull with its corners squared as ``--footprints auto`` squares them (every hull
of the points more than ``GROUND_CLEARANCE_M`` above the ground, as ``cloud_outline`` takes them) — each scored by the
benchmark's Hausdorff distance to the reference; then the shipped model's program (greedy, heights
refitted) against the default outline's fitted roofs, chosen per building by the one-sided RMSE
of the points to each compiled surface (what the code does) and by the two-sided point/surface
distance that best-of-K decoding uses. Prints and writes mean and median HD (unit cube) per row.
"""
from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np
import shapely

ROOT = Path(__file__).resolve().parents[1]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--dataset", default="denhaag", choices=("denhaag", "rotterdam"))
    ap.add_argument("--limit", type=int, default=100)
    ap.add_argument("-o", "--out", type=Path, default=None)
    args = ap.parse_args()

    from arcpro_geo.bench.cases import load_cases
    from arcpro_geo.bench.methods import Prediction, load_predictor
    from arcpro_geo.bench.quality import QualitySettings, environment, score_case
    from arcpro_geo.bench.report import describe_checkpoint
    from arcpro_geo.compiler import CompileError, compile_program
    from arcpro_geo.metrics.fit import point_fit
    from arcpro_geo.model.surface import fit_error
    from arcpro_geo.refine.outline import simplify_outline
    from arcpro_geo.refine.outline_fit import CONCAVE_RATIO, GROUND_CLEARANCE_M, MIN_OUTLINE_POINTS, fitted_roofs
    from arcpro_geo.tiling.autofoot import AutoFootprintOptions, regularise

    t0 = time.perf_counter()
    cases, _ = load_cases(args.dataset, limit=args.limit, seed=0)
    settings = QualitySettings()

    def above(c):  # as cloud_outline leaves out the points near a known ground
        pts = c.points_m
        if c.ground_z is not None and (keep := pts[:, 2] > c.ground_z + GROUND_CLEARANCE_M).sum() >= MIN_OUTLINE_POINTS:
            return pts[keep]
        return pts

    def hull(c, ratio):
        return shapely.concave_hull(shapely.MultiPoint(above(c)[:, :2]), ratio=ratio)

    def squared(c):
        poly = hull(c, CONCAVE_RATIO)
        spacing = float(np.sqrt(poly.area / len(above(c))))
        return regularise(poly, spacing, AutoFootprintOptions()) or poly

    outlines = {"reference outline": lambda c: c.footprint, "convex hull": lambda c: hull(c, 1.0),
                f"concave hull {CONCAVE_RATIO:g} (default)": lambda c: hull(c, CONCAVE_RATIO),
                "concave hull 0.15": lambda c: hull(c, 0.15),
                f"concave hull {CONCAVE_RATIO:g}, corners squared": squared}

    def mesh_of(program):
        try:
            return compile_program(program).to_trimesh()
        except CompileError:
            return None

    def hd(c, mesh):
        return None if mesh is None else score_case(c, "x", Prediction(mesh, None, 0.0), settings)["hd_unit"]

    rows: dict[str, list] = {name: [] for name in outlines}
    fitted_default = []
    for c in cases:
        ground = float(c.ground_z if c.ground_z is not None else c.points_m[:, 2].min())
        for name, make in outlines.items():
            got = fitted_roofs(c.points_m, simplify_outline(make(c)), ground)
            m = None if got is None else mesh_of(got[0])
            rows[name].append(hd(c, m))
            if name.endswith("(default)"):
                fitted_default.append((got, m))
    predictor = load_predictor(None)
    preds = predictor.predict_detailed([c.points_m for c in cases], ground_z=[c.ground_z for c in cases], heights=True)
    model_hd, by_rmse, by_two_sided = [], [], []
    for c, p, (got, fm) in zip(cases, preds, fitted_default):
        mm = mesh_of(p.program)
        h_model, h_fit = hd(c, mm), hd(c, fm)
        model_hd.append(h_model)
        if got is None or fm is None:
            by_rmse.append(h_model)
            by_two_sided.append(h_model)
            continue
        rmse_model = point_fit(c.points_m, mm).rmse_m if mm is not None else float("inf")
        by_rmse.append(h_fit if point_fit(c.points_m, fm).rmse_m < rmse_model else h_model)
        by_two_sided.append(h_fit if fit_error(got[0], c.points_m) < fit_error(p.program, c.points_m) else h_model)
    rows["model (greedy, heights refitted)"] = model_hd
    rows["chosen by the one-sided RMSE (default)"] = by_rmse
    rows["chosen by the two-sided distance"] = by_two_sided

    table = {}
    for name, values in rows.items():
        ok = [v for v in values if v is not None]
        table[name] = {"n": len(values), "n_ok": len(ok), "hd_unit_mean": round(float(np.mean(ok)), 4) if ok else None,
                       "hd_unit_median": round(float(np.median(ok)), 4) if ok else None}
        print(f"{name:45s} {len(ok):4d}/{len(values)}  mean {table[name]['hd_unit_mean']}  "
              f"median {table[name]['hd_unit_median']}")
    if args.out:
        doc = {"kind": "outline_choice", "command": "python benchmarks/outline_choice.py " + " ".join(sys.argv[1:]),
               "dataset": args.dataset, "limit": args.limit, "environment": environment(),
               "model": describe_checkpoint(None),
               "seconds": round(time.perf_counter() - t0, 1), "rows": table}
        args.out.parent.mkdir(parents=True, exist_ok=True)
        args.out.write_text(json.dumps(doc, indent=1))
        print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
