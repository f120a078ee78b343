"""The real validators and clients the tests check our files with, found or installed once per
machine, and the city runs they check (made once per test session).

* val3dity 2.6.0 and the official CityJSON 2.0 / CityGML 3.0 schemas: ``../shared/validators``
  (its ``build-val3dity.sh`` builds val3dity once per machine; ``validate.py`` checks the schemas);
* the Khronos glTF validator (npm ``gltf-validator``), loaders.gl (npm ``@loaders.gl/3d-tiles``),
  CesiumJS (npm ``cesium``, also what ``arcpro view`` serves; :mod:`arcpro_geo.processing.clients`
  installs the npm packages), Debian's Chromium (``scripts/setup.sh``) and Blender as a Python module (PyPI ``bpy``
  5.0.1): installed on first use under ``$ARCPRO_CLIENTS`` (default ``~/.cache/arcpro-geo/clients``).
  bpy pins numpy < 2, which the project cannot use, so it lives in a virtual environment of its own
  and the tests run Blender in a subprocess.

Where something is missing the fixtures skip with a ``needs external:`` reason (a user's clone
without ``../shared`` or without network); CI (``ARCPRO_REQUIRE_EXTERNAL=1``) turns those skips into
failures, so CI always runs them. Registered as a plugin by ``conftest.py``.
"""
from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from needs import NEEDS_PREFIX, shared_path

VALIDATORS = shared_path("validators/README.md").parent
CLIENTS = Path(os.environ.get("ARCPRO_CLIENTS", Path.home() / ".cache" / "arcpro-geo" / "clients"))
GLTF_VALIDATOR = "gltf-validator@2.0.0-dev.3.10"
LOADERS_GL = ("@loaders.gl/core@4.5.4", "@loaders.gl/3d-tiles@4.5.4")
BPY = "bpy==5.0.1"
DELFT_FORMATS = "cityjson,cityjsonseq,citygml,usd,glb,3dtiles"


def _skip(what: str) -> None:
    pytest.skip(f"{NEEDS_PREFIX} {what}")


def _need_validators() -> Path:
    if not (VALIDATORS / "validate.py").is_file():
        _skip(f"validators folder {VALIDATORS} is absent (CI has ../shared/validators beside the clone)")
    return VALIDATORS


_VAL3DITY: dict = {}


def _build_val3dity() -> tuple[str | None, str | None]:
    """(path of the val3dity binary, None), or (None, why not): the shared script builds it once
    per machine (about half an hour on 2 cores) and answers at once where it is built."""
    if "built" not in _VAL3DITY:
        script = VALIDATORS / "build-val3dity.sh"
        proc = subprocess.run(["bash", str(script)], capture_output=True, text=True, timeout=3600)
        exe = proc.stdout.strip().splitlines()[-1] if proc.stdout.strip() else ""
        ok = proc.returncode == 0 and os.access(exe, os.X_OK)
        _VAL3DITY["built"] = (exe, None) if ok else (None, f"val3dity could not be built by {script}: {proc.stderr[-2000:]}")
    return _VAL3DITY["built"]


@pytest.hookimpl(trylast=True)  # after -k / -m have deselected what will not run
def pytest_collection_modifyitems(session, config, items):
    """Build val3dity before the first test where a selected test needs it: inside that test, the
    build would outlast pytest's per-test timeout on a machine that has none yet."""
    if (VALIDATORS / "validate.py").is_file() and any("val3dity" in getattr(i, "fixturenames", ()) for i in items):
        _build_val3dity()


@pytest.fixture(scope="session")
def val3dity() -> str:
    """Path of the val3dity binary, built by the shared script when this machine has none yet."""
    _need_validators()
    exe, why = _build_val3dity()
    if exe is None:
        _skip(why)
    return exe


def run_val3dity(exe: str, path: Path, report_dir: Path) -> dict:
    """val3dity's JSON report for ``path`` (CityJSON or CityJSONSeq file)."""
    report = report_dir / (Path(path).name + ".val3dity.json")
    proc = subprocess.run([exe, "--report", str(report), str(path)], capture_output=True, text=True, timeout=600)
    if not report.is_file():
        raise AssertionError(f"val3dity wrote no report for {path} (exit {proc.returncode}): {proc.stdout[-2000:]}{proc.stderr[-2000:]}")
    return json.loads(report.read_text())


