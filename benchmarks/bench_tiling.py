"""Tiling throughput and memory.

1. Throughput in points/s on ../shared/data/delft (both LAZ files, 160 footprints): the plain path
   (``assign="exact"``: shapely on every point near a footprint) and the fast one
   (``assign="raster"``, the default: a raster of footprint ids, exact tests only at the edges)
   side by side in one run, with their ratio; then every step of a pass timed alone (LAZ
   decompression single-threaded and parallel, reading chunks, a CRS transform, assignment both
   ways, the per-building step, the CSF terrain step). ``-o docs/bench/tiling.json`` writes it.
2. Peak RSS of a tiling pass over synthetic LAZ files of 2 M and 10 M points (same city layout,
   so the per-building point sets grow with the density), each pass in its own process so the
   peaks do not mix: streaming keeps RSS far below the size of the cloud itself; a pass restricted
   to one tile (the unit of parallel work) keeps it flat.

    python benchmarks/bench_tiling.py [--sizes 2000000 10000000] [--keep DIR] [-o docs/bench/tiling.json]
    python benchmarks/bench_tiling.py --skip-memory -o docs/bench/tiling.json
"""
from __future__ import annotations

import argparse
import json
import os
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from arcpro_geo.bench.speed import _best  # noqa: E402  (best-of-N wall time, shared with arcpro bench speed)

ROOT = Path(__file__).resolve().parents[1]
DELFT = ROOT.parent / "shared" / "data" / "delft"


def child(laz: str, fp: str, tile: str | None) -> None:
    """Run one tiling pass and print JSON with its peak RSS (used in a subprocess)."""
    from arcpro_geo.tiling import TilingOptions, TilingPlan

    plan = TilingPlan.prepare([laz], fp, TilingOptions(chunk_size=500_000, tile_size_m=120.0))
    tiles = None if tile is None else [next(iter(plan.tiles()))]
    base_mb = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024  # libraries + footprints
    t0 = time.perf_counter()
    n_tiles = n_pts = 0
    for t in plan.iter_building_tiles(tiles):
        n_tiles += 1
        n_pts += t.n_points
    dt = time.perf_counter() - t0
    rss_mb = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    print(json.dumps({"seconds": dt, "buildings": n_tiles, "building_points": n_pts,
                      "points_read": plan.summary.n_points_read, "peak_rss_mb": rss_mb,
                      "growth_mb": rss_mb - base_mb}))


def run_child(laz: Path, fp: Path, tile: bool) -> dict:
    cmd = [sys.executable, __file__, "--child", str(laz), str(fp)] + (["--one-tile"] if tile else [])
    out = subprocess.run(cmd, check=True, capture_output=True, text=True).stdout
    return json.loads(out.strip().splitlines()[-1])


def _pass(paths, fp, **opts):
    """One tiling pass (prepare outside the clock), returning (seconds, tiles, summary)."""
    from arcpro_geo.tiling import TilingOptions, TilingPlan

    plan = TilingPlan.prepare(paths, fp, TilingOptions(points_crs="EPSG:28992", **opts))
    t0 = time.perf_counter()
    tiles = list(plan.iter_building_tiles())
    return time.perf_counter() - t0, tiles, plan.summary


def delft_passes(paths, fp, repeats: int) -> dict:
    """The plain path (assign=exact) and the fast one (assign=raster) side by side, interleaved,
    best of ``repeats``; the two give the same tiles (checked here too)."""
    rows: dict[str, dict] = {}
    for name, opts in (("exact", {"assign": "exact"}), ("raster", {"assign": "raster"}),
                       ("raster_chunk_100k", {"assign": "raster", "chunk_size": 100_000})):
        rows[name] = {"options": opts, "seconds": float("inf")}
    tiles = {}
    for _ in range(repeats):
        for name, row in rows.items():
            dt, t, summary = _pass(paths, fp, **row["options"])
            row["seconds"] = min(row["seconds"], dt)
            row["points"] = summary.n_points_read
            row["buildings"] = len(t)
            tiles[name] = t
    for row in rows.values():
        row["points_per_s"] = row["points"] / row["seconds"]
    same = all(np.array_equal(a.xyz_local, b.xyz_local) and a.ground == b.ground
               for a, b in zip(tiles["exact"], tiles["raster"])) and len(tiles["exact"]) == len(tiles["raster"])
    return {"passes": rows, "ratio_raster_over_exact": rows["raster"]["points_per_s"] / rows["exact"]["points_per_s"],
            "same_tiles": bool(same)}


