"""Inputs without footprints or without classes, measured on Delft (AHN3) and the demo city.

    python benchmarks/delft_inputs.py [--demo-buildings 30] [-o docs/bench/delft_inputs.json]

1. ``--footprints auto`` against the BGT footprints of Delft (160 buildings): footprints derived
   from the classified cloud (class 6) and from the cloud with its classes removed (CSF terrain,
   vegetation removed), each measured with ``arcpro_geo.metrics.footprints.footprint_agreement``
   (IoU per BGT building with the derived polygon that overlaps it most; missed, merged, split;
   derived polygons touching no BGT building) and the share of the BGT area they cover.
2. ``arcpro run`` on Delft with the BGT footprints, on the classified cloud and on the same cloud
   with every class set to 0 (the unclassified path: CSF terrain, height rule, vegetation removed):
   every building's program measured against the dense class-6 points of the classified cloud
   (RMSE of point-to-surface distances, as benchmarks/delft_gis.py does); the points each run
   selected and its ground estimates compared.
3. The same on the demo city (``make_demo_city``, seed 0), measured against its class-6 points.

One worker, the shipped model, the run's defaults otherwise.
"""
from __future__ import annotations

import argparse
import json
import sys
import tempfile
import time
from pathlib import Path

import numpy as np


def strip_classes(paths, out_dir: Path) -> list[Path]:
    import laspy

    out = []
    for p in paths:
        las = laspy.read(str(p))
        las.classification = np.zeros(len(las.points), np.uint8)
        dst = out_dir / f"{Path(p).stem}_noclass.laz"
        las.write(str(dst))
        out.append(dst)
    return out


def auto_footprints(laz, bgt, tmp: Path, crs: str | None) -> dict:
    import pyogrio
    import shapely

    from arcpro_geo.metrics.footprints import footprint_agreement
    from arcpro_geo.tiling import TilingOptions
    from arcpro_geo.tiling.autofoot import derive_footprints

    out = {}
    ref = pyogrio.read_dataframe(str(bgt)).geometry.values
    ub = shapely.union_all(ref)
    for name, files in laz.items():
        t0 = time.perf_counter()
        got = derive_footprints(files, tmp / f"auto_{name}.gpkg", TilingOptions(points_crs=crs))
        wall = time.perf_counter() - t0
        derived = pyogrio.read_dataframe(got.path).geometry.values
        a = footprint_agreement(derived, ref)
        a["bgt_area_covered"] = float(shapely.area(shapely.intersection(shapely.union_all(derived), ub)) / ub.area)
        a["method"], a["wall_s"] = got.method, round(wall, 2)
        a["vertices_median"] = float(np.median([len(p.exterior.coords) - 1 for p in derived]))
        out[name] = a
    return out


def compare_runs(tag: str, points: dict, footprints: Path, tmp: Path, crs_args: list[str], layer: str | None,
                 truth_tiles: dict) -> dict:
    from arcpro_geo.compiler import compile_program
    from arcpro_geo.dsl import program_from_json
    from arcpro_geo.metrics import point_fit

    def measure(mesh, bid):
        pts = truth_tiles[bid].xyz_world()
        c = pts.mean(axis=0)
        m = mesh.copy()
        m.apply_translation(-c)
        return float(point_fit(pts - c, m).rmse_m)

    runs = {}
    for name, files in points.items():
        extra = list(crs_args) + (["--footprint-layer", layer] if layer else [])
        cmd = [sys.executable, "-m", "arcpro_geo.processing.cli", "run", "--points", *map(str, files),
               "--footprints", str(footprints), "--out", str(tmp / f"run_{tag}_{name}"), "--formats", "gpkg",
               "--workers", "1", "--quiet", *extra]
        import subprocess

        t0 = time.perf_counter()
        proc = subprocess.run(cmd, capture_output=True, text=True)
        if proc.returncode not in (0, 1):
            raise SystemExit(f"arcpro run failed ({proc.returncode}):\n{proc.stderr[-2000:]}")
        rows = {json.loads(l)["id"]: json.loads(l) for l in (tmp / f"run_{tag}_{name}" / "programs.jsonl").read_text().splitlines()
                if l.strip()}
        report = json.loads((tmp / f"run_{tag}_{name}" / "report.json").read_text())
        rmse = {}
        for bid, r in rows.items():
            if bid in truth_tiles and r.get("program"):
                rmse[bid] = measure(compile_program(program_from_json(r["program"]), id=bid).to_trimesh(), bid)
        runs[name] = {"wall_s": round(time.perf_counter() - t0, 1), "counts": report["counts"],
                      "reasons": report["reasons"], "rmse": rmse,
                      "sources": {k: sum(r.get("source") == k for r in rows.values()) for k in ("model", "roof_fit", "lod1")}}
    both = sorted(set(runs["classified"]["rmse"]) & set(runs["unclassified"]["rmse"]))
    c = np.array([runs["classified"]["rmse"][b] for b in both])
    u = np.array([runs["unclassified"]["rmse"][b] for b in both])
    summary = {name: {"modelled": len(r["rmse"]), "of": len(truth_tiles), "counts": r["counts"],
                      "sources": r["sources"], "wall_s": r["wall_s"],
                      "rmse_median_m": float(np.median(list(r["rmse"].values()))) if r["rmse"] else None,
                      "rmse_mean_m": float(np.mean(list(r["rmse"].values()))) if r["rmse"] else None}
               for name, r in runs.items()}
    summary["both"] = {"n": len(both), "classified_median_m": float(np.median(c)) if both else None,
                       "unclassified_median_m": float(np.median(u)) if both else None,
                       "difference_median_m": float(np.median(u - c)) if both else None,
                       "worse_by_0.1m": int(np.count_nonzero(u - c > 0.1)), "better_by_0.1m": int(np.count_nonzero(c - u > 0.1))}
    return {"summary": summary, "rmse": {k: v["rmse"] for k, v in runs.items()}}


