"""What each rule of the learning-free roof fit buys: the fitted candidate against the dense points,
one rule added at a time, on Delft (real AHN3, dense and thinned) and on synthetic airborne scans.

    python benchmarks/roof_fit_ablation.py [--synthetic 100] [-o docs/bench/roof_fit_ablation.json]

Per building, what ``arcpro run`` decides without the model: the model pass itself
(:func:`arcpro_geo.processing.modelpass._few_points` with a floor above every building's points, so
the model is never asked) fits the parts (:func:`arcpro_geo.refine.parts_fit.fit_parts`, with the
flat-at-percentile variant where that rule is on) and keeps them or the footprint LOD1 extrusion,
whichever fits the building's own points better, exactly as in a run. What is kept is then
measured against the DENSE points (Delft: every class-6 point of the full scan inside the
footprint; synthetic: a 20 points/m2 scan of the same program): the RMSE of point-to-surface
distances, median and mean over the buildings with at least 3 points, and how often the LOD1 was
kept. Delft's thinning is ``benchmarks/delft_gis.py``'s (seed 0), the tiles are the run's; the
synthetic programs are ``synth_program`` draws (seeds 1000 + k) scanned by ``scan_building`` at the
density.

Each configuration adds one rule to the previous one (module constants of
:mod:`arcpro_geo.refine.parts_fit`, :mod:`arcpro_geo.refine.roof_fit` and
:mod:`arcpro_geo.processing.modelpass`); the last is the
shipped default. Timings, measured in the same run: the pass's CPU per building (parts fit, compiles,
fits, verdict) and the parts fit's own share of it.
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
    ("before", {"MIN_GAIN": 0.15, "MIN_PART_POINTS": 25, "NOISE_FLOOR_M": 0.0, "MIN_PART_AREA_M2": 12.0, "max_parts": 4,
                "FACADE_DROP_M": math.inf, "TAU_M": 0.6, "MIN_PART_WIDTH_M": 0.0, "MAX_PITCH_DEG": 89.9,
                "flats_variant": False, "min_fit_points": 10, "STEP_JUMP_M": math.inf, "BOX_CANDIDATES": 0}),
    ("+ parts of 3 points, noise floor, fit from 3 points", {"MIN_PART_POINTS": 3, "NOISE_FLOOR_M": 0.1,
                                                             "min_fit_points": 3}),
    ("+ parts of 4 m2, up to 6", {"MIN_PART_AREA_M2": 4.0, "max_parts": 6}),
    ("+ facade points out of the height fit", {"FACADE_DROP_M": 1.5}),
    ("+ outlier threshold 1.0 m (was 0.6)", {"TAU_M": 1.0}),
    ("+ parts >= 1 m wide, roofs <= 70 deg", {"MIN_PART_WIDTH_M": 1.0, "MAX_PITCH_DEG": 70.0}),
    ("+ flat parts at the LOD1 percentile too, ties to 1e-6 m", {"flats_variant": True}),
    ("+ cuts where the heights step", {"STEP_JUMP_M": 1.0}),
    ("+ corner boxes", {"BOX_CANDIDATES": 2}),
    ("+ parts of 2 m2, a gain of 8 % (default)", {"MIN_PART_AREA_M2": 2.0, "MIN_GAIN": 0.08}),
]


def delft_cases(keep: float, dense: dict, tmp: Path):
    from arcpro_geo.bench.datasets import shared_data_root
    from arcpro_geo.tiling import TilingOptions, TilingPlan

    d = shared_data_root() / "delft"
    laz = thin([d / "ahn3_cropped_1.laz", d / "ahn3_cropped_2.laz"], keep, tmp)
    plan = TilingPlan.prepare([str(p) for p in laz], str(d / "bgt_pand.sqlite"), TilingOptions(points_crs="EPSG:28992"))
    return [(t.id, t, dense[t.id].xyz_world()) for t in plan.iter_building_tiles()
            if t.id in dense and t.n_points >= 3]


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
        out.append((f"s{k}", _tile(f"s{k}", fp, sparse, program.ground_z), dense))
    return out


def _tile(bid: str, footprint, pts: np.ndarray, ground_z: float):
    """What the model pass reads of a tiling BuildingTile: the footprint, its points in the frame of
    an origin at the ground, as float32 (as the tiling hands them over)."""
    from types import SimpleNamespace

    origin = np.array([0.0, 0.0, ground_z])
    xyz = (pts - origin).astype(np.float32)
    return SimpleNamespace(id=bid, footprint=SimpleNamespace(polygon=footprint), origin=origin, xyz_local=xyz,
                           n_points=len(xyz), stats=SimpleNamespace(note=None), tile=(0, 0))


def configure(cfg: dict):
    import arcpro_geo.processing.modelpass as mp
    import arcpro_geo.refine.parts_fit as pf
    import arcpro_geo.refine.roof_fit as rf

    for k, v in cfg.items():
        if k == "MAX_PITCH_DEG":
            rf.MAX_PITCH_DEG = v
        elif k.isupper():
            setattr(pf, k, v)
    mp.MIN_FIT_POINTS = cfg["min_fit_points"]
    mp.FLATS_VARIANT = cfg["flats_variant"]
    mp.FIT_TIE_M = 1e-6 if cfg["flats_variant"] else 0.0


def measure(cases, cfg: dict) -> dict:
    from arcpro_geo.metrics.fit import point_fit
    from arcpro_geo.processing.modelpass import PassOptions, _few_points

    configure(cfg)
    opts = PassOptions(roof_fit_parts=cfg["max_parts"], lod1_percentile=LOD1_PERCENTILE)
    rmse, kept_lod1, cpu, fit_s = [], 0, 0.0, 0.0
    for _, tile, dense in cases:
        t0 = time.process_time()
        r = _few_points(tile, 10 ** 9, opts)  # the run's choice, the model never asked
        cpu += time.process_time() - t0
        if r.model is None:
            raise RuntimeError(f"{tile.id}: the pass gave no model ({r.status}, {r.reason}: {r.message})")
        fit_s += r.timings_s.get("roof_fit", 0.0)
        rmse.append(point_fit(dense, r.model).rmse_m)
        kept_lod1 += r.source == "lod1"
    r = np.array(rmse)
    n = max(len(r), 1)
    return {"buildings": len(r), "rmse_median_m": float(np.median(r)), "rmse_mean_m": float(r.mean()),
            "lod1_kept": int(kept_lod1), "pass_cpu_ms_per_building": 1000 * cpu / n,
            "roof_fit_ms_per_building": 1000 * fit_s / n}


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
                                        f"{g['pass_cpu_ms_per_building']:4.0f}" for g in got.values()), flush=True)
    print("(each set: median and mean RMSE against the dense points in m, LOD1 kept, pass CPU ms per building)")
    if args.out:
        args.out.write_text(json.dumps({"command": " ".join(["python", "benchmarks/roof_fit_ablation.py", *sys.argv[1:]]),
                                        "environment": environment(), "python": platform.python_version(),
                                        "lod1_percentile": LOD1_PERCENTILE, "steps": rows}, indent=1) + "\n")
        print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