def delft_steps(paths, fp, repeats: int) -> dict:
    """Per step of a pass, each timed alone (best of ``repeats``), in M points/s of the input."""
    import laspy
    import pyproj

    from arcpro_geo.tiling import TilingOptions, TilingPlan
    from arcpro_geo.tiling.assign import PointAssigner
    from arcpro_geo.tiling.raster import CloudRaster, ground_model

    opts = TilingOptions(points_crs="EPSG:28992")
    plan = TilingPlan.prepare(paths, fp, opts)
    n = sum(s.info.count for s in plan.sources)
    steps: dict[str, dict] = {}

    def add(name, seconds, note):
        steps[name] = {"seconds": seconds, "M_points_per_s": n / seconds / 1e6, "note": note}

    for backend in (laspy.LazBackend.Lazrs, laspy.LazBackend.LazrsParallel):
        def decode(backend=backend):
            for p in paths:
                with laspy.open(p, laz_backend=backend) as r:
                    for _ in r.chunk_iterator(opts.chunk_size):
                        pass
        add(f"laz_decompress_{backend.name}", _best(decode, repeats),
            "laspy chunk_iterator, raw records only (all dimensions: point format 1 is not layered, so "
            "decompression_selection cannot skip any)")
    steps.update(_layered_decode(repeats))
    chunks: list = []

    def read():
        chunks.clear()
        for s in plan.sources:
            chunks.extend(s.iter_chunks(opts.chunk_size, plan.crs))
    add("read_chunks", _best(read, repeats), "LasSource.iter_chunks: decompression + scaled x/y/z, classes, "
        "returns, intensity as arrays")
    tr = pyproj.Transformer.from_crs("EPSG:28992", "EPSG:25831", always_xy=True)
    add("crs_transform", _best(lambda: [tr.transform(c.x, c.y) for c in chunks], repeats),
        "pyproj x/y EPSG:28992 -> EPSG:25831 of every point (not applied on Delft: points and footprints share "
        "EPSG:28992; this is its cost when a file is in another CRS)")
    fps = list(plan.footprints)
    for method in ("exact", "raster"):
        box = {}

        def setup(method=method):
            box["a"] = PointAssigner(fps, opts.buffer_m, opts.ground_ring_m, method)

        def assign():
            a = PointAssigner(fps, opts.buffer_m, opts.ground_ring_m, method)
            for c in chunks:
                a.add(c)
            box["a"] = a
        t_setup = _best(setup, repeats)
        t_all = _best(assign, repeats)
        built = "footprint raster" if method == "raster" else "STRtree"
        add(f"assign_{method}", t_all, f"PointAssigner(method={method!r}): setup {t_setup * 1e3:.0f} ms "
            f"(buffers, {built}) + every chunk")
        steps[f"assign_{method}"]["setup_seconds"] = t_setup
    a = box["a"]
    classes, _ = plan._resolve_classes(a)
    plan.ground = None
    parts = [a.take(i) for i in range(len(fps))]

    def finish():
        for i, f in enumerate(fps):
            a._parts[i] = _refill(parts[i])
            plan._finish(f, a, i, classes)
    add("per_building", _best(finish, repeats), "per footprint: gather its points, ring ground estimate, "
        "class selection, BuildingTile")

    def terrain():
        r = CloudRaster.covering(plan.coverage.bounds, opts.raster_cell_m)
        for c in chunks:
            r.add(c, (6,), opts.ground_classes)
        ground_model(r, "csf", min_height_m=opts.min_height_above_ground_m)
    add("terrain_csf", _best(terrain, 1), "CloudRaster of every point + CSF terrain model + vegetation mask: the "
        "ground step of a cloud without ground classes (Delft has them, so its pass uses the ring instead)")
    return {"points": n, "chunk_size": opts.chunk_size, "steps": steps}


