"""``arcpro bench speed``: throughput of the model and the pipeline, ratios measured side by side.

All rows come from one run on one machine, so their ratios are meaningful even where absolute
numbers depend on the load (the development machine has 2 shared cores):

- decoding buildings/s: KV cache vs no cache (batched), batched vs one building at a time
  (cached); the same held-out synthetic buildings, greedy decoding, encode + decode + snap;
- encoder ms/building (batched; autograd is not disabled from outside the model package, so
  this is an upper bound);
- end-to-end predict + compile buildings/s with 1 and 2 worker processes (each loads the model
  once, one torch thread each);
- tiling throughput (points/s) on ../shared/data/delft (both LAZ files, 160 footprints);
- ``arcpro run`` on Delft with ``--workers 1`` and ``--workers 2`` (wall time, buildings/s).

Every timing is the best of ``repeats`` runs (the least disturbed by other load).
"""
from __future__ import annotations

import json
import os
import subprocess
import sys
import tempfile
import time
from concurrent.futures import ProcessPoolExecutor
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Callable

import numpy as np


@dataclass(frozen=True)
class SpeedRow:
    name: str
    value: float | None
    unit: str
    note: str = ""


@dataclass(frozen=True)
class SpeedResult:
    rows: tuple[SpeedRow, ...]
    ratios: tuple[SpeedRow, ...]
    model: dict | None
    settings: dict
    environment: dict = field(default_factory=dict)

    def to_json(self) -> dict:
        return {"kind": "speed", "rows": [asdict(r) for r in self.rows], "ratios": [asdict(r) for r in self.ratios],
                "model": self.model, "settings": self.settings, "environment": self.environment}


def _best(fn: Callable[[], object], repeats: int) -> float:
    best = float("inf")
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - t0)
    return best


def decode_rows(predictor, clouds: list[np.ndarray], repeats: int) -> list[SpeedRow]:
    from arcpro_geo.model.decode import Strategy

    n = len(clouds)
    cached, plain = Strategy(use_cache=True), Strategy(use_cache=False)
    t_cache = _best(lambda: predictor.predict(clouds, strategy=cached), repeats)
    t_plain = _best(lambda: predictor.predict(clouds, strategy=plain), repeats)
    t_single = _best(lambda: [predictor.predict([c], strategy=cached) for c in clouds], repeats)
    return [SpeedRow("predict batched, KV cache", n / t_cache, "buildings/s", f"{n} buildings, greedy"),
            SpeedRow("predict batched, no KV cache", n / t_plain, "buildings/s", f"{n} buildings, greedy"),
            SpeedRow("predict single, KV cache", n / t_single, "buildings/s", "one building per call")]


def encoder_row(predictor, clouds: list[np.ndarray], repeats: int) -> SpeedRow:
    from arcpro_geo.model.data import prepare_points
    from arcpro_geo.model.encoder import collate_voxels

    def run():
        prepared = [prepare_points(c, predictor.cfg) for c in clouds]
        coords, feats = collate_voxels([(c, f) for _, c, f in prepared])
        predictor.model.encode({"coords": coords, "feats": feats, "batch_size": len(clouds)})

    t = _best(run, repeats)
    return SpeedRow("encoder (voxelise + sparse conv)", 1000 * t / len(clouds), "ms/building",
                    "batched; autograd not disabled (upper bound)")


_WORKER = {}


def _worker_init(model_path: str | None) -> None:
    from arcpro_geo.model.predictor import Predictor

    _WORKER["p"] = Predictor.load(model_path)


def _worker_predict_compile(clouds: list[np.ndarray]) -> int:
    from arcpro_geo.compiler import CompileError, compile_program

    ok = 0
    for prog in _WORKER["p"].predict(clouds):
        try:
            compile_program(prog)
            ok += 1
        except CompileError:
            pass
    return ok


