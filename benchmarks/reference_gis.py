"""Den Haag and Rotterdam LOD2 references in the GIS setting: an airborne scan of the real
buildings, their ground outlines as footprints, through ``arcpro run``, against the footprint LOD1.

    python benchmarks/reference_gis.py [--dataset denhaag --dataset rotterdam] \
        [--density 8 --density 1 --density 0.3] [--limit N] [--model A.safetensors ...] \
        [--variant "model-only=--no-roof-fit --no-fit-vs-lod1 --fallback-rmse-m 1000" ...] \
        [-o docs/bench/reference_gis.json]

The references are real LOD2 solids with no point cloud of their own. Each city's buildings are
placed in their CRS (RD New, NAP heights) and scanned as an airborne LiDAR flight sees them:

* flight lines along y, ``STRIP_M`` apart, the sensor ``FLIGHT_HEIGHT_M`` above the ground, every
  ray aimed at a point of a jittered grid of spacing ``1 / sqrt(density)`` on the ground (scan
  angles up to ~17 degrees across the strip, so walls facing a line get points);
* the first return of each ray (open3d's ray casting on the union of the reference meshes): class 6
  (building) where a building is hit, otherwise class 2 (ground) on a ground surface at the height
  of the nearest building's lowest ground;
* Gaussian range noise of ``NOISE_M`` along the ray; one seed fixes everything.

The footprint of a building is the union of its reference ground surfaces (what a cadastre would
give, without the roof overhang a real cadastre has). ``arcpro run`` reconstructs every footprint
(one worker, the run's defaults, or the variant's options); every output is then scored against
its reference as in ``arcpro bench quality``: the symmetric Hausdorff distance in the reference's
unit cube (``hd``, lower is better; ``hd_m`` in metres), the chamfer distance in the same unit
(``chamfer``, the mean of both directions' mean distances: the typical error where the HD is the
worst one) and the RMSE of the scanned points. Rotterdam's references are surfaces, not solids,
and lack the walls a terrace's houses share: a point halfway up a party wall of ours (or of the
LOD1) is metres from any surface of the reference, and that distance is every method's HD there.
So every score is also given with the party walls left out of both surfaces (``hd_open``,
``chamfer_open``): the samples on a wall facing another building's footprint within
``PARTY_WALL_M`` (0.3 m) are not measured, on any method's mesh nor on the reference
(:func:`arcpro_geo.metrics.mesh.mesh_distances`); the distances are still to the other's whole
surface.

Methods: ``arcpro:<model>[:<variant>]``; ``footprint-lod1``: the footprint extruded from the
tiling's ground estimate to the 70th percentile of its scanned points (3dfier's LOD1), from the
same points. Printed side by side per dataset and density: buildings modelled, mean and median HD,
the ratio of our mean HD to the footprint LOD1's on the same buildings (the target is <= 0.5),
the share of buildings where ours is better, triangles; flat and pitched roofs apart.
"""
from __future__ import annotations

import argparse
import json
import math
import os
import platform
import sys
import tempfile
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from delft_gis import LOD1_PERCENTILE, footprint_lod1, run_model, sha  # noqa: E402  (one recipe for both)

CRS = "EPSG:28992"
STRIP_M = 300.0
FLIGHT_HEIGHT_M = 500.0
NOISE_M = 0.05
MARGIN_M = 10.0
DATASETS = ("denhaag", "rotterdam")


def city_scene(buildings):
    """(origin (3,), scene meshes in the origin's frame as one (V, F) pair, per-building ground
    heights and footprint centroids in that frame): every reference solid at its place."""
    origin = np.round(np.mean([b.origin_m for b in buildings], axis=0), 0)
    verts, faces, base = [], [], 0
    grounds, centres = [], []
    for b in buildings:
        v = b.vertices_m + (np.asarray(b.origin_m) - origin)
        verts.append(v)
        faces.append(b.faces + base)
        base += len(v)
        grounds.append(b.ground_z + b.origin_m[2] - origin[2])
        centres.append(v[:, :2].mean(axis=0))
    return origin, np.vstack(verts), np.vstack(faces), np.array(grounds), np.array(centres)


