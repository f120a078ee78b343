"""Every way a user can get the CLI wrong (or the machine can fail under it), as one table: the
input, the command, the exit code it must give and a fragment of the message it must print on
stderr, and never a traceback. Exit codes are those of docs/cli.md."""
from __future__ import annotations

import errno
import json
import os
import signal
import sqlite3
import struct
import subprocess
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

import numpy as np
import pytest

from arcpro_geo.processing.cli import main

from test_run_common import REPO, base_args, inputs, read_lines  # noqa: F401  (fixture)

pytestmark = pytest.mark.timeout(300)
PROGRAM = ("Φ = SetGround(z={z})\n"
           "L1 = CreateLayer(parent=Φ, h=10.0, c=[(0.0, 0.0), (20.0, 0.0), (20.0, 10.0), (0.0, 10.0)])\n")


@dataclass(frozen=True)
class Case:
    name: str
    setup: Callable  # (inputs, tmp_path, monkeypatch) -> argv
    code: int
    fragment: str  # in stderr (stdout too for runs that finish and print their summary)
    check: Callable | None = None  # (tmp_path) -> None: what the run directory must hold afterwards


# --- inputs -----------------------------------------------------------------------------------------
def _laz_patched(inp, tmp, name: str, offset_of, data: bytes) -> str:
    """A copy of the scene's LAZ with ``data`` written at ``offset_of(header bytes)``."""
    raw = bytearray(Path(inp["points"]).read_bytes())
    at = offset_of(raw)
    raw[at:at + len(data)] = data
    path = tmp / name
    path.write_bytes(bytes(raw))
    return str(path)


def _run(inp, tmp, *extra, points=None, footprints=None):
    args = base_args(inp, tmp / "out", *extra)
    if points is not None:
        args[args.index("--points") + 1] = points
    if footprints is not None:
        args[args.index("--footprints") + 1] = footprints
    return args


def _header_field(offset: int, fmt: str, value):
    return lambda inp, tmp, mp: _run(inp, tmp, points=_laz_patched(inp, tmp, f"h{offset}.laz", lambda raw: offset,
                                                                   struct.pack(fmt, value)))


def _vlr_user_id(inp, tmp, mp):
    first_vlr = lambda raw: struct.unpack("<H", raw[94:96])[0] + 2  # header size, then reserved (2 bytes)
    return _run(inp, tmp, points=_laz_patched(inp, tmp, "vlr.laz", first_vlr, b"\xff\xfe\xfd"))


def _geographic_laz(inp, tmp, mp):
    import laspy
    import pyproj

    header = laspy.LasHeader(point_format=6, version="1.4")
    header.scales, header.offsets = np.array([1e-7, 1e-7, 1e-3]), np.array([4.37, 52.0, 0.0])
    header.add_crs(pyproj.CRS.from_epsg(4326))
    las = laspy.LasData(header)
    las.x, las.y, las.z = 4.37 + np.arange(50) * 1e-6, 52.0 + np.arange(50) * 1e-6, np.full(50, 3.0)
    path = tmp / "wgs84.laz"
    las.write(path)
    return _run(inp, tmp, points=str(path))


def _points_around_footprints(inp, tmp, mp):
    """Two clusters of points at opposite corners of a box that holds every footprint: the
    extents overlap, yet no point lies in or near any footprint."""
    import laspy
    import pyproj

    x0, y0, x1, y1 = (float(v) for v in __import__("shapely").total_bounds(_scene_boxes(inp)))
    header = laspy.LasHeader(point_format=6, version="1.4")
    header.scales, header.offsets = np.array([0.001, 0.001, 0.001]), np.array([x0, y0, 0.0])
    header.add_crs(pyproj.CRS.from_epsg(28992))
    las = laspy.LasData(header)
    k = np.arange(200) % 10
    las.x = np.where(np.arange(200) < 100, x0 - 60 + k, x1 + 50 + k)
    las.y = np.where(np.arange(200) < 100, y0 - 60 + k, y1 + 50 + k)
    las.z = np.full(200, 2.0)
    path = tmp / "corners.laz"
    las.write(path)
    return _run(inp, tmp, points=str(path))