def _layered_decode(repeats: int) -> dict:
    """LAS 1.4 point format 7 (layered LAZ): all layers vs the reader's selection (x/y/returns, z,
    classification, intensity, RGB), on a synthetic file of Delft's size (Delft itself is format 1,
    one stream, where no selection is possible)."""
    import laspy

    from arcpro_geo.tiling.points import _las_selection

    n = 848_942
    rng = np.random.default_rng(0)
    h = laspy.LasHeader(point_format=7, version="1.4")
    h.scales, h.offsets = [0.001] * 3, [85000, 446000, 0]
    las = laspy.LasData(h)
    las.x, las.y, las.z = 85000 + rng.uniform(0, 300, n), 446000 + rng.uniform(0, 300, n), rng.uniform(-2, 30, n)
    las.classification = rng.integers(0, 10, n).astype(np.uint8)
    las.intensity = rng.integers(0, 4096, n).astype(np.uint16)
    las.gps_time = np.sort(rng.uniform(0, 1e5, n))
    las.return_number = rng.integers(1, 3, n)
    las.number_of_returns = np.maximum(las.return_number, rng.integers(1, 3, n))
    las.red, las.green, las.blue = (rng.integers(0, 65535, n) for _ in range(3))
    las.point_source_id = rng.integers(0, 500, n)
    with tempfile.TemporaryDirectory() as d:
        path = Path(d) / "format7.laz"
        las.write(path)
        out = {}
        for name, sel in (("all_layers", None), ("reader_selection", _las_selection())):
            kw = {} if sel is None else {"decompression_selection": sel}

            def decode(kw=kw):
                with laspy.open(path, laz_backend=laspy.LazBackend.Lazrs, **kw) as r:
                    for _ in r.chunk_iterator(1_000_000):
                        pass
            t = _best(decode, repeats)
            out[f"laz14_format7_decompress_{name}"] = {
                "seconds": t, "M_points_per_s": n / t / 1e6,
                "note": f"synthetic LAS 1.4 format 7, {n:,} random points, lazrs single-threaded, "
                        + ("every layer" if sel is None else "only the layers LasSource reads")}
        return out


def _refill(p):
    from arcpro_geo.tiling.assign import _Parts

    return _Parts(xyz=[p.xyz], cls=[p.classification] if p.classification is not None else [None],
                  ring_z=[p.ring_z], ring_cls=[p.ring_classification] if p.ring_classification is not None else [None],
                  sources=set(range(p.n_files)))


def bench_delft(repeats: int) -> dict | None:
    paths = [DELFT / "ahn3_cropped_1.laz", DELFT / "ahn3_cropped_2.laz"]
    fp = DELFT / "bgt_pand.sqlite"
    if not paths[0].exists():
        print("delft data not found, skipping throughput")
        return None
    print("== throughput on delft (848,942 points, 160 footprints), plain path vs fast path ==")
    passes = delft_passes(paths, fp, repeats)
    for name, row in passes["passes"].items():
        print(f"{name:>18}: {row['seconds']:6.3f} s  {row['points_per_s'] / 1e6:6.2f} M points/s  "
              f"({row['buildings']} buildings)")
    print(f"ratio raster / exact: {passes['ratio_raster_over_exact']:.2f} (same tiles: {passes['same_tiles']})")
    steps = delft_steps(paths, fp, repeats)
    print("per step (each alone, best of", repeats, "):")
    for name, st in steps["steps"].items():
        print(f"  {name:>28}: {st['seconds'] * 1e3:7.1f} ms  {st['M_points_per_s']:7.2f} M points/s")
    return {"data": "../shared/data/delft: ahn3_cropped_1.laz + ahn3_cropped_2.laz, bgt_pand.sqlite",
            **passes, **steps}


def _environment() -> dict:
    """The repository's benchmark environment record (package versions, load) plus laspy's version and
    the 5/15-minute load: the timings depend on what else ran on the machine."""
    from importlib.metadata import version

    from arcpro_geo.bench.quality import environment

    env = environment()
    env["versions"]["laspy"] = version("laspy")
    env["versions"]["lazrs"] = version("lazrs")
    env["load_average_1_5_15"] = [round(v, 2) for v in os.getloadavg()]
    return env


