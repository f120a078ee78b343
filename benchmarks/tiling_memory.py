"""Peak RSS of the tiling alone (no model): ``TilingPlan.prepare`` and one pass over every tile of a
demo city folder (``points_*.laz`` + ``footprints.gpkg``, as bench_scale.py makes them).

    .venv/bin/python benchmarks/tiling_memory.py CITY_DIR [CITY_DIR ...]

Prints one JSON line per city: the RSS after ``prepare``, when the first building tile comes out
(every file has been streamed into the point assigner by then) and the peak (sampled every 50 ms).
"""
import glob
import json
import sys
import threading
import time

import psutil

from arcpro_geo.tiling import TilingOptions, TilingPlan


def measure(city: str) -> dict:
    pts = sorted(glob.glob(city + "/points_*.laz"))
    fp = city + "/footprints.gpkg"
    proc = psutil.Process()
    peak, stop = [0], [False]

    def sample():
        while not stop[0]:
            peak[0] = max(peak[0], proc.memory_info().rss)
            time.sleep(0.05)

    th = threading.Thread(target=sample, daemon=True)
    th.start()
    rss0 = proc.memory_info().rss
    plan = TilingPlan.prepare(pts, fp, TilingOptions())
    rss_plan = proc.memory_info().rss
    n, first = 0, None
    for _ in plan.iter_building_tiles():
        if first is None:
            first = proc.memory_info().rss
        n += 1
    stop[0] = True
    th.join()
    mb = lambda b: round(b / 2**20, 1)  # noqa: E731
    return {"city": city, "buildings": n, "rss_start_mb": mb(rss0), "rss_after_prepare_mb": mb(rss_plan),
            "rss_at_first_tile_mb": mb(first or 0), "peak_mb": mb(peak[0])}


if __name__ == "__main__":
    for c in sys.argv[1:]:
        print(json.dumps(measure(c)), flush=True)