def airborne_scan(verts, faces, grounds, centres, density: float, seed: int):
    """(points (N, 3), classes (N,)) of a simulated flight over the scene (module docstring)."""
    import open3d as o3d
    from scipy.spatial import cKDTree

    rng = np.random.default_rng(seed)
    lo = verts[:, :2].min(axis=0) - MARGIN_M
    hi = verts[:, :2].max(axis=0) + MARGIN_M
    spacing = 1.0 / math.sqrt(density)
    gx, gy = np.meshgrid(np.arange(lo[0], hi[0], spacing), np.arange(lo[1], hi[1], spacing))
    target = np.column_stack([gx.ravel(), gy.ravel()]) + rng.uniform(-spacing / 3, spacing / 3, (gx.size, 2))
    near = cKDTree(centres).query(target)[1]
    tz = grounds[near]
    line_x = lo[0] + STRIP_M / 2 + np.floor((target[:, 0] - lo[0]) / STRIP_M) * STRIP_M
    sensor = np.column_stack([line_x, target[:, 1], np.full(len(target), tz.max() + FLIGHT_HEIGHT_M)])
    d = np.column_stack([target, tz]) - sensor
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    scene = o3d.t.geometry.RaycastingScene()
    scene.add_triangles(o3d.core.Tensor(verts.astype(np.float32)), o3d.core.Tensor(faces.astype(np.uint32)))
    rays = o3d.core.Tensor(np.hstack([sensor, d]).astype(np.float32))
    t_hit = scene.cast_rays(rays)["t_hit"].numpy().astype(np.float64)
    hit = np.isfinite(t_hit)
    t_ground = (tz - sensor[:, 2]) / d[:, 2]  # where the ray meets the ground surface
    t = np.where(hit & (t_hit < t_ground), t_hit, t_ground)
    cls = np.where(hit & (t_hit < t_ground), 6, 2).astype(np.uint8)
    t = t + rng.normal(0.0, NOISE_M, len(t))
    return sensor + t[:, None] * d, cls


def write_inputs(buildings, density: float, seed: int, folder: Path) -> tuple[Path, Path, dict]:
    """The scan as a LAZ file and the footprints as a GeoPackage (RD New), and scan statistics."""
    import geopandas
    import laspy
    import shapely.affinity

    origin, verts, faces, grounds, centres = city_scene(buildings)
    pts, cls = airborne_scan(verts, faces, grounds, centres, density, seed)
    world = pts + origin
    header = laspy.LasHeader(point_format=1, version="1.2")
    header.scales = np.array([0.001, 0.001, 0.001])
    header.offsets = np.floor(world.min(axis=0))
    las = laspy.LasData(header)
    las.x, las.y, las.z = world[:, 0], world[:, 1], world[:, 2]
    las.classification = cls
    laz = folder / f"scan_{density:g}.laz"
    las.write(str(laz))
    ids, geoms = [], []
    for b in buildings:
        fp = b.footprint()
        if fp is None:
            continue
        ids.append(b.id)
        geoms.append(shapely.affinity.translate(fp, b.origin_m[0], b.origin_m[1]))
    gpkg = folder / "footprints.gpkg"
    if not gpkg.exists():
        geopandas.GeoDataFrame({"id": ids}, geometry=geoms, crs=CRS).to_file(gpkg)
    area = float(sum(g.area for g in geoms))
    stats = {"points": int(len(world)), "building_points": int((cls == 6).sum()),
             "building_points_per_m2_of_footprint": float((cls == 6).sum() / max(area, 1e-9))}
    return laz, gpkg, stats


def lod1_mesh(tile, origin_m, percentile: float):
    """The footprint LOD1 of a tile (its points, its ground) in the reference's local frame."""
    mesh = footprint_lod1(tile, percentile)
    return None if mesh is None else mesh.apply_translation(-np.asarray(origin_m, dtype=np.float64))


def score(mesh, building, pts_local, samples: int, neighbours=None):
    """The scores of ``mesh`` against ``building``'s reference; ``*_open``: the same with the party
    walls (the walls along ``neighbours``, the footprints around) left out of both surfaces."""
    from arcpro_geo.dsl import Normalization
    from arcpro_geo.metrics.evaluate import score_building

    if mesh is None:
        return None
    ref = building.to_trimesh()
    scale = float(Normalization.from_points(np.asarray(ref.vertices)).scale)
    pts = pts_local if len(pts_local) else np.asarray(ref.vertices)
    s = score_building(mesh, ref, pts, scale, samples=samples, seed=0, with_lfd=False)
    out = {"hd": s.hd_unit, "hd_m": s.hd_m, "chamfer": s.chamfer_l1_unit, "fit_rmse_m": s.fit_rmse_m,
           "triangles": int(len(mesh.faces))}
    o = s if neighbours is None else score_building(mesh, ref, pts, scale, samples=samples, seed=0, with_lfd=False,
                                                     neighbours=neighbours)
    out.update({"hd_open": o.hd_unit, "hd_open_m": o.hd_m, "chamfer_open": o.chamfer_l1_unit})
    return out


