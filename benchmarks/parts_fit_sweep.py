"""The fitted roof candidate alone on Delft, under other values of the parts fit's constants.

    python benchmarks/parts_fit_sweep.py [--keep 1.0 --keep 0.12 --keep 0.036] [--parts 6] \
        [--config 'NAME={"MIN_PART_AREA_M2": 4.0}' ...] [-o docs/bench/parts_fit_sweep.json]

For each density (the thinning of ``delft_gis.py``: each point kept with probability ``keep``,
``numpy.random.default_rng(0)``) and each configuration (module constants of
``arcpro_geo.refine.parts_fit`` set over the shipped defaults; the first row is always the
defaults), the model pass's fitted candidate (``processing.modelpass._fitted_candidate``: the parts
fit, its flat variant, the compiler's checks, the step before where they refuse) is made for every
building with points, and measured as ``delft_gis.py`` measures it: the RMSE of the DENSE class-6
points to its surface. No model, no LOD1 choice: this isolates the fit. Printed per row: buildings,
median and mean RMSE, mean parts, median triangles, CPU seconds of the fits.
"""
from __future__ import annotations

import argparse
import json
import platform
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from delft_gis import thin  # noqa: E402


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--keep", action="append", type=float, default=None, help="default 1.0 0.12 0.036")
    ap.add_argument("--parts", type=int, default=6, help="most parts (the run's --roof-fit-parts)")
    ap.add_argument("--config", action="append", default=[], metavar='NAME={"CONSTANT": value}')
    ap.add_argument("-o", "--out", type=Path, default=None)
    args = ap.parse_args()

    import arcpro_geo.refine.parts_fit as pf
    from arcpro_geo.bench.datasets import shared_data_root
    from arcpro_geo.bench.quality import environment
    from arcpro_geo.compiler import compile_program
    from arcpro_geo.metrics import point_fit
    from arcpro_geo.processing import modelpass as mp
    from arcpro_geo.tiling import TilingOptions, TilingPlan

    configs = [("default", {})]
    for c in args.config:
        name, _, js = c.partition("=")
        change = json.loads(js)
        unknown = [k for k in change if not hasattr(pf, k)]
        if unknown:
            ap.error(f"not constants of arcpro_geo.refine.parts_fit: {unknown}")
        configs.append((name.strip(), change))
    defaults = {k: getattr(pf, k) for _, c in configs for k in c}
    d = shared_data_root() / "delft"
    laz = [d / "ahn3_cropped_1.laz", d / "ahn3_cropped_2.laz"]
    fp = str(d / "bgt_pand.sqlite")
    opts = TilingOptions(points_crs="EPSG:28992")

    def tiles_of(files):
        return {t.id: t for t in TilingPlan.prepare([str(p) for p in files], fp, opts).iter_building_tiles()
                if t.n_points > 0}

    dense = tiles_of(laz)
    passes = mp.PassOptions(roof_fit_parts=args.parts)
    result = {"command": " ".join(["python", "benchmarks/parts_fit_sweep.py", *sys.argv[1:]]),
              "environment": environment(), "python": platform.python_version(), "parts": args.parts,
              "defaults": {k: v for k, v in defaults.items()}, "densities": []}
    for keep in args.keep or [1.0, 0.12, 0.036]:
        with tempfile.TemporaryDirectory() as tmp:
            tiles = dense if keep >= 1.0 else tiles_of(thin(laz, keep, Path(tmp)))
            rows = []
            for name, change in configs:
                for k, v in {**defaults, **change}.items():
                    setattr(pf, k, v)
                rmse, parts, tris, t0 = [], [], [], time.process_time()
                for bid, t in tiles.items():
                    b = mp._Building(t, t.xyz_local.astype(np.float64), passes, 0.0)
                    cand = mp._fitted_candidate(b)
                    if cand is None:
                        continue
                    mesh = compile_program(cand[0], id=bid).to_trimesh()
                    pts = dense[bid].xyz_world()
                    c = pts.mean(axis=0)
                    mesh.apply_translation(-c)
                    rmse.append(point_fit(pts - c, mesh).rmse_m)
                    parts.append(len(cand[0].layers))
                    tris.append(len(mesh.faces))
                cpu = time.process_time() - t0
                row = {"configuration": name, "change": change, "buildings": len(rmse),
                       "rmse_median_m": float(np.median(rmse)), "rmse_mean_m": float(np.mean(rmse)),
                       "parts_mean": float(np.mean(parts)), "triangles_median": float(np.median(tris)),
                       "cpu_s": cpu}
                rows.append(row)
                print(f"keep {keep:<6g} {name:14s} {len(rmse):4d} buildings  median {row['rmse_median_m']:.4f}  mean "
                      f"{row['rmse_mean_m']:.4f}  parts {row['parts_mean']:.2f}  triangles {row['triangles_median']:.0f}"
                      f"  cpu {cpu:.1f} s", flush=True)
            for k, v in defaults.items():
                setattr(pf, k, v)
        result["densities"].append({"keep": keep, "rows": rows})
    if args.out:
        args.out.write_text(json.dumps(result, indent=1) + "\n")


if __name__ == "__main__":
    main()
