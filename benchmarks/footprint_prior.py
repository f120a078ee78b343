"""The footprint prior on and off, side by side (the tables of docs/run.md).

    .venv/bin/python benchmarks/footprint_prior.py -o docs/bench/footprint_prior.json

Runs ``arcpro run`` with the shipped model (or ``--model``) on the demo city (``arcpro demo``'s
60 footprints, seed 0) and on Delft (../shared/data/delft: both LAZ files, the BGT footprints),
each with ``--footprint-prior`` and ``--no-footprint-prior``, with the LOD1 fallback, the fitted
roof candidates and the height refit disabled (``--no-fit-vs-lod1 --fallback-rmse-m 1e9 --no-roof-fit
--no-height-refit``) so that both sides are the model's raw predictions. Fit = point-to-surface
distance of each building's own points (m), over the buildings with a program.
"""
from __future__ import annotations

import argparse
import json
import shutil
import sys
import tempfile
from pathlib import Path

import numpy as np


def _fits(run_dir: Path) -> tuple[list[dict], dict]:
    lines = [json.loads(l) for l in (run_dir / "programs.jsonl").read_text().splitlines() if l.strip()]
    verdicts = {v: sum(l["verdict"] == v for l in lines) for v in ("ok", "degraded", "skipped", "failed")}
    return [l for l in lines if l.get("program") and l.get("fit_rmse") is not None], verdicts


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--model", default=None, help="checkpoint (default: the shipped model)")
    ap.add_argument("-o", "--out", type=Path, default=None)
    args = ap.parse_args()

    from arcpro_geo.bench.datasets import shared_data_root
    from arcpro_geo.bench.quality import environment
    from arcpro_geo.bench.report import describe_checkpoint
    from arcpro_geo.processing.options import RunOptions
    from arcpro_geo.processing.run import run_job
    from arcpro_geo.synth.city import make_demo_city

    work = Path(tempfile.mkdtemp(prefix="prior-"))
    city = make_demo_city(work / "city", n_buildings=60, seed=0)
    delft = shared_data_root() / "delft"
    inputs = {
        "demo": dict(points=tuple(map(str, city.laz_paths)), footprints=str(city.footprints_path),
                     footprint_layer=city.footprints_layer),
        "delft": dict(points=(str(delft / "ahn3_cropped_1.laz"), str(delft / "ahn3_cropped_2.laz")),
                      footprints=str(delft / "bgt_pand.sqlite"), points_crs="EPSG:28992"),
    }
    rows = []
    for data, kw in inputs.items():
        for prior in (False, True):
            out = work / f"{data}-{prior}"
            opts = RunOptions(**kw, out=str(out), model=args.model, footprint_prior=prior, fallback_rmse_m=1e9,
                              fit_vs_lod1=False, roof_fit=False, height_refit=False,
                              formats=("cityjson",), quiet=True)
            run_job(opts, show_progress=False)
            fits, verdicts = _fits(out)
            rmse = np.array([f["fit_rmse"] for f in fits])
            p90 = np.array([f["fit_p90"] for f in fits])
            rows.append({"data": data, "prior": prior, "n": len(fits), "mean_fit_rmse_m": float(rmse.mean()),
                         "median_fit_rmse_m": float(np.median(rmse)), "mean_fit_p90_m": float(p90.mean()),
                         "verdicts": verdicts})
            print(f"{data:6s} prior {'on ' if prior else 'off'} n {len(fits):4d} mean RMSE {rmse.mean():.3f} "
                  f"median {np.median(rmse):.3f} mean p90 {p90.mean():.3f} {verdicts}")
    shutil.rmtree(work, ignore_errors=True)
    if args.out:
        result = {"kind": "footprint_prior", "command": "python benchmarks/footprint_prior.py " + " ".join(sys.argv[1:]),
                  "model": describe_checkpoint(args.model), "fallback_rmse_m": 1e9, "fit_vs_lod1": False, "roof_fit": False,
                  "height_refit": False, "environment": environment(),
                  "rows": rows}
        args.out.parent.mkdir(parents=True, exist_ok=True)
        args.out.write_text(json.dumps(result, indent=1) + "\n")


if __name__ == "__main__":
    main()