def summarise(rows: list[dict], methods: list[str], group: str | None = None) -> dict:
    rows = [r for r in rows if group is None or r["group"] == group]
    out = {}
    for m in methods:
        got = [r for r in rows if r.get(m)]
        both = [r for r in got if r.get("footprint-lod1")]
        hd = np.array([r[m]["hd"] for r in got]) if got else np.zeros(0)

        def vs_lod1(key):
            return (float(np.mean([r[m][key] for r in both]) / np.mean([r["footprint-lod1"][key] for r in both]))
                    if both and m != "footprint-lod1" else None)

        out[m] = {
            "modelled": len(got), "of": len(rows),
            "hd_mean": float(hd.mean()) if len(hd) else None,
            "hd_median": float(np.median(hd)) if len(hd) else None,
            "hd_m_mean": float(np.mean([r[m]["hd_m"] for r in got])) if got else None,
            "chamfer_mean": float(np.mean([r[m]["chamfer"] for r in got])) if got else None,
            "vs_lod1_mean_chamfer": vs_lod1("chamfer"),
            "vs_lod1_mean_hd": vs_lod1("hd"),
            "better_than_lod1": (sum(r[m]["hd"] < r["footprint-lod1"]["hd"] for r in both) / len(both))
            if both and m != "footprint-lod1" else None,
            # the same with the party walls left out of both surfaces (see score)
            "hd_open_mean": float(np.mean([r[m]["hd_open"] for r in got])) if got else None,
            "chamfer_open_mean": float(np.mean([r[m]["chamfer_open"] for r in got])) if got else None,
            "vs_lod1_mean_hd_open": vs_lod1("hd_open"),
            "vs_lod1_mean_chamfer_open": vs_lod1("chamfer_open"),
            "better_than_lod1_open": (sum(r[m]["hd_open"] < r["footprint-lod1"]["hd_open"] for r in both) / len(both))
            if both and m != "footprint-lod1" else None,
            "triangles_median": float(np.median([r[m]["triangles"] for r in got])) if got else None,
            "sources": {k: sum(r[m].get("source") == k for r in got) for k in ("model", "roof_fit", "lod1")
                        if any(r[m].get("source") == k for r in got)},
        }
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--dataset", action="append", choices=DATASETS, default=None)
    ap.add_argument("--density", action="append", type=float, default=None,
                    help="points per m2 of the flight (repeatable; default 8 1 0.3)")
    ap.add_argument("--limit", type=int, default=None, help="first N buildings of each dataset")
    ap.add_argument("--model", action="append", default=None)
    ap.add_argument("--variant", action="append", default=None, metavar="NAME=OPTIONS")
    ap.add_argument("--samples", type=int, default=4000, help="surface samples per mesh for the HD")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("-o", "--out", type=Path, default=None)
    args = ap.parse_args()
    models = args.model or [None]
    variants = [(n.strip(), o.split()) for n, _, o in (v.partition("=") for v in (args.variant or ["="]))]

    from arcpro_geo.bench.datasets import load_reference_dataset, neighbour_footprints
    from arcpro_geo.bench.quality import environment
    from arcpro_geo.compiler import compile_program
    from arcpro_geo.dsl import program_from_json
    from arcpro_geo.tiling import TilingOptions, TilingPlan

    result = {"settings": {"command": " ".join(["python", "benchmarks/reference_gis.py", *sys.argv[1:]]),
                           "models": [m or "shipped default" for m in models],
                           "model_sha256_16": [sha(m) for m in models],
                           "variants": {n: o for n, o in variants}, "seed": args.seed, "samples": args.samples,
                           "limit": args.limit, "lod1_percentile": LOD1_PERCENTILE,
                           "scan": {"strip_m": STRIP_M, "flight_height_m": FLIGHT_HEIGHT_M, "noise_m": NOISE_M},
                           "python": platform.python_version()},
              "environment": environment(), "datasets": []}
    for name in args.dataset or list(DATASETS):
        ds = load_reference_dataset(name, limit=args.limit)
        buildings = [b for b in ds.buildings if b.roof_class != "none" and b.footprint() is not None]
        by_id = {b.id: b for b in buildings}
        around = neighbour_footprints(buildings)
        entry = {"dataset": name, "source": os.path.relpath(ds.path, Path(__file__).resolve().parents[1]), "buildings": len(buildings), "densities": []}
        for density in args.density or [8.0, 1.0, 0.3]:
            with tempfile.TemporaryDirectory() as tmp:
                tmp = Path(tmp)
                laz, gpkg, scan = write_inputs(buildings, density, args.seed, tmp)
                tiles = {t.id: t for t in TilingPlan.prepare([str(laz)], str(gpkg), TilingOptions(points_crs=CRS))
                         .iter_building_tiles()}
                rows = []
                for b in buildings:
                    t = tiles.get(b.id)
                    pts = (t.xyz_world() - np.asarray(b.origin_m)) if t is not None else np.zeros((0, 3))
                    rows.append({"id": b.id, "group": b.roof_class, "points": int(len(pts)),
                                 "footprint-lod1": score(lod1_mesh(t, b.origin_m, LOD1_PERCENTILE), b, pts, args.samples,
                                                          around[b.id])
                                 if t is not None else None, "_pts": pts})
                methods = ["footprint-lod1"]
                walls = {}
                for i, (model, (vname, vopts)) in enumerate((m, v) for m in models for v in variants):
                    mname = f"arcpro:{Path(model).stem if model else 'shipped'}" + (f":{vname}" if vname else "")
                    methods.append(mname)
                    run = run_model([laz], gpkg, model, tmp / f"run{i}", vopts)
                    walls[mname] = run["wall_s"]
                    for r in rows:
                        got = run["rows"].get(r["id"])
                        if not got or not got.get("program"):
                            r[mname] = None
                            continue
                        b = by_id[r["id"]]
                        mesh = compile_program(program_from_json(got["program"]), id=r["id"]).to_trimesh()
                        mesh.apply_translation(-np.asarray(b.origin_m))
                        s = score(mesh, b, r["_pts"], args.samples, around[b.id])
                        r[mname] = None if s is None else {**s, "verdict": got.get("verdict"), "source": got.get("source")}
                for r in rows:
                    del r["_pts"]
                summary = {g or "all": summarise(rows, methods, g) for g in (None, "flat", "pitched")}
                entry["densities"].append({"density_ppm2": density, "scan": scan, "wall_s": walls,
                                           "summary": summary, "buildings": rows})
                print(f"\n{name}, {density:g} points/m2 ({scan['building_points_per_m2_of_footprint']:.2f} building "
                      f"points per m2 of footprint)")
                print(f"  {'method':38s} {'group':8s} {'modelled':>9s} {'HD mean':>8s} {'median':>7s} {'vs LOD1':>8s} "
                      f"{'better':>7s} {'chamfer':>8s} {'vs LOD1':>8s} {'tri':>5s}")
                for g, summ in summary.items():
                    for m, s in summ.items():
                        fmt = lambda v, f: "–" if v is None else format(v, f)  # noqa: E731
                        print(f"  {m:38s} {g:8s} {s['modelled']:>4d}/{s['of']:<4d} {fmt(s['hd_mean'], '8.4f')} "
                              f"{fmt(s['hd_median'], '7.4f')} {fmt(s['vs_lod1_mean_hd'], '8.3f')} "
                              f"{fmt(s['better_than_lod1'], '7.0%')} {fmt(s['chamfer_mean'], '8.4f')} "
                              f"{fmt(s['vs_lod1_mean_chamfer'], '8.3f')} {fmt(s['triangles_median'], '5.0f')}")
                print("  party walls left out of both surfaces:")
                print(f"  {'method':38s} {'group':8s} {'HD mean':>8s} {'vs LOD1':>8s} {'better':>7s} {'chamfer':>8s} "
                      f"{'vs LOD1':>8s}")
                for g, summ in summary.items():
                    for m, s in summ.items():
                        print(f"  {m:38s} {g:8s} {fmt(s['hd_open_mean'], '8.4f')} {fmt(s['vs_lod1_mean_hd_open'], '8.3f')} "
                              f"{fmt(s['better_than_lod1_open'], '7.0%')} {fmt(s['chamfer_open_mean'], '8.4f')} "
                              f"{fmt(s['vs_lod1_mean_chamfer_open'], '8.3f')}")
        result["datasets"].append(entry)
    if args.out:
        args.out.write_text(json.dumps(result, indent=1) + "\n")
        print(f"\nwrote {args.out}")


if __name__ == "__main__":
    main()
