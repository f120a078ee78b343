"""Real footprint bank, PLY writer and the ``arcpro synth`` command."""
from __future__ import annotations

import json

import numpy as np
import pytest

from arcpro_geo.dsl import check_program, load_program
from arcpro_geo.synth import SynthConfig, load_footprint_bank, make_sample
from arcpro_geo.synth.contours import signed_area, valid_contour
from arcpro_geo.synth.io import read_ply_points, write_ply_points

from needs import needs_shared, shared_path

TUD = shared_path("footprints/tudcampus.geojson")
WIPPOLDER = shared_path("footprints/wippolder.gpkg")
needs_data = needs_shared("footprints")


@pytest.fixture(scope="module")
def bank():
    return load_footprint_bank([TUD, WIPPOLDER])


@needs_data
def test_bank_loads_the_real_footprints(bank):
    cfg = SynthConfig()
    assert len(bank) > 900  # of 1,589 outlines; the rest fail the validator or the vertex limit
    for xy in bank:
        assert 3 <= len(xy) <= cfg.max_vertices
        assert signed_area(xy) > 0 and valid_contour(xy, cfg)
        centre = (xy.min(axis=0) + xy.max(axis=0)) / 2
        assert np.abs(centre).max() < 1e-6  # centred: no RD New coordinates left
        assert (xy.max(axis=0) - xy.min(axis=0)).max() < 500  # metres, one building


@needs_data
def test_samples_can_draw_real_roots(bank):
    # a size range wide enough that no real outline is rescaled: roots keep a real area
    cfg = SynthConfig(footprint_paths=(str(TUD), str(WIPPOLDER)), footprint_bank_prob=1.0,
                      mode_weights=(("single", 1.0),), footprint_size_m=(1.0, 1000.0))
    areas = np.array([signed_area(xy) for xy in bank])
    for seed in range(10):
        s = make_sample(seed, cfg)
        check_program(s.program)
        root = np.asarray(s.program.layers[0].contour)
        assert np.min(np.abs(areas - signed_area(root)) / areas) < 1e-4


def test_missing_footprint_file_is_a_clear_error(tmp_path):
    with pytest.raises(FileNotFoundError, match="footprint file not found"):
        load_footprint_bank([tmp_path / "nope.geojson"])


def test_ply_round_trip(tmp_path):
    pts = np.random.default_rng(0).normal(size=(123, 3)).astype(np.float32)
    path = write_ply_points(tmp_path / "a.ply", pts)
    assert np.array_equal(read_ply_points(path), pts)
    o3d = pytest.importorskip("open3d")
    cloud = o3d.io.read_point_cloud(str(path))
    assert np.allclose(np.asarray(cloud.points), pts, atol=1e-6)


def test_cli_writes_programs_points_and_meshes(tmp_path):
    from arcpro_geo.processing.cli import main

    out = tmp_path / "s"
    code = main(["synth", "--count", "3", "--out", str(out), "--seed", "40"])
    records = [json.loads(line) for line in (out / "manifest.jsonl").read_text().splitlines()]
    assert [r["seed"] for r in records] == [40, 41, 42]
    for r in records:
        expected = make_sample(r["seed"])
        stem = out / r["stem"]
        assert load_program(stem.with_suffix(".json")) == expected.program
        assert load_program(stem.with_suffix(".txt")) == expected.program
        assert np.array_equal(read_ply_points(stem.with_suffix(".ply")), expected.points)
        assert r["mode"] == expected.mode
        if r["mesh"]:
            assert stem.with_suffix(".obj").stat().st_size > 0
    assert code == (0 if all(r["mesh"] for r in records) else 1)
    assert json.loads((out / "config.json").read_text())["preset"] == "paper"


def test_cli_rejects_bad_options(tmp_path, capsys):
    from arcpro_geo.processing.cli import main

    assert main(["synth", "--count", "0", "--out", str(tmp_path)]) == 2
    assert main(["synth", "--count", "1", "--out", str(tmp_path), "--footprints", str(tmp_path / "x.gpkg")]) == 3


def test_same_sample_in_a_fresh_process_with_another_hash_seed():
    """DataLoader workers are separate processes: a seed must give the same sample in each."""
    import hashlib
    import os
    import subprocess
    import sys

    code = ("import hashlib; from arcpro_geo.synth import make_sample; from arcpro_geo.dsl import format_program; "
            "h = hashlib.sha256(); [h.update(make_sample(s).points.tobytes() + format_program(make_sample(s).program).encode()) "
            "for s in range(5)]; print(h.hexdigest())")
    env = dict(os.environ, PYTHONHASHSEED="12345", OMP_NUM_THREADS="1")
    out = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, check=True).stdout.strip()
    from arcpro_geo.dsl import format_program

    h = hashlib.sha256()
    for s in range(5):
        h.update(make_sample(s).points.tobytes() + format_program(make_sample(s).program).encode())
    assert out == h.hexdigest()