def invalid_features(report: dict) -> dict[str, list[str]]:
    """Feature id -> its errors (``"104 RING_SELF_INTERSECTION at face=3"``) for every invalid feature."""
    out = {}
    for f in report["features"]:
        if not f["validity"]:
            out[f["id"]] = [f"{e['code']} {e['description']} at {e['id']} {e.get('info', '')}".strip() for e in f["errors"]]
    return out


@pytest.fixture(scope="session")
def schema_check():
    """``check(kind, *paths) -> (valid, output)``: the shared ``validate.py`` (kind ``cityjson`` for
    .city.json and .city.jsonl, ``citygml`` for .gml), run with this interpreter."""
    folder = _need_validators()
    for module in ("jsonschema", "xmlschema"):
        try:
            __import__(module)
        except ImportError:
            pytest.fail(f"{module} is missing: it is part of the dev extra (pip install -e '.[dev]')")

    def check(kind: str, *paths) -> tuple[bool, str]:
        proc = subprocess.run([sys.executable, str(folder / "validate.py"), kind, *map(str, paths)],
                              capture_output=True, text=True, timeout=1800)
        if proc.returncode not in (0, 1):
            raise AssertionError(f"validate.py {kind} failed to run: {proc.stdout}{proc.stderr}")
        return proc.returncode == 0, proc.stdout + proc.stderr

    return check


def _arcpro(*args: str, timeout: int) -> None:
    exe = Path(sys.executable).with_name("arcpro")
    cmd = [str(exe)] if exe.exists() else [sys.executable, "-m", "arcpro_geo.processing.cli"]
    proc = subprocess.run([*cmd, *args], capture_output=True, text=True, timeout=timeout)
    if proc.returncode not in (0, 1):  # 1: finished with per-building failures
        raise AssertionError(f"arcpro {' '.join(args)} exited {proc.returncode}: {proc.stderr[-4000:]}")


@pytest.fixture(scope="session")
def demo_run(tmp_path_factory) -> Path:
    """The run folder of ``arcpro demo`` (40 footprints, shipped model, every format)."""
    out = tmp_path_factory.mktemp("demo")
    _arcpro("demo", "--out", str(out), "--buildings", "40", "--quiet", timeout=1200)
    return out / "run"


@pytest.fixture(scope="session")
def delft_run(tmp_path_factory) -> Path:
    """The run folder of ``arcpro run`` on Delft (two AHN3 LAZ tiles, 160 BGT footprints, shipped
    model); about a minute of CPU (docs/formats.md)."""
    data = shared_path("delft")
    if not data.is_dir():
        _skip(f"shared data {data} is absent (CI has it beside the clone)")
    out = tmp_path_factory.mktemp("delft") / "run"
    _arcpro("run", "--points", str(data / "ahn3_cropped_1.laz"), str(data / "ahn3_cropped_2.laz"),
            "--footprints", str(data / "bgt_pand.sqlite"), "--points-crs", "EPSG:28992", "--out", str(out),
            "--formats", DELFT_FORMATS, "--quiet", timeout=1800)
    return out


def _or_skip(find, error: type):
    """``find()``, or a ``needs external:`` skip with the ``error`` it raised."""
    try:
        return find()
    except error as e:
        _skip(str(e))


def _npm(*specs: str) -> Path:
    """``node_modules`` with the pinned npm packages ``specs`` (installed under ``CLIENTS`` on first
    use by :func:`arcpro_geo.processing.clients.npm_package`), or a skip saying why not."""
    from arcpro_geo.processing.clients import ClientError, npm_package

    return _or_skip(lambda: npm_package(*specs), ClientError)


@pytest.fixture(scope="session")
def gltf_validator() -> Path:
    """The ``gltf-validator`` npm package folder."""
    return _npm(GLTF_VALIDATOR) / "gltf-validator"


@pytest.fixture(scope="session")
def loaders_gl() -> Path:
    """``node_modules`` holding ``@loaders.gl/core`` and ``@loaders.gl/3d-tiles``."""
    return _npm(*LOADERS_GL)


@pytest.fixture(scope="session")
def cesium() -> Path:
    """CesiumJS's build folder from the npm package ``cesium`` (what ``arcpro view`` serves)."""
    from arcpro_geo.processing.clients import ClientError, cesium_build

    return _or_skip(cesium_build, ClientError)