def bench_memory(sizes: list[int], keep: str | None) -> list[dict]:
    from arcpro_geo.tiling.synthetic import make_scene, write_scene_footprints, write_scene_laz

    work = Path(keep or tempfile.mkdtemp(prefix="bench_tiling_"))
    work.mkdir(parents=True, exist_ok=True)
    scene = make_scene(n_side=16, spacing_m=30.0, seed=1)  # 256 buildings on 480 m x 480 m
    fp = Path(write_scene_footprints(scene, work / "footprints.gpkg"))
    print(f"\n== peak RSS, synthetic city of {len(scene.buildings)} buildings (files in {work}) ==")
    results, records = [], []
    for n in sizes:
        laz = work / f"city_{n}.laz"
        if not laz.exists():
            t0 = time.perf_counter()
            write_scene_laz(scene, laz, n, seed=1)
            print(f"wrote {laz.name}: {laz.stat().st_size / 1e6:.0f} MB in {time.perf_counter() - t0:.0f} s")
        full = run_child(laz, fp, tile=False)
        one = run_child(laz, fp, tile=True)
        cloud_mb = n * 25 / 1e6  # x, y, z float64 + class byte: the cloud held in memory
        results.append((n, full, one, cloud_mb))
        records.append({"points": n, "all_tiles": full, "one_tile": one, "cloud_in_memory_mb": cloud_mb})
        print(f"{n / 1e6:5.1f} M points: all tiles {full['peak_rss_mb']:5.0f} MB RSS "
              f"(+{full['growth_mb']:.0f} MB while streaming) "
              f"({full['points_read'] / full['seconds'] / 1e6:.2f} M pts/s, {full['buildings']} buildings, "
              f"{full['building_points'] / 1e6:.2f} M building points) | one tile {one['peak_rss_mb']:5.0f} MB (+{one['growth_mb']:.0f}) "
              f"| whole cloud in memory would be {cloud_mb:6.0f} MB")
    if len(results) >= 2:
        (n0, f0, o0, c0), (n1, f1, o1, c1) = results[0], results[-1]
        print(f"ratios {n1 / n0:.1f}x points: all-tiles RSS x{f1['peak_rss_mb'] / f0['peak_rss_mb']:.2f}, "
              f"one-tile RSS x{o1['peak_rss_mb'] / o0['peak_rss_mb']:.2f}, cloud size x{c1 / c0:.1f}; "
              f"growth while streaming: all tiles {f0['growth_mb']:.0f} -> {f1['growth_mb']:.0f} MB, "
              f"one tile {o0['growth_mb']:.0f} -> {o1['growth_mb']:.0f} MB")
    if keep is None:
        for p in work.iterdir():
            p.unlink()
        work.rmdir()
    return records


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--sizes", type=int, nargs="+", default=[2_000_000, 10_000_000])
    ap.add_argument("--keep", help="keep the synthetic files in this folder (reused on the next run)")
    ap.add_argument("--skip-delft", action="store_true")
    ap.add_argument("--skip-memory", action="store_true", help="only the Delft throughput")
    ap.add_argument("--repeats", type=int, default=3, help="best of this many passes per measurement")
    ap.add_argument("-o", "--out", help="write the Delft throughput record (JSON) here, e.g. docs/bench/tiling.json")
    ap.add_argument("--child", nargs=2, metavar=("LAZ", "FOOTPRINTS"), help=argparse.SUPPRESS)
    ap.add_argument("--one-tile", action="store_true", help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.child:
        child(args.child[0], args.child[1], "first" if args.one_tile else None)
        return
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    record = {"kind": "bench_tiling", "command": " ".join(["python", "benchmarks/bench_tiling.py"] + sys.argv[1:])}
    if not args.skip_delft:
        record["delft"] = bench_delft(args.repeats)
    if not args.skip_memory:
        record["memory_synthetic_city"] = bench_memory(args.sizes, args.keep)
    record["environment"] = _environment()
    if args.out:
        Path(args.out).parent.mkdir(parents=True, exist_ok=True)
        Path(args.out).write_text(json.dumps(record, indent=1, default=float) + "\n")
        print("wrote", args.out)


if __name__ == "__main__":
    main()
