"""Shared fixtures of the run tests: a tiny random checkpoint and a small synthetic scene with a
footprint over open ground (no building points) and an unusable one (too small)."""
from __future__ import annotations

import json
import os
import sqlite3
import subprocess
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]


def make_inputs(folder: Path, n_side: int = 3, n_points: int = 40_000, extra: bool = True) -> dict:
    import geopandas
    import shapely

    from arcpro_geo.processing.predictor import make_tiny_checkpoint
    from arcpro_geo.tiling.synthetic import make_scene, write_scene_laz

    folder.mkdir(parents=True, exist_ok=True)
    scene = make_scene(n_side=n_side, spacing_m=30.0, seed=1)
    laz = write_scene_laz(scene, folder / "points.laz", n_points, seed=1)
    ids = [b.id for b in scene.buildings]
    geoms = [shapely.box(b.x0, b.y0, b.x1, b.y1) for b in scene.buildings]
    if extra:
        ox, oy = scene.origin_xy
        ids += ["street_lot", "sliver"]  # open ground between buildings; a 0.2 m2 sliver (rejected)
        geoms += [shapely.box(ox + 29.0, oy + 1.0, ox + 31.0, oy + 3.0),
                  shapely.box(ox + 60.0, oy + 60.0, ox + 60.2, oy + 61.0)]
    fp = folder / "footprints.gpkg"
    geopandas.GeoDataFrame({"id": ids}, geometry=geoms, crs=scene.crs).to_file(fp)
    model = make_tiny_checkpoint(folder / "tiny.safetensors")
    return {"points": str(laz), "footprints": str(fp), "model": model, "ids": ids, "scene": scene}


@pytest.fixture(scope="session")
def inputs(tmp_path_factory):
    return make_inputs(tmp_path_factory.mktemp("run_inputs"))


def run_cli(*args: str, timeout: float = 300, **popen) -> subprocess.CompletedProcess:
    env = dict(os.environ, OMP_NUM_THREADS="1")
    return subprocess.run([sys.executable, "-m", "arcpro_geo.processing", *args], capture_output=True, text=True,
                          timeout=timeout, env=env, cwd=REPO, **popen)


def base_args(inp: dict, out: Path, *extra: str) -> list[str]:
    return ["run", "--points", inp["points"], "--footprints", inp["footprints"], "--model", inp["model"],
            "--out", str(out), "--quiet", *extra]


def read_lines(run_dir: Path) -> list[dict]:
    return [json.loads(l) for l in (Path(run_dir) / "programs.jsonl").read_text().splitlines() if l.strip()]


def report(run_dir: Path) -> dict:
    return json.loads((Path(run_dir) / "report.json").read_text())


def manifest_count(run_dir: Path) -> int:
    path = Path(run_dir) / "manifest.sqlite"
    if not path.exists():
        return 0
    try:
        with sqlite3.connect(f"file:{path}?mode=ro", uri=True, timeout=1.0) as c:
            return c.execute("SELECT COUNT(*) FROM results").fetchone()[0]
    except sqlite3.OperationalError:
        return 0


def spy_predictions(monkeypatch) -> list[int]:
    """The point counts of every building the model is asked about, in order (the predictor still
    answers)."""
    from arcpro_geo.processing import predictor as predictor_mod

    asked: list[int] = []
    real = predictor_mod._Wrapped.predict_with_repairs

    def spy(self, points, ground_z=None, footprints=None):
        asked.extend(len(p) for p in points)
        return real(self, points, ground_z, footprints)

    monkeypatch.setattr(predictor_mod._Wrapped, "predict_with_repairs", spy)
    return asked