def end_to_end_rows(model_path: str | None, clouds: list[np.ndarray]) -> list[SpeedRow]:
    """Predict + compile with 1 and 2 worker processes (model loading not timed)."""
    import multiprocessing as mp

    rows = []
    env_threads = os.environ.get("OMP_NUM_THREADS")
    os.environ["OMP_NUM_THREADS"] = "1"  # one torch thread per worker process (spawned below)
    try:
        for workers in (1, 2):
            with ProcessPoolExecutor(workers, mp.get_context("spawn"), _worker_init, (model_path,)) as ex:
                list(ex.map(_worker_predict_compile, [clouds[:2]] * workers))  # warm up every worker
                chunk = max(1, len(clouds) // 8)  # several tasks per worker, batches still batched
                parts = [clouds[i:i + chunk] for i in range(0, len(clouds), chunk)]
                t0 = time.perf_counter()
                ok = sum(ex.map(_worker_predict_compile, parts))
                dt = time.perf_counter() - t0
            rows.append(SpeedRow(f"predict + compile, {workers} worker{'s' * (workers > 1)}", len(clouds) / dt,
                                 "buildings/s", f"{len(clouds)} buildings, {ok} compiled, 1 thread each"))
    finally:
        if env_threads is None:
            os.environ.pop("OMP_NUM_THREADS", None)
        else:
            os.environ["OMP_NUM_THREADS"] = env_threads
    return rows


def delft_paths(data_root=None) -> tuple[list[Path], Path] | None:
    from arcpro_geo.bench.datasets import shared_data_root

    d = (Path(data_root) if data_root else shared_data_root()) / "delft"
    laz = [d / "ahn3_cropped_1.laz", d / "ahn3_cropped_2.laz"]
    fp = d / "bgt_pand.sqlite"
    return (laz, fp) if all(p.is_file() for p in laz + [fp]) else None


def tiling_row(data_root=None, repeats: int = 2) -> SpeedRow:
    from arcpro_geo.tiling import TilingOptions, tile_buildings

    paths = delft_paths(data_root)
    if paths is None:
        return SpeedRow("tiling Delft", None, "M points/s", "Delft data not found: skipped")
    laz, fp = paths
    box = {}

    def run():
        box["r"] = tile_buildings(laz, fp, TilingOptions(points_crs="EPSG:28992"))

    t = _best(run, repeats)
    tiles, summary = box["r"]
    return SpeedRow("tiling Delft (2 LAZ, 160 footprints)", summary.n_points_read / t / 1e6, "M points/s",
                    f"{summary.n_points_read:,} points, {len(tiles)} buildings, {t:.2f} s")


def run_rows(model_path: str | None, data_root=None) -> list[SpeedRow]:
    """``arcpro run`` on Delft with 1 and 2 workers, in subprocesses (wall time incl. start-up)."""
    paths = delft_paths(data_root)
    if paths is None:
        return [SpeedRow("arcpro run Delft", None, "buildings/s", "Delft data not found: skipped")]
    laz, fp = paths
    rows = []
    for workers in (1, 2):
        with tempfile.TemporaryDirectory(prefix="bench_run_") as tmp:
            cmd = [sys.executable, "-m", "arcpro_geo.processing", "run", "--points", *map(str, laz),
                   "--footprints", str(fp), "--points-crs", "EPSG:28992", "--out", str(Path(tmp) / "run"),
                   "--workers", str(workers), "--quiet", "--formats", "cityjson"]
            if model_path:
                cmd += ["--model", str(model_path)]
            t0 = time.perf_counter()
            proc = subprocess.run(cmd, capture_output=True, text=True)
            dt = time.perf_counter() - t0
            report = Path(tmp) / "run" / "report.json"
            if proc.returncode not in (0, 1) or not report.is_file():
                msg = (proc.stderr or proc.stdout).strip().splitlines()[-1:] or ["no output"]
                return [SpeedRow("arcpro run Delft", None, "buildings/s",
                                 f"not available (exit {proc.returncode}: {msg[0][:160]})")]
            counts = json.loads(report.read_text()).get("counts", {})
            n = sum(counts.values())
        rows.append(SpeedRow(f"arcpro run Delft, --workers {workers}", n / dt, "buildings/s",
                             f"{n} footprints ({counts}), {dt:.1f} s wall incl. start-up"))
    return rows


def _ratio(rows: dict, a: str, b: str, name: str) -> SpeedRow | None:
    va, vb = rows.get(a), rows.get(b)
    if va is None or vb is None or not va.value or not vb.value:
        return None
    return SpeedRow(name, va.value / vb.value, "x")


def run_speed(predictor, model_path: str | None, model_info: dict | None, n_buildings: int = 32,
              repeats: int = 2, with_run: bool = True, data_root=None,
              log: Callable[[str], None] | None = None) -> SpeedResult:
    from arcpro_geo.bench.cases import load_cases
    from arcpro_geo.bench.quality import environment

    say = log or (lambda _m: None)
    cases, _ = load_cases("synthetic", limit=n_buildings, seed=0)
    clouds = [c.points_m for c in cases]
    rows: list[SpeedRow] = []
    say("decoding ...")
    rows += decode_rows(predictor, clouds, repeats)
    rows.append(encoder_row(predictor, clouds, repeats))
    say("end to end, 1 and 2 workers ...")
    rows += end_to_end_rows(model_path, clouds)
    say("tiling ...")
    rows.append(tiling_row(data_root))
    if with_run:
        say("arcpro run ...")
        rows += run_rows(model_path, data_root)
    by = {r.name: r for r in rows}
    ratios = [r for r in (
        _ratio(by, "predict batched, KV cache", "predict batched, no KV cache", "KV cache / no cache"),
        _ratio(by, "predict batched, KV cache", "predict single, KV cache", "batched / single"),
        _ratio(by, "predict + compile, 2 workers", "predict + compile, 1 worker", "2 workers / 1 worker (predict + compile)"),
        _ratio(by, "arcpro run Delft, --workers 2", "arcpro run Delft, --workers 1", "arcpro run: 2 workers / 1"),
    ) if r is not None]
    threads = os.environ.get("OMP_NUM_THREADS")
    command = (f"arcpro bench speed --buildings {n_buildings} --repeats {repeats}"
               + (f" --threads {threads}" if threads else "") + ("" if with_run else " --no-run")
               + (f" --model {model_path}" if model_path is not None else ""))
    settings = {"n_buildings": n_buildings, "repeats": repeats, "dataset": "synthetic held-out, seed 0",
                "command": command}
    return SpeedResult(tuple(rows), tuple(ratios), model_info, settings, environment())


def speed_markdown(result) -> str:
    d = result if isinstance(result, dict) else result.to_json()
    from arcpro_geo.bench.report import describe_model_line

    env = d.get("environment", {})
    load = f", load average {env['load_average_1m']:.1f} when it ended" if env.get("load_average_1m") is not None else ""
    lines = [f"### Speed ({env.get('cpus')} CPUs visible, OMP_NUM_THREADS={env.get('omp_num_threads')}{load})", ""]
    if env.get("load_average_1m") is not None and env.get("cpus") and env["load_average_1m"] > env["cpus"]:
        lines += ["Measured while the machine was shared (load above its CPU count): absolute rates are low; "
                  "the ratios, measured side by side in one run, are what to compare.", ""]
    if d.get("model"):
        lines += ["Model: " + describe_model_line(d["model"]), ""]
    lines += ["| measurement | value | unit | note |", "|---|---|---|---|"]
    for r in d["rows"]:
        v = "–" if r["value"] is None else f"{r['value']:.2f}"
        lines.append(f"| {r['name']} | {v} | {r['unit']} | {r['note']} |")
    lines += ["", "| ratio (same run) | value |", "|---|---|"]
    lines += [f"| {r['name']} | {r['value']:.2f}x |" for r in d["ratios"]]
    return "\n".join(lines)


def write_speed(result, out_dir) -> dict[str, Path]:
    from arcpro_geo.bench.report import _atomic_write

    d = result if isinstance(result, dict) else result.to_json()
    out = Path(out_dir)
    paths = {"md": out / "speed.md", "json": out / "speed.json"}
    _atomic_write(paths["md"], speed_markdown(d) + "\n")
    _atomic_write(paths["json"], json.dumps(d, indent=1) + "\n")
    return paths
