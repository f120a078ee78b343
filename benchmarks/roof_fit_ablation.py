"""What each rule of the learning-free roof fit buys: the fitted candidate against the dense points,
one rule added at a time, on Delft (real AHN3, dense and thinned) and on synthetic airborne scans.

    python benchmarks/roof_fit_ablation.py [--synthetic 100] [-o docs/bench/roof_fit_ablation.json]

Per building, what ``arcpro run`` decides without the model: the fitted parts
(:func:`arcpro_geo.refine.parts_fit.fit_parts`, with the flat-at-percentile variant where that rule
is on) against the footprint LOD1 extrusion, the better fit to the building's own points kept.
What is kept is then measured against the DENSE points (Delft: every class-6 point of the full
scan inside the footprint; synthetic: a 20 points/m2 scan of the same program): the RMSE of
point-to-surface distances, median and mean over the buildings with at least 3 points, and how
often the LOD1 was kept. Delft's thinning is ``benchmarks/delft_gis.py``'s (seed 0); the synthetic
programs are ``synth_program`` draws (seeds 1000 + k) scanned by ``scan_building`` at the density.

Each configuration adds one rule to the previous one (module constants of
:mod:`arcpro_geo.refine.parts_fit` and :mod:`arcpro_geo.refine.roof_fit`); the last is the
shipped default. Timings are the parts fit's CPU per building, measured in the same run.
"""
from __future__ import annotations

import argparse
import json
import math
import platform
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from delft_gis import LOD1_PERCENTILE, thin  # noqa: E402

#: (name, overrides of the previous configuration). "min_fit_points" and "flats_variant" are the
#: model pass's rules (processing.modelpass), "max_parts" the run's --roof-fit-parts.
STEPS = [
    ("before", {"MIN_PART_POINTS": 25, "NOISE_FLOOR_M": 0.0, "MIN_PART_AREA_M2": 12.0, "max_parts": 4,
                "FACADE_DROP_M": math.inf, "TAU_M": 0.6, "MIN_PART_WIDTH_M": 0.0, "MAX_PITCH_DEG": 89.9,
                "flats_variant": False, "min_fit_points": 10}),
    ("+ parts of 3 points, noise floor, fit from 3 points", {"MIN_PART_POINTS": 3, "NOISE_FLOOR_M": 0.1,
                                                             "min_fit_points": 3}),
    ("+ parts of 4 m2, up to 6", {"MIN_PART_AREA_M2": 4.0, "max_parts": 6}),
    ("+ facade points out of the height fit", {"FACADE_DROP_M": 1.5}),
    ("+ outlier threshold 1.0 m (was 0.6)", {"TAU_M": 1.0}),
    ("+ parts >= 1 m wide, roofs <= 70 deg", {"MIN_PART_WIDTH_M": 1.0, "MAX_PITCH_DEG": 70.0}),
    ("+ flat parts at the LOD1 percentile too, ties to 1e-6 m (default)", {"flats_variant": True}),
]


def delft_cases(keep: float, dense: dict, tmp: Path):
    from arcpro_geo.bench.datasets import shared_data_root
    from arcpro_geo.tiling import TilingOptions, TilingPlan
    import shapely.affinity

    d = shared_data_root() / "delft"
    laz = thin([d / "ahn3_cropped_1.laz", d / "ahn3_cropped_2.laz"], keep, tmp)
    plan = TilingPlan.prepare([str(p) for p in laz], str(d / "bgt_pand.sqlite"), TilingOptions(points_crs="EPSG:28992"))
    out = []
    for t in plan.iter_building_tiles():
        if t.id not in dense or t.n_points < 3:
            continue
        fp = shapely.affinity.translate(t.footprint.polygon, -float(t.origin[0]), -float(t.origin[1]))
        out.append((t.id, t.xyz_local.astype(np.float64), dense[t.id].xyz_world() - t.origin, fp))
    return out


def synthetic_cases(density: float, n: int):
    import shapely.geometry

    from arcpro_geo.synth.airborne import AirborneConfig, scan_building
    from arcpro_geo.synth.cadastre import cadastral_footprint
    from arcpro_geo.synth.config import DEFAULT_CONFIG
    from arcpro_geo.synth.trees import synth_program

    out = []
    for k in range(n):
        rng = np.random.default_rng(1000 + k)
        program, _ = synth_program(rng, DEFAULT_CONFIG)
        fp = shapely.geometry.Polygon(cadastral_footprint(program, rng))
        sparse = scan_building(program, rng, AirborneConfig(density_ppm2=(density, density))).points
        dense = scan_building(program, rng, AirborneConfig(density_ppm2=(20.0, 20.0), max_rays=20000)).points
        if len(sparse) < 3 or len(dense) < 10:
            continue
        g = (0.0, 0.0, program.ground_z)
        out.append((f"s{k}", sparse - g, dense - g, fp))
    return out


