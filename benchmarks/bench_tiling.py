"""Tiling throughput and memory.

1. Throughput in points/s on ../shared/data/delft (both LAZ files, 160 footprints), at two chunk
   sizes, measured side by side.
2. Peak RSS of a tiling pass over synthetic LAZ files of 2 M and 10 M points (same city layout,
   so the per-building point sets grow with the density), each pass in its own process so the
   peaks do not mix: streaming keeps RSS far below the size of the cloud itself; a pass restricted
   to one tile (the unit of parallel work) keeps it flat.

    python benchmarks/bench_tiling.py [--sizes 2000000 10000000] [--keep DIR]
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


def bench_delft() -> None:
    from arcpro_geo.tiling import TilingOptions, tile_buildings

    paths = [DELFT / "ahn3_cropped_1.laz", DELFT / "ahn3_cropped_2.laz"]
    if not paths[0].exists():
        print("delft data not found, skipping throughput")
        return
    print("== throughput on delft (848,942 points, 160 footprints) ==")
    rows = []
    for chunk in (1_000_000, 100_000):
        best = None
        for _ in range(3):
            t0 = time.perf_counter()
            tiles, summary = tile_buildings(paths, DELFT / "bgt_pand.sqlite",
                                            TilingOptions(points_crs="EPSG:28992", chunk_size=chunk))
            dt = time.perf_counter() - t0
            best = dt if best is None else min(best, dt)
        rows.append((chunk, best, summary.n_points_read / best, len(tiles)))
    for chunk, dt, pps, n in rows:
        print(f"chunk {chunk:>9,d}: {dt:6.2f} s  {pps / 1e6:6.2f} M points/s  ({n} buildings)")
    print(f"ratio chunk 100k / 1M throughput: {rows[1][2] / rows[0][2]:.2f}")


def bench_memory(sizes: list[int], keep: str | None) -> None:
    from arcpro_geo.tiling.synthetic import make_scene, write_scene_footprints, write_scene_laz

    work = Path(keep or tempfile.mkdtemp(prefix="bench_tiling_"))
    work.mkdir(parents=True, exist_ok=True)
    scene = make_scene(n_side=16, spacing_m=30.0, seed=1)  # 256 buildings on 480 m x 480 m
    fp = Path(write_scene_footprints(scene, work / "footprints.gpkg"))
    print(f"\n== peak RSS, synthetic city of {len(scene.buildings)} buildings (files in {work}) ==")
    results = []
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


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--sizes", type=int, nargs="+", default=[2_000_000, 10_000_000])
    ap.add_argument("--keep", help="keep the synthetic files in this folder (reused on the next run)")
    ap.add_argument("--skip-delft", action="store_true")
    ap.add_argument("--child", nargs=2, metavar=("LAZ", "FOOTPRINTS"), help=argparse.SUPPRESS)
    ap.add_argument("--one-tile", action="store_true", help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.child:
        child(args.child[0], args.child[1], "first" if args.one_tile else None)
        return
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    if not args.skip_delft:
        bench_delft()
    bench_memory(args.sizes, args.keep)


if __name__ == "__main__":
    main()
