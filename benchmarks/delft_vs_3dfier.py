"""Delft, real AHN3 LiDAR: our LOD2 programs against 3dfier's LOD1 models of the same buildings
and against the footprint LOD1 baseline (the footprint extruded from the tile's ground estimate to
the 70th percentile of its points' heights, ``arcpro_geo.bench.baselines.footprint_lod1_baseline``).

    python benchmarks/delft_vs_3dfier.py RUN_DIR [-o docs/bench/delft_vs_3dfier.json]

RUN_DIR is a finished ``arcpro run`` of ../shared/data/delft (both LAZ files, --points-crs
EPSG:28992, bgt_pand.sqlite). For every building with a model in both, the same building points
(re-tiled with the run's own tiling options) are measured against both surfaces: fit RMSE and 90th
percentile of point-to-surface distance, plus the Hausdorff distance between the two models and
their triangle counts. Prints a side-by-side table and the ratio ours / 3dfier. The JSON records
the command, the run's model and the package versions.
"""
from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np

def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("run_dir", type=Path)
    ap.add_argument("-o", "--out", type=Path, default=None)
    args = ap.parse_args()

    import shapely.affinity

    from arcpro_geo.bench.baselines import footprint_lod1_baseline
    from arcpro_geo.bench.datasets import read_reference_buildings, shared_data_root
    from arcpro_geo.bench.quality import environment
    from arcpro_geo.compiler import compile_program
    from arcpro_geo.dsl import program_from_json
    from arcpro_geo.metrics import mesh_distances, point_fit
    from arcpro_geo.tiling import TilingOptions, TilingPlan

    report = json.loads((args.run_dir / "report.json").read_text())
    cfg = report["config"]
    lines = [json.loads(l) for l in (args.run_dir / "programs.jsonl").read_text().splitlines() if l.strip()]
    ours = {l["id"]: l for l in lines if l.get("program")}
    lod1 = {b.id: b for b in read_reference_buildings(shared_data_root() / "delft" / "lod1_3dfier.city.json").buildings}

    opts = TilingOptions(points_crs=cfg.get("points_crs") or "EPSG:28992", buffer_m=cfg.get("buffer_m", 0.0))
    plan = TilingPlan.prepare([str(p) for p in cfg["points"]], cfg["footprints"], opts)
    rows = []
    for tile in plan.iter_building_tiles():
        bid = tile.id
        if bid not in ours or bid not in lod1:
            continue
        pts = tile.xyz_world()
        ref = lod1[bid]
        ref_mesh = ref.to_trimesh()
        ref_mesh.apply_translation(np.asarray(ref.origin_m, dtype=np.float64))
        model = compile_program(program_from_json(ours[bid]["program"]), id=bid).to_trimesh()
        centre = pts.mean(axis=0)
        ref_mesh.apply_translation(-centre)
        model.apply_translation(-centre)
        local = pts - centre
        fa, fb = point_fit(local, model), point_fit(local, ref_mesh)
        fp = shapely.affinity.translate(tile.footprint.polygon, -centre[0], -centre[1])
        flod1 = footprint_lod1_baseline(local, footprint=fp, ground_z=tile.ground_z - centre[2])
        fc = point_fit(local, flod1) if flod1 is not None else None
        hd = mesh_distances(model, ref_mesh, samples=3000)
        rows.append({"id": bid, "verdict": ours[bid]["verdict"], "source": ours[bid].get("source"), "n_points": len(pts),
                     "ours_rmse_m": fa.rmse_m, "ours_p90_m": fa.p90_m, "lod1_rmse_m": fb.rmse_m, "lod1_p90_m": fb.p90_m,
                     "footprint_lod1_rmse_m": fc.rmse_m if fc else None, "footprint_lod1_p90_m": fc.p90_m if fc else None,
                     "footprint_lod1_triangles": len(flod1.faces) if flod1 is not None else None,
                     "hd_ours_vs_lod1_m": hd.hd_m, "ours_triangles": len(model.faces), "lod1_triangles": len(ref_mesh.faces)})
    if not rows:
        raise SystemExit("no building has a model both in the run and in 3dfier's LOD1 file (ids differ?)")
    med = lambda k: float(np.median([r[k] for r in rows if r[k] is not None]))
    mean = lambda k: float(np.mean([r[k] for r in rows if r[k] is not None]))
    summary = {"buildings": len(rows), "verdicts": {v: sum(r["verdict"] == v for r in rows) for v in {r["verdict"] for r in rows}},
               "ours_rmse_m": {"mean": mean("ours_rmse_m"), "median": med("ours_rmse_m")},
               "lod1_rmse_m": {"mean": mean("lod1_rmse_m"), "median": med("lod1_rmse_m")},
               "ours_p90_m": {"mean": mean("ours_p90_m"), "median": med("ours_p90_m")},
               "lod1_p90_m": {"mean": mean("lod1_p90_m"), "median": med("lod1_p90_m")},
               "footprint_lod1_rmse_m": {"mean": mean("footprint_lod1_rmse_m"), "median": med("footprint_lod1_rmse_m")},
               "footprint_lod1_p90_m": {"mean": mean("footprint_lod1_p90_m"), "median": med("footprint_lod1_p90_m")},
               "footprint_lod1_built": sum(r["footprint_lod1_rmse_m"] is not None for r in rows),
               "ours_better_rmse": sum(r["ours_rmse_m"] < r["lod1_rmse_m"] for r in rows),
               "ours_better_rmse_than_footprint_lod1": sum(r["footprint_lod1_rmse_m"] is not None
                                                           and r["ours_rmse_m"] < r["footprint_lod1_rmse_m"] for r in rows),
               "hd_ours_vs_lod1_m": {"mean": mean("hd_ours_vs_lod1_m"), "median": med("hd_ours_vs_lod1_m")},
               "triangles": {"ours_mean": mean("ours_triangles"), "lod1_mean": mean("lod1_triangles"),
                             "footprint_lod1_mean": mean("footprint_lod1_triangles")},
               "model": report.get("model_id"),
               # where each kept model came from (the run keeps the better-fitting of the model's
               # program, a fitted roof candidate and the footprint LOD1): count and mean RMSE per source
               "by_source": {src: {"buildings": sum(r["source"] == src for r in rows),
                                   "ours_rmse_m_mean": float(np.mean([r["ours_rmse_m"] for r in rows if r["source"] == src]))}
                             for src in sorted({str(r["source"]) for r in rows}) if any(str(r["source"]) == src for r in rows)}}
    print(f"{len(rows)} Delft buildings with both models (model {summary['model']})")
    print(f"{'':24s} {'ours (LOD2 program)':>20s} {'3dfier LOD1':>14s} {'ratio':>7s} {'footprint-lod1':>15s} {'ratio':>7s}")
    for k, label in (("rmse_m", "fit RMSE mean (m)"), ("p90_m", "fit p90 mean (m)")):
        for stat in ("mean", "median"):
            a, b, c = (summary[f"{w}_{k}"][stat] for w in ("ours", "lod1", "footprint_lod1"))
            print(f"{label.replace('mean', stat):24s} {a:20.3f} {b:14.3f} {a / b:7.2f} {c:15.3f} {a / c:7.2f}")
    print(f"{'triangles per building':24s} {summary['triangles']['ours_mean']:20.1f} {summary['triangles']['lod1_mean']:14.1f}")
    print(f"ours fits better than LOD1 on {summary['ours_better_rmse']} of {len(rows)} buildings; "
          f"HD between the two models: mean {summary['hd_ours_vs_lod1_m']['mean']:.2f} m")
    if args.out:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        import sys

        command = "python benchmarks/delft_vs_3dfier.py " + " ".join(sys.argv[1:])
        args.out.write_text(json.dumps({"kind": "delft", "command": command,
                                        "provenance": {"run_config": cfg, "model": report.get("model"),
                                                       "environment": environment()},
                                        "summary": summary, "buildings": rows}, indent=1) + "\n")


if __name__ == "__main__":
    main()