def configure(cfg: dict):
    import arcpro_geo.refine.parts_fit as pf
    import arcpro_geo.refine.roof_fit as rf

    for k, v in cfg.items():
        if k == "MAX_PITCH_DEG":
            rf.MAX_PITCH_DEG = v
        elif k.isupper():
            setattr(pf, k, v)


def measure(cases, cfg: dict) -> dict:
    from arcpro_geo.compiler import CompileError, compile_program
    from arcpro_geo.metrics.fit import point_fit
    from arcpro_geo.processing.modelpass import FIT_TIE_M, _flats_at_percentile
    from arcpro_geo.processing.prior import lod1_program
    from arcpro_geo.refine.outline import simplify_outline
    from arcpro_geo.refine.parts_fit import fit_parts

    configure(cfg)
    rmse, kept_lod1, seconds = [], 0, 0.0
    for _, pts, dense, fp in cases:
        lod1 = lod1_program(fp, pts, LOD1_PERCENTILE)
        if lod1 is None:
            continue
        lm = compile_program(lod1)
        best = (point_fit(pts, lm).rmse_m, lm, True)
        ring = simplify_outline(fp)
        if ring is not None and len(pts) >= cfg["min_fit_points"]:
            t0 = time.process_time()
            parts = fit_parts(ring, pts, cfg["max_parts"])
            seconds += time.process_time() - t0
            progs = [] if parts is None else [parts.program]
            if parts is not None and cfg["flats_variant"]:
                progs.append(_flats_at_percentile(parts.program, pts, LOD1_PERCENTILE))
            for prog in filter(None, progs):
                try:
                    m = compile_program(prog)
                except CompileError:
                    continue
                f = point_fit(pts, m).rmse_m
                if f <= best[0] + (FIT_TIE_M if best[2] and cfg["flats_variant"] else 0.0):
                    best = (f, m, False)
        rmse.append(point_fit(dense, best[1]).rmse_m)
        kept_lod1 += best[2]
    r = np.array(rmse)
    return {"buildings": len(r), "rmse_median_m": float(np.median(r)), "rmse_mean_m": float(r.mean()),
            "lod1_kept": int(kept_lod1), "fit_cpu_ms_per_building": 1000 * seconds / max(len(r), 1)}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--synthetic", type=int, default=100, help="synthetic programs per density (0: none)")
    ap.add_argument("-o", "--out", type=Path, default=None)
    args = ap.parse_args()

    from arcpro_geo.bench.datasets import shared_data_root
    from arcpro_geo.bench.quality import environment
    from arcpro_geo.tiling import TilingOptions, TilingPlan

    d = shared_data_root() / "delft"
    dense = {t.id: t for t in TilingPlan.prepare([str(d / "ahn3_cropped_1.laz"), str(d / "ahn3_cropped_2.laz")],
                                                 str(d / "bgt_pand.sqlite"), TilingOptions(points_crs="EPSG:28992"))
             .iter_building_tiles() if t.n_points > 0}
    sets = []
    with tempfile.TemporaryDirectory() as tmp:
        for keep, label in ((1.0, "delft 8.3 pts/m2"), (0.12, "delft ~1 pt/m2"), (0.036, "delft ~0.3 pt/m2")):
            sets.append((label, delft_cases(keep, dense, Path(tmp))))
    if args.synthetic:
        for density in (8.0, 1.0, 0.3):
            sets.append((f"synthetic {density:g} pts/m2", synthetic_cases(density, args.synthetic)))
    configs, cfg = [], {}
    for name, change in STEPS:
        cfg = {**cfg, **change}
        configs.append((name, dict(cfg)))
    rows = []
    print(f"{'configuration':52s} " + " ".join(f"{label:>22s}" for label, _ in sets))
    for name, c in configs:
        got = {label: measure(cases, c) for label, cases in sets}
        rows.append({"configuration": name, "settings": {k: (None if v == math.inf else v) for k, v in c.items()},
                     "results": got})
        print(f"{name:52s} " + " ".join(f"{g['rmse_median_m']:6.3f} {g['rmse_mean_m']:6.3f} {g['lod1_kept']:3d} "
                                        f"{g['fit_cpu_ms_per_building']:4.0f}" for g in got.values()), flush=True)
    print("(each set: median and mean RMSE against the dense points in m, LOD1 kept, fit CPU ms per building)")
    if args.out:
        args.out.write_text(json.dumps({"command": " ".join(["python", "benchmarks/roof_fit_ablation.py", *sys.argv[1:]]),
                                        "environment": environment(), "python": platform.python_version(),
                                        "lod1_percentile": LOD1_PERCENTILE, "steps": rows}, indent=1) + "\n")
        print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