def _all_nan_xyz(inp, tmp, mp):
    path = tmp / "nan.xyz"
    path.write_text("x y z\n" + "nan nan nan\n" * 20)
    return _run(inp, tmp, "--points-crs", "EPSG:28992", points=str(path))


def _footprints(inp, tmp, name: str, ids, geoms, layer=None, extra_layer=False):
    import geopandas

    path = tmp / name
    geopandas.GeoDataFrame({"name": ids}, geometry=geoms, crs="EPSG:28992").to_file(path, layer=layer or "a")
    if extra_layer:
        geopandas.GeoDataFrame({"name": ids}, geometry=geoms, crs="EPSG:28992").to_file(path, layer="b")
    return str(path)


def _scene_boxes(inp):
    import shapely

    return [shapely.box(b.x0, b.y0, b.x1, b.y1) for b in inp["scene"].buildings]


def _empty_id(inp, tmp, mp):
    boxes = _scene_boxes(inp)
    fp = _footprints(inp, tmp, "empty_id.gpkg", ["a"] + [""] + [f"b{i}" for i in range(len(boxes) - 2)], boxes)
    return _run(inp, tmp, "--id-field", "name", footprints=fp)


def _nan_footprint(inp, tmp, mp):
    import shapely

    boxes = _scene_boxes(inp)
    bad = shapely.Polygon([(boxes[0].bounds[0], boxes[0].bounds[1]), (float("nan"), 0.0), (boxes[0].bounds[2], 1.0)])
    fp = _footprints(inp, tmp, "nan_fp.gpkg", [f"b{i}" for i in range(len(boxes))] + ["nan_one"], boxes + [bad])
    return _run(inp, tmp, "--id-field", "name", footprints=fp)


def _nan_footprint_rejected(tmp):
    by_id = {l["id"]: l for l in read_lines(tmp / "out")}
    assert by_id["nan_one"]["verdict"] == "skipped" and by_id["nan_one"]["reason"] == "footprint_rejected"
    assert "nonfinite_coordinates" in by_id["nan_one"]["message"]


def _two_layers(inp, tmp, mp):
    boxes = _scene_boxes(inp)
    fp = _footprints(inp, tmp, "two.gpkg", [f"b{i}" for i in range(len(boxes))], boxes, extra_layer=True)
    return _run(inp, tmp, footprints=fp)


def _config(text: str):
    def setup(inp, tmp, mp):
        cfg = tmp / "job.toml"
        cfg.write_text(text)
        return ["run", "--config", str(cfg), "--model", inp["model"], "--quiet"]
    return setup


def _out_is_file(inp, tmp, mp):
    (tmp / "out").write_text("a file")
    return _run(inp, tmp)


def _out(path: str):
    return lambda inp, tmp, mp: [a if a != str(tmp / "out") else path for a in _run(inp, tmp)]


def _predict_out_is_file(flag: str):
    def setup(inp, tmp, mp):
        pts = tmp / "b.npy"
        np.save(pts, np.random.default_rng(0).random((50, 3)) * 10)
        (tmp / "taken").write_text("a file")
        return ["predict", str(pts), "--model", inp["model"], flag, str(tmp / "taken")]
    return setup


