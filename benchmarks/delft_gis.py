"""Delft, real AHN3 LiDAR, the GIS setting: models against the footprint LOD1 and roofer, dense and thinned.

    python benchmarks/delft_gis.py [--model A.safetensors --model B.safetensors] \
        [--variant "model-only=--no-roof-fit --no-fit-vs-lod1" ...] \
        [--keep 1.0 --keep 0.12 --keep 0.036] [--data amsterdam] [-o docs/bench/delft_gis.json]

``--data amsterdam`` measures the same way on the Amsterdam set instead (two 50 x 50 m AHN tiles,
about 16 points/m2, and the BAG outlines that touch them, ``../shared/data/amsterdam``; no roofer
output there). Outlines that cross a tile's edge keep only the points inside it: every method is
fitted to, and measured on, those same points.

For each point density (each point of both LAZ files kept with probability ``keep``, drawn with
``numpy.random.default_rng(0)``, file 1 then file 2: the recipe of
``../shared/data/peers/roofer_delft/README.md``; 0.12 gives about 1 point/m2, 0.036 about 0.3) and
each model, ``arcpro run`` reconstructs the 160 BGT footprints (one worker, the run's defaults).
Every method is then measured the same way, against the DENSE class-6 points inside each footprint
(the points a user's full scan has), as the RMSE of point-to-surface distances:

* ``arcpro:<model>[:<variant>]``: the program each building got from ``arcpro run`` with the
  model and the variant's extra options (the default options when no variant is given): the
  footprint LOD1 where the run kept it;
* ``footprint-lod1``: the footprint extruded from the run's ground estimate to the 70th percentile
  of the building's points at that density (3dfier's LOD1), made in the same run;
* ``roofer``: roofer's LoD2.2 output (dense, and thinned to 1 point/m2) from
  ``../shared/data/peers/roofer_delft/``, where it modelled the building.

Printed side by side: buildings modelled, median and mean RMSE, the share better than the
footprint LOD1 on the same building, triangles, and the same figures on the buildings every method
modelled. The JSON file keeps every building's row and the settings.
"""
from __future__ import annotations

import argparse
import hashlib
import json
import platform
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOFER = {1.0: "delft_roofer.city.json", 0.12: "delft_1ppm_roofer.city.json"}
#: The data sets: their LAZ files and footprints under ../shared/data, and roofer's output by density.
DATASETS = {
    "delft": {"name": "Delft", "laz": ["delft/ahn3_cropped_1.laz", "delft/ahn3_cropped_2.laz"],
              "footprints": "delft/bgt_pand.sqlite", "roofer": ROOFER},
    "amsterdam": {"name": "Amsterdam", "laz": ["amsterdam/ahn_2386_9702.laz", "amsterdam/ahn_2397_9705.laz"],
                  "footprints": "amsterdam/bag_buildings_demo.gpkg", "roofer": {}},
}
LOD1_PERCENTILE = 70.0


def thin(src: list[Path], keep: float, out_dir: Path) -> list[Path]:
    import laspy

    if keep >= 1.0:
        return src
    rng = np.random.default_rng(0)
    out = []
    for p in src:
        las = laspy.read(str(p))
        sel = rng.random(len(las.points)) < keep
        thinned = laspy.LasData(las.header)
        thinned.points = las.points[sel].copy()
        dst = out_dir / f"{p.stem}_keep{keep:g}.laz"
        thinned.write(str(dst))
        out.append(dst)
    return out


def run_model(points: list[Path], footprints: Path, model: str | None, out: Path, extra: list[str] = ()) -> dict:
    cmd = [sys.executable, "-m", "arcpro_geo.processing.cli", "run", "--points", *map(str, points),
           "--footprints", str(footprints), "--points-crs", "EPSG:28992", "--out", str(out),
           "--formats", "gpkg", "--workers", "1", "--quiet"]
    if model:
        cmd += ["--model", model]
    cmd += list(extra)
    t0 = time.perf_counter()
    proc = subprocess.run(cmd, capture_output=True, text=True)
    wall = time.perf_counter() - t0
    if proc.returncode not in (0, 1):
        raise SystemExit(f"arcpro run failed ({proc.returncode}):\n{proc.stderr[-2000:]}")
    rows = [json.loads(l) for l in (out / "programs.jsonl").read_text().splitlines() if l.strip()]
    return {"wall_s": wall, "rows": {r["id"]: r for r in rows}}