def tiling_comparison(points: dict, footprints, opts) -> dict:
    from arcpro_geo.tiling import tile_buildings

    (ct, cs), (ut, us) = (tile_buildings(points[k], footprints, opts) for k in ("classified", "unclassified"))
    c, u = {t.id: t for t in ct}, {t.id: t for t in ut}
    both = sorted(set(c) & set(u))
    dz = np.array([u[i].ground_z - c[i].ground_z for i in both])
    ratio = np.array([u[i].n_points / c[i].n_points for i in both])
    return {"buildings_classified": len(c), "buildings_unclassified": len(u), "ground_model": us.ground_model,
            "selection_unclassified": us.selection,
            "ground_abs_diff_median_m": float(np.median(np.abs(dz))), "ground_abs_diff_p90_m": float(np.percentile(np.abs(dz), 90)),
            "points_ratio_median": float(np.median(ratio)), "points_ratio_p10": float(np.percentile(ratio, 10)),
            "points_ratio_p90": float(np.percentile(ratio, 90))}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--demo-buildings", type=int, default=30)
    ap.add_argument("-o", "--out", type=Path, default=None)
    args = ap.parse_args()

    from arcpro_geo.bench.datasets import shared_data_root
    from arcpro_geo.bench.quality import environment
    from arcpro_geo.synth.city import make_demo_city
    from arcpro_geo.tiling import TilingOptions, tile_buildings

    delft = shared_data_root() / "delft"
    laz = [delft / "ahn3_cropped_1.laz", delft / "ahn3_cropped_2.laz"]
    bgt = delft / "bgt_pand.sqlite"
    rd = "EPSG:28992"
    result = {"command": " ".join(["python", "benchmarks/delft_inputs.py", *sys.argv[1:]]),
              "settings": {"demo_buildings": args.demo_buildings, "demo_seed": 0, "model": "shipped default"},
              "environment": environment()}
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        bare = strip_classes(laz, tmp)
        pts = {"classified": laz, "unclassified": bare}
        print("auto footprints against BGT ...", flush=True)
        result["auto_footprints"] = auto_footprints(pts, bgt, tmp, rd)
        opts = TilingOptions(points_crs=rd)
        result["delft_tiling"] = tiling_comparison(pts, bgt, opts)
        truth = {t.id: t for t in tile_buildings(laz, bgt, opts)[0]}
        print("Delft runs ...", flush=True)
        result["delft_runs"] = compare_runs("delft", pts, bgt, tmp, ["--points-crs", rd], None, truth)
        print("demo city runs ...", flush=True)
        city = make_demo_city(tmp / "demo", n_buildings=args.demo_buildings, seed=0)
        dbare = strip_classes(city.laz_paths, tmp)
        dpts = {"classified": list(city.laz_paths), "unclassified": dbare}
        dopts = TilingOptions(layer=city.footprints_layer)
        result["demo_tiling"] = tiling_comparison(dpts, city.footprints_path, dopts)
        dtruth = {t.id: t for t in tile_buildings(city.laz_paths, city.footprints_path, dopts)[0]}
        result["demo_runs"] = compare_runs("demo", dpts, city.footprints_path, tmp, [], city.footprints_layer, dtruth)
    for k, a in result["auto_footprints"].items():
        print(f"auto footprints ({k}, {a['method']}): {a['n_derived']} polygons; IoU median {a['iou_median']:.3f}; "
              f"missed {a['missed']}, merged {a['merged']}, split {a['split']} of {a['n_reference']}; "
              f"BGT area covered {a['bgt_area_covered']:.3f}; {a['wall_s']} s")
    for name in ("delft", "demo"):
        print(name, json.dumps(result[f"{name}_tiling"]))
        print(name, json.dumps(result[f"{name}_runs"]["summary"]))
    if args.out:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        args.out.write_text(json.dumps(result, indent=1) + "\n")


if __name__ == "__main__":
    main()