# --- faults injected into the machinery ---------------------------------------------------------------
class _Predictor:
    """The real tiny model with a fault read from ``fault``: ``raise_all`` (every call raises the
    same error), ``raise_for`` (a call with a cloud of this many points raises),
    ``sigterm_on_call`` (the n-th call sends SIGTERM to this process)."""

    def __init__(self, real, fault: dict):
        self.real, self.fault, self.calls = real, fault, 0
        self.model_id, self.model_hash = real.model_id, real.model_hash

    def predict(self, points, ground_z=None):
        self.calls += 1
        if self.fault.get("sigterm_on_call") == self.calls:
            os.kill(os.getpid(), signal.SIGTERM)
        if self.fault.get("raise_all"):
            raise RuntimeError("CUDA error: device-side assert triggered")
        if any(len(p) == self.fault.get("raise_for") for p in points):
            raise ValueError("decoder produced no statement")
        return self.real.predict(points, ground_z=ground_z)


def _with_predictor(mp, **fault) -> dict:
    import arcpro_geo.processing.modelpass as modelpass
    from arcpro_geo.processing import predictor as pred

    made: dict = {}

    def get(spec):
        if "p" not in made:
            made["p"] = _Predictor(pred.get_predictor(spec), fault)
        return made["p"]

    mp.setattr(modelpass, "get_predictor", get)
    return fault


def _broken_predictor(inp, tmp, mp):
    _with_predictor(mp, raise_all=True)
    return _run(inp, tmp)


def _one_building_fails(inp, tmp, mp):
    import arcpro_geo.processing.run as run

    fault = _with_predictor(mp)
    real_batches = run._batches

    def first_building_fails(tiles, batch_points, done, batch_buildings=None):
        for batch in real_batches(tiles, batch_points, done, batch_buildings):
            fault.setdefault("raise_for", batch[0].n_points)
            yield batch

    mp.setattr(run, "_batches", first_building_fails)
    return _run(inp, tmp, "--no-quiet")


def _one_failure_recorded(tmp):
    lines = read_lines(tmp / "out")
    failed = [l for l in lines if l["verdict"] == "failed"]
    assert failed and all(l["reason"] == "predict_failed" and l["fallback"] == "lod1" and l["program"]
                          for l in failed)
    rep = json.loads((tmp / "out" / "report.json").read_text())
    assert rep["counts"]["failed"] == len(failed) and [f["id"] for f in rep["failures"]] == [l["id"] for l in failed]


def _sigterm(inp, tmp, mp):
    _with_predictor(mp, sigterm_on_call=2)
    return _run(inp, tmp, "--batch-points", "2500")


def _sigterm_resumes(tmp):
    from test_run_common import manifest_count

    assert not (tmp / "out" / "report.json").exists()
    recorded = manifest_count(tmp / "out")
    assert recorded >= 1  # the rejected footprint and the first batch are kept
    return recorded


def _engine_dies(error_factory):
    def setup(inp, tmp, mp):
        import arcpro_geo.processing.run as run

        class Dying:
            def map(self, batches):
                next(iter(batches))
                raise error_factory()
                yield  # a generator, like the real engines

            def close(self, cancel=False):
                pass

        mp.setattr(run, "make_engine", lambda *a, **k: Dying())
        return _run(inp, tmp)
    return setup


def _killed_worker():
    from types import SimpleNamespace

    from distributed.scheduler import KilledWorker

    return KilledWorker("run_batch-abc", SimpleNamespace(address="tcp://127.0.0.1:40000"), 2)


def _broken_pool():
    from concurrent.futures.process import BrokenProcessPool

    return BrokenProcessPool("A process in the process pool was terminated abruptly")


def _disk_full(inp, tmp, mp):
    import arcpro_geo.processing.run as run

    def full(path, *a, **k):
        raise OSError(errno.ENOSPC, "No space left on device", str(path))

    mp.setattr(run, "write_programs", full)
    return _run(inp, tmp)


def _sqlite_full(inp, tmp, mp):
    from arcpro_geo.processing.manifest import RunManifest

    def full(self, result):
        raise sqlite3.OperationalError("database or disk is full")

    mp.setattr(RunManifest, "record", full)
    return _run(inp, tmp)