def footprint_lod1(tile, percentile: float):
    """The footprint from the tile's ground to the percentile of its points' heights (world frame)."""
    import trimesh
    from shapely.geometry import Polygon

    if tile.n_points == 0:
        return None
    z0 = float(tile.ground_z)
    top = float(np.percentile(tile.xyz_world()[:, 2], percentile))
    if not top > z0 + 0.5:
        return None
    poly = tile.footprint.polygon
    if not isinstance(poly, Polygon):
        poly = max(poly.geoms, key=lambda g: g.area)
    return trimesh.creation.extrude_polygon(poly.buffer(0), top - z0).apply_translation([0, 0, z0])


def sha(path: str | None) -> str | None:
    return hashlib.sha256(Path(path).read_bytes()).hexdigest()[:16] if path else None


def summarise(rows: list[dict], methods: list[str]) -> dict:
    out = {}
    every = [r for r in rows if all(r.get(m) is not None for m in methods)]
    for m in methods:
        got = [r for r in rows if r.get(m) is not None]
        rm = np.array([r[m]["rmse_m"] for r in got]) if got else np.zeros(0)
        better = [r for r in got if r.get("footprint-lod1") is not None]
        out[m] = {
            "modelled": len(got), "of": len(rows),
            "rmse_median_m": float(np.median(rm)) if len(rm) else None,
            "rmse_mean_m": float(np.mean(rm)) if len(rm) else None,
            "better_than_lod1": (sum(r[m]["rmse_m"] < r["footprint-lod1"]["rmse_m"] for r in better) / len(better))
            if better and m != "footprint-lod1" else None,
            "triangles_median": float(np.median([r[m]["triangles"] for r in got])) if got else None,
            "fallbacks": sum(r[m].get("verdict") == "degraded" for r in got),
            "sources": {k: sum(r[m].get("source") == k for r in got) for k in ("model", "roof_fit", "lod1")
                        if any(r[m].get("source") == k for r in got)},
            "every_method_n": len(every),
            "every_method_rmse_median_m": float(np.median([r[m]["rmse_m"] for r in every])) if every else None,
        }
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--model", action="append", default=None,
                    help="checkpoint to measure (repeatable; default: the shipped model)")
    ap.add_argument("--variant", action="append", default=None, metavar="NAME=OPTIONS",
                    help="arcpro run options to measure, e.g. 'parts=--roof-fit-parts 4' (repeatable; default: one "
                    "variant with the default options)")
    ap.add_argument("--keep", action="append", type=float, default=None,
                    help="fraction of points kept (repeatable; default 1.0 0.12 0.036)")
    ap.add_argument("--data", choices=sorted(DATASETS), default="delft", help="the data set (default delft)")
    ap.add_argument("-o", "--out", type=Path, default=None)
    args = ap.parse_args()
    dataset = DATASETS[args.data]
    models = args.model or [None]
    variants = []
    for v in args.variant or ["="]:
        name, _, opts = v.partition("=")
        variants.append((name.strip(), opts.split()))
    keeps = args.keep or [1.0, 0.12, 0.036]

    from arcpro_geo.bench.quality import environment
    from arcpro_geo.compiler import compile_program
    from arcpro_geo.dsl import program_from_json
    from arcpro_geo.metrics import point_fit
    from arcpro_geo.bench.datasets import read_reference_buildings, shared_data_root
    from arcpro_geo.tiling import TilingOptions, TilingPlan

    data = shared_data_root()
    laz = [data / f for f in dataset["laz"]]
    fp = data / dataset["footprints"]
    opts = TilingOptions(points_crs="EPSG:28992")
    dense = {t.id: t for t in TilingPlan.prepare([str(p) for p in laz], str(fp), opts).iter_building_tiles()}

    def measure(mesh, bid, extra=None):
        pts = dense[bid].xyz_world()
        if len(pts) == 0 or mesh is None:
            return None
        c = pts.mean(axis=0)
        m = mesh.copy()
        m.apply_translation(-c)
        f = point_fit(pts - c, m)
        return {"rmse_m": f.rmse_m, "p90_m": f.p90_m, "triangles": int(len(mesh.faces)), **(extra or {})}

    result = {"settings": {"command": " ".join(["python", "benchmarks/delft_gis.py", *sys.argv[1:]]),
                           "models": [m or "shipped default" for m in models],
                           "model_sha256_16": [sha(m) for m in models], "keep": keeps,
                           "variants": {n: o for n, o in variants}, "data": args.data,
                           "lod1_percentile": LOD1_PERCENTILE, "thinning_seed": 0,
                           "python": platform.python_version()}, "environment": environment(),
              "densities": []}
    for keep in keeps:
        with tempfile.TemporaryDirectory() as tmp:
            tmp = Path(tmp)
            pts_files = thin(laz, keep, tmp)
            tiles = {t.id: t for t in TilingPlan.prepare([str(p) for p in pts_files], str(fp), opts).iter_building_tiles()}
            rows = {bid: {"id": bid, "dense_points": dense[bid].n_points, "points": tiles[bid].n_points if bid in tiles else 0}
                    for bid in dense if dense[bid].n_points > 0}
            for bid, r in rows.items():
                r["footprint-lod1"] = measure(footprint_lod1(tiles[bid], LOD1_PERCENTILE), bid) if bid in tiles else None
            methods = ["footprint-lod1"]
            walls = {}
            for i, (model, (vname, vopts)) in enumerate((m, v) for m in models for v in variants):
                name = f"arcpro:{Path(model).stem if model else 'shipped'}" + (f":{vname}" if vname else "")
                if name in methods:
                    name = f"{name}#{i}"
                methods.append(name)
                run = run_model(pts_files, fp, model, tmp / f"run{i}", vopts)
                walls[name] = run["wall_s"]
                for bid, r in rows.items():
                    got = run["rows"].get(bid)
                    if not got or not got.get("program"):
                        r[name] = None
                        continue
                    mesh = compile_program(program_from_json(got["program"]), id=bid).to_trimesh()
                    r[name] = measure(mesh, bid, {"verdict": got.get("verdict") or got.get("status"),
                                                  "source": got.get("source")})
            if keep in dataset["roofer"]:
                ref = {b.id: b for b in read_reference_buildings(data / "peers" / "roofer_delft" / dataset["roofer"][keep]).buildings}
                methods.append("roofer")
                for bid, r in rows.items():
                    b = ref.get(bid)
                    if b is None:
                        r["roofer"] = None
                        continue
                    mesh = b.to_trimesh()
                    mesh.apply_translation(np.asarray(b.origin_m, dtype=np.float64))
                    r["roofer"] = measure(mesh, bid)
            summary = summarise(list(rows.values()), methods)
            result["densities"].append({"keep": keep, "wall_s": walls, "summary": summary,
                                        "buildings": list(rows.values())})
        print(f"\n{dataset['name']}, points kept {keep:g} ({len(rows)} buildings with dense points; RMSE against the dense points)")
        print(f"{'method':34s} {'modelled':>9s} {'median':>8s} {'mean':>8s} {'<LOD1':>6s} {'tri':>5s} {'fallb':>5s} "
              f"{'median, all-succeeded':>22s}")
        for m, s in summary.items():
            fmt = lambda v, p=3: "-" if v is None else f"{v:.{p}f}"
            better = "-" if s["better_than_lod1"] is None else f"{100 * s['better_than_lod1']:.0f}%"
            print(f"{m:34s} {s['modelled']:>4d}/{s['of']:<4d} {fmt(s['rmse_median_m']):>8s} {fmt(s['rmse_mean_m']):>8s} "
                  f"{better:>6s} {fmt(s['triangles_median'], 0):>5s} {s['fallbacks']:>5d} "
                  f"{fmt(s['every_method_rmse_median_m']):>16s} (n={s['every_method_n']})")
        lod1 = summary["footprint-lod1"]["rmse_median_m"]
        for m, s in summary.items():
            if m != "footprint-lod1" and s["rmse_median_m"] is not None and lod1:
                print(f"  {m}: median RMSE {s['rmse_median_m'] / lod1:.2f} x the footprint LOD1's")
    if args.out:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        args.out.write_text(json.dumps(result, indent=1) + "\n")


if __name__ == "__main__":
    main()