@pytest.fixture(scope="session")
def chromium() -> str:
    """Debian's Chromium (``scripts/setup.sh`` installs it)."""
    from arcpro_geo.processing.browser import BrowserError, find_chromium

    return _or_skip(find_chromium, BrowserError)


_GLTF_SCRIPT = """
const fs = require('fs');
const validator = require(process.argv[1]);
validator.validateBytes(new Uint8Array(fs.readFileSync(process.argv[2])), {maxIssues: 0})
  .then((r) => console.log(JSON.stringify(r.issues)))
  .catch((e) => { console.error(String(e)); process.exit(2); });
"""


def validate_gltf(pkg: Path, path: Path) -> dict:
    """The ``issues`` part of the Khronos validator's report (numErrors, numWarnings, messages)."""
    proc = subprocess.run(["node", "-e", _GLTF_SCRIPT, str(pkg), str(path)], capture_output=True, text=True, timeout=600)
    if proc.returncode != 0:
        raise AssertionError(f"glTF validator failed on {path}: {proc.stderr[-2000:]}")
    return json.loads(proc.stdout)


@pytest.fixture(scope="session")
def blender_python() -> str:
    """A Python interpreter that imports ``bpy`` (a virtual environment under ``CLIENTS``)."""
    env = CLIENTS / f"bpy-{BPY.split('==')[1]}"
    py = env / "bin" / "python"
    probe = [str(py), "-c", "import bpy"]
    if py.exists() and subprocess.run(probe, capture_output=True, timeout=300).returncode == 0:
        return str(py)
    base = shutil.which("python3.11") or (sys.executable if sys.version_info[:2] == (3, 11) else None)
    if base is None:
        _skip(f"{BPY} needs Python 3.11")
    env.parent.mkdir(parents=True, exist_ok=True)
    steps = [[base, "-m", "venv", "--clear", str(env)],
             [str(py), "-m", "pip", "install", "-q", "--disable-pip-version-check", BPY]]
    for step in steps:
        proc = subprocess.run(step, capture_output=True, text=True, timeout=3600)
        if proc.returncode != 0:
            _skip(f"could not install {BPY} into {env}: {proc.stderr[-2000:]}")
    if subprocess.run(probe, capture_output=True, timeout=300).returncode != 0:
        _skip(f"{BPY} installed into {env} but does not import")
    return str(py)


_BLENDER_SCRIPT = r'''
import json, sys
import bpy, mathutils
kind, path, out = sys.argv[-3:]
bpy.ops.wm.read_factory_settings(use_empty=True)
result = bpy.ops.wm.usd_import(filepath=path) if kind == "usd" else bpy.ops.import_scene.gltf(filepath=path)
objects = {}
for o in bpy.data.objects:
    d = {"type": o.type, "parent": o.parent.name if o.parent else None,
         "props": {k: o[k] for k in o.keys() if isinstance(o[k], (int, float, str))}}
    if o.type == "MESH":
        pts = [o.matrix_world @ mathutils.Vector(c) for c in o.bound_box]
        d["bounds"] = [[min(p[i] for p in pts) for i in range(3)], [max(p[i] for p in pts) for i in range(3)]]
        d["face_attributes"] = sorted(a.name for a in o.data.attributes if a.domain == "FACE")
    objects[o.name] = d
json.dump({"result": sorted(result), "objects": objects}, open(out, "w"))
'''


def blender_import(py: str, kind: str, path: Path, work: Path) -> tuple[dict, str]:
    """``(scene, log)``: what Blender's importer (``usd`` or ``gltf``, default options) makes of
    ``path``: per object its type, parent, scalar custom properties, world bounds and face
    attributes; and the importer's console output (warnings)."""
    script, out = work / "blender_probe.py", work / f"{Path(path).name}.blender.json"
    script.write_text(_BLENDER_SCRIPT)
    proc = subprocess.run([py, str(script), kind, str(path), str(out)], capture_output=True, text=True, timeout=900)
    if proc.returncode != 0 or not out.is_file():
        raise AssertionError(f"Blender could not import {path}: {proc.stdout[-3000:]}{proc.stderr[-3000:]}")
    return json.loads(out.read_text()), proc.stdout + proc.stderr