# --- program, filter -----------------------------------------------------------------------------------
def _program(text: str, name: str, *cmd: str):
    def setup(inp, tmp, mp):
        path = tmp / name
        path.write_text(text)
        return ["program", cmd[0], str(path), *cmd[1:]]
    return setup


def _corrupt_city(inp, tmp, mp):
    path = tmp / "bad.city.json"
    path.write_bytes(b"\xff\xfe{\"type\": \"CityJSON\"" + bytes(range(256)))
    return ["filter", str(path), "--where", "layers >= 1", "--ids"]


def _programs_jsonl(*extra: str):
    def setup(inp, tmp, mp):
        path = tmp / "programs.jsonl"
        prog = {"ground_z": 0.0, "layers": [{"name": "L1", "parent": None, "h": 3.0,
                                             "contour": [[0, 0], [4, 0], [4, 4], [0, 4]]}]}
        path.write_text(json.dumps({"id": "b1", "verdict": "ok", "program": prog}) + "\n"
                        + json.dumps({"id": "b2", "verdict": "skipped", "reason": "no_points", "program": None}) + "\n")
        return ["program", "show", str(path), *extra]
    return setup


CASES = [
    # points that cannot be used
    Case("points_in_geographic_crs_file", _geographic_laz, 3, "geographic CRS (EPSG:4326"),
    Case("points_crs_flag_geographic", lambda i, t, m: _run(i, t, "--points-crs", "EPSG:4326"), 2,
         "--points-crs): EPSG:4326 is a geographic CRS"),
    Case("las_x_scale_zero", _header_field(131, "<d", 0.0), 3, "LAS header field 'x scale' is 0.0"),
    Case("las_y_scale_nan", _header_field(139, "<d", float("nan")), 3, "LAS header field 'y scale' is nan"),
    Case("las_x_offset_inf", _header_field(155, "<d", float("inf")), 3, "LAS header field 'x offset' is inf"),
    Case("las_vlr_not_text", _vlr_user_id, 3, "variable-length record 0: field 'user id' is not valid text"),
    Case("no_point_near_any_footprint", _points_around_footprints, 3,
         "not one of the 200 points read from corners.laz lies in or around any of the 10 footprints"),
    Case("xyz_all_nan", _all_nan_xyz, 3, "nan.xyz: none of its 20 points has finite x, y and z"),
    # footprints
    Case("empty_string_id", _empty_id, 3, "id field 'name' is empty for feature 1"),
    Case("nan_footprint_coordinates", _nan_footprint, 0, "", _nan_footprint_rejected),
    Case("several_layers", _two_layers, 3, "choose one with --footprint-layer"),
    # configuration and output location
    Case("config_points_wrong_type", _config('points = 5\nfootprints = "f.gpkg"\nout = "o"\n'), 2,
         "option 'points' must be a path (string) or a list of paths, got int 5"),
    Case("config_footprints_wrong_type", _config('points = ["a.laz"]\nfootprints = 5\nout = "o"\n'), 2,
         "option 'footprints' must be a path (string)"),
    Case("out_is_a_file", _out_is_file, 2, "exists and is not a directory"),
    Case("out_read_only", _out("/sys/kernel"), 2, "/sys/kernel is not writable"),
    Case("out_parent_read_only", _out("/sys/arcpro-test/run"), 2, "cannot be created: /sys is not writable"),
    Case("predict_out_is_a_file", _predict_out_is_file("--out"), 2, "exists and is not a directory"),
    Case("predict_out_dir_is_a_file", _predict_out_is_file("--out-dir"), 2, "exists and is not a directory"),
    Case("predict_candidates_with_greedy", lambda i, t, m: _predict_out_is_file("--out")(i, t, m)[:4]
         + ["--candidates", "3"], 2, "--candidates: best-of-K needs --decoding beam or sample"),
    # the machinery fails
    Case("predictor_fails_on_every_building", _broken_predictor, 3,
         "failed on every one of the 9 buildings of a batch with the same error (RuntimeError: CUDA error"),
    Case("one_building_fails", _one_building_fails, 1, "predict_failed", _one_failure_recorded),
    Case("pool_worker_died", _engine_dies(_broken_pool), 3, "a worker process died"),
    Case("dask_worker_died", _engine_dies(_killed_worker), 3, "Dask workers died running a batch"),
    Case("disk_full", _disk_full, 3, "no space left on the device while writing"),
    Case("sqlite_disk_full", _sqlite_full, 3, "no space left on the device (database or disk is full)"),
    Case("sigterm", _sigterm, 143, "rerun the same command to resume", _sigterm_resumes),
    # program files
    Case("program_nested_json", _program("[" * 100_000, "deep.json", "check"), 2, "nested too deeply"),
    Case("program_ground_overflows", _program(PROGRAM.format(z="1e308"), "big.txt", "check"), 2,
         "line 1, col 17: ground z 1e+308 is out of range"),
    Case("program_snap_nan", _program(PROGRAM.format(z="0.0"), "p.txt", "compile", "-o", "never.obj", "--snap", "nan"),
         2, "--snap must be a finite number >= 0, got nan"),
    Case("program_jsonl_without_id", _programs_jsonl(), 2, "choose the building with --id ID"),
    Case("program_jsonl_unknown_id", _programs_jsonl("--id", "nope"), 2, "no building with id 'nope'"),
    Case("program_jsonl_no_program", _programs_jsonl("--id", "b2"), 2, "building b2 has no program"),
    # filter
    Case("filter_corrupt_cityjson", _corrupt_city, 3, "bad.city.json: not a readable cityjson file"),
]


@pytest.mark.parametrize("case", CASES, ids=[c.name for c in CASES])
def test_cli_error(case: Case, inputs, tmp_path, monkeypatch, capsys):
    if "read_only" in case.name and not Path("/sys/kernel").is_dir():
        pytest.skip("needs Linux's read-only /sys (writable for root too, unlike a chmod-ed folder)")
    argv = case.setup(inputs, tmp_path, monkeypatch)
    code = main(argv)
    out, err = capsys.readouterr()
    assert "Traceback" not in err + out
    assert code == case.code, err
    assert case.fragment in (err + out if case.code in (0, 1) else err), err
    if case.code not in (0, 1, 143):
        assert f"arcpro {argv[0]}" in err and ": error: " in err, err
    if case.check is not None:
        case.check(tmp_path)


def test_sigterm_stop_resumes_to_the_full_result(inputs, tmp_path, monkeypatch, capsys):
    argv = _sigterm(inputs, tmp_path, monkeypatch)
    assert main(argv) == 143
    recorded = _sigterm_resumes(tmp_path)
    monkeypatch.undo()
    assert main(argv) == 0
    lines = read_lines(tmp_path / "out")
    assert [l["id"] for l in lines] == inputs["ids"] and recorded < len(lines)


def test_filter_ids_into_a_closed_pipe_exits_quietly(inputs, tmp_path):
    """``arcpro filter ... --ids | head``: the reader is gone before anything is written (the read
    end is closed before the process starts, so the broken pipe is certain, not a race)."""
    run_dir = tmp_path / "r"
    assert main(base_args(inputs, run_dir, "--formats", "cityjson")) == 0
    read_fd, write_fd = os.pipe()
    os.close(read_fd)
    env = dict(os.environ, OMP_NUM_THREADS="1")
    proc = subprocess.run([sys.executable, "-m", "arcpro_geo.processing", "filter", str(run_dir / "city.city.json"),
                           "--where", "layers >= 1", "--ids"], stdout=write_fd, stderr=subprocess.PIPE,
                          cwd=REPO, env=env, timeout=120)
    os.close(write_fd)
    assert proc.returncode == 141 and proc.stderr == b"", proc.stderr.decode()
