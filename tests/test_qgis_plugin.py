"""The QGIS plugin against the real QGIS (Debian 12's 3.22: ``apt-get install qgis python3-qgis``,
scripts/setup.sh), headless: ``qgis_process.bin`` (Debian's ``qgis_process`` wrapper adds an option
3.22 rejects) with ``QT_QPA_PLATFORM=offscreen`` and a profile of the test's own.

The zip that ``arcpro qgis-plugin`` builds is unpacked into a plugin folder (``QGIS_PLUGINPATH``)
and enabled with ``qgis_process plugins enable``; then: the provider lists its algorithms, a small
run of the demo city completes, its index layer loads in QGIS's own Python with its CRS and
attributes, the filter and export algorithms work on it, and a cancel (QgsProcessingFeedback.cancel
on the first building the run reports) stops the run cleanly, after which the same algorithm with
the same run folder resumes it to the uninterrupted result."""
from __future__ import annotations

import ast
import json
import os
import subprocess
import sys
import textwrap
import zipfile
from pathlib import Path

import pytest

from needs import needs_tool
from test_run_common import manifest_count, read_lines, report

QGIS_PROCESS = "qgis_process.bin"
QGIS_PYTHON = "/usr/bin/python3"  # QGIS's Python is the system one, not the project's .venv
ARCPRO = str(Path(sys.executable).with_name("arcpro"))
N_BUILDINGS = 8
needs_qgis = needs_tool(QGIS_PROCESS, "(QGIS: apt-get install qgis python3-qgis, as scripts/setup.sh does)")
pytestmark = pytest.mark.timeout(600)


def build_plugin(out: Path) -> Path:
    proc = subprocess.run([ARCPRO, "qgis-plugin", "--out", str(out)], capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr
    return out / "arcpro_qgis.zip"


def test_the_zip_holds_the_plugin_folder_at_its_root_and_imports_nothing_of_arcpro_geo(tmp_path):
    from arcpro_geo import __version__

    zpath = build_plugin(tmp_path)
    with zipfile.ZipFile(zpath) as z:
        names = z.namelist()
        assert {n.split("/")[0] for n in names} == {"arcpro_qgis"}, names
        for must in ("__init__.py", "metadata.txt", "provider.py", "algorithms.py", "arcpro_cli.py", "icon.svg"):
            assert f"arcpro_qgis/{must}" in names
        meta = z.read("arcpro_qgis/metadata.txt").decode()
        assert f"version={__version__}\n" in meta and "hasProcessingProvider=yes" in meta
        assert "qgisMinimumVersion=3.22" in meta
        assert z.read("arcpro_qgis/arcpro_install.txt").decode().strip() == str(Path(ARCPRO).absolute())
        for n in names:
            if n.endswith(".py"):
                tree = ast.parse(z.read(n).decode(), n)
                mods = [a.name for s in ast.walk(tree) if isinstance(s, ast.Import) for a in s.names]
                mods += [s.module or "" for s in ast.walk(tree) if isinstance(s, ast.ImportFrom) and not s.level]
                assert not [m for m in mods if m.split(".")[0] == "arcpro_geo"], f"{n} imports arcpro_geo: {mods}"
    assert build_plugin(tmp_path / "again").read_bytes() == zpath.read_bytes(), "the same sources, the same zip"
    bad = subprocess.run([ARCPRO, "qgis-plugin", "--out", str(zpath)], capture_output=True, text=True)
    assert bad.returncode == 2 and "exists and is not a directory" in bad.stderr and "Traceback" not in bad.stderr


# --- against QGIS ---------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def qgis(tmp_path_factory):
    root = tmp_path_factory.mktemp("qgis")
    plugins, profile, runtime = root / "plugins", root / "profile", root / "runtime"
    for d in (plugins, profile, runtime):
        d.mkdir()
    runtime.chmod(0o700)
    with zipfile.ZipFile(build_plugin(root / "dist")) as z:
        z.extractall(plugins)
    env = {k: v for k, v in os.environ.items() if not k.startswith(("PYTHON", "ARCPRO_", "VIRTUAL_ENV"))}
    # QGIS embeds the system Python, which finds its home from the first python3 on PATH: with a
    # pyenv or venv python3 first it would miss the qgis module (an activated venv also puts its own
    # site-packages in place of the system's), so no venv's bin stays on PATH and the home is set.
    # The plugin drops PYTHONHOME for arcpro.
    env["PATH"] = os.pathsep.join(d for d in env.get("PATH", "").split(os.pathsep)
                                  if d and not (Path(d).parent / "pyvenv.cfg").is_file())
    env.update(PYTHONHOME=qgis_python_home(), QT_QPA_PLATFORM="offscreen", QGIS_CUSTOM_CONFIG_PATH=str(profile), QGIS_PLUGINPATH=str(plugins),
               XDG_RUNTIME_DIR=str(runtime), OMP_NUM_THREADS="1")
    q = {"root": root, "plugins": plugins, "env": env}
    proc = qgis_process(q, "plugins", "enable", "arcpro_qgis")
    assert proc.returncode == 0, proc.stdout + proc.stderr
    return q


def qgis_python_home() -> str:
    return subprocess.run([QGIS_PYTHON, "-c", "import sys; print(sys.prefix)"], capture_output=True, text=True,
                          check=True).stdout.strip()


def qgis_process(q, *args, env=None, timeout=300) -> subprocess.CompletedProcess:
    return subprocess.run([QGIS_PROCESS, *args], capture_output=True, text=True, timeout=timeout,
                          env={**q["env"], **(env or {})}, cwd=q["root"])


def run_alg(q, alg, params: dict, env=None) -> tuple[subprocess.CompletedProcess, dict]:
    flat = []
    for k, v in params.items():
        for item in (v if isinstance(v, list) else [v]):
            flat.append(f"{k}={item}")
    proc = qgis_process(q, "--json", "run", alg, "--", *flat, env=env)
    try:
        doc = json.loads(proc.stdout)
    except ValueError:
        doc = {}
    return proc, doc


def qgis_python(q, code: str, env=None) -> dict:
    """Run ``code`` in QGIS's Python with a QgsApplication; it prints one JSON object last."""
    head = textwrap.dedent("""
        import json, sys
        from qgis.core import QgsApplication
        app = QgsApplication([], False)
        app.initQgis()
    """)
    proc = subprocess.run([QGIS_PYTHON, "-c", head + textwrap.dedent(code)], capture_output=True, text=True,
                          timeout=300, env={**q["env"], **(env or {})}, cwd=q["root"])
    assert proc.returncode == 0, proc.stdout + proc.stderr
    return json.loads(proc.stdout.strip().splitlines()[-1])


def load_layer(q, uri: str) -> dict:
    return qgis_python(q, f"""
        from qgis.core import QgsVectorLayer
        from qgis.PyQt.QtCore import QVariant
        plain = lambda v: None if isinstance(v, QVariant) else v  # NULL attributes
        layer = QgsVectorLayer({uri!r}, "buildings", "ogr")
        print(json.dumps({{"valid": layer.isValid(), "crs": layer.crs().authid(), "count": layer.featureCount(),
                          "geometry": layer.geometryType(), "fields": [f.name() for f in layer.fields()],
                          "rows": {{str(f["id"]): {{"verdict": f["verdict"], "layers": plain(f["layers"])}}
                                   for f in layer.getFeatures()}}}}))
    """)


@pytest.fixture(scope="module")
def city(tmp_path_factory):
    from arcpro_geo.synth.city import make_demo_city

    c = make_demo_city(tmp_path_factory.mktemp("qgis_city"), n_buildings=N_BUILDINGS, seed=0)
    return {"points": [str(p) for p in c.laz_paths], "footprints": str(c.footprints_path)}


def reconstruct_params(city, out) -> dict:
    return {"POINTS": city["points"], "FOOTPRINTS": city["footprints"], "OUTPUT": str(out), "WORKERS": 1}


@pytest.fixture(scope="module")
def reconstructed(qgis, city):
    out = qgis["root"] / "run"
    proc, doc = run_alg(qgis, "arcpro:reconstruct", reconstruct_params(city, out))
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    return out, doc


@needs_qgis
def test_the_provider_lists_its_algorithms(qgis):
    proc = qgis_process(qgis, "list")
    assert proc.returncode == 0, proc.stderr
    block = proc.stdout.split("arcpro-geo\n", 1)[1].split("\n\n", 1)[0]
    assert "arcpro:reconstruct\tReconstruct buildings" in block
    assert "arcpro:filter\tFilter buildings by program" in block
    assert "arcpro:export\tExport a run" in block
    helped = qgis_process(qgis, "help", "arcpro:reconstruct")
    assert helped.returncode == 0, helped.stderr
    for param in ("POINTS", "FOOTPRINTS", "ID_FIELD", "POINTS_CRS", "FORMATS", "WORKERS", "OUTPUT", "INDEX"):
        assert param in helped.stdout, f"{param} not in the algorithm's help"


@needs_qgis
def test_a_small_run_completes_and_its_layer_loads_with_crs_and_attributes(reconstructed, qgis, city):
    out, doc = reconstructed
    results = doc["results"]
    assert results["OUTPUT"] == str(out)
    assert results["INDEX"] == f"{out / 'index.gpkg'}|layername=buildings"
    info = "\n".join(doc["log"]["info"])
    assert f"{N_BUILDINGS} footprints" in info and "finished: " in info
    rep = report(out)
    assert rep["config"]["points"] == city["points"] and "gpkg" in rep["config"]["formats"]
    assert rep["config"]["progress"] == "json"
    layer = load_layer(qgis, results["INDEX"])
    assert layer["valid"] and layer["crs"] == "EPSG:28992" and layer["count"] == N_BUILDINGS
    assert layer["geometry"] == 2  # QgsWkbTypes.PolygonGeometry
    assert {"id", "verdict", "reason", "layers", "max_height", "program", "fit_rmse"} <= set(layer["fields"])
    lines = read_lines(out)
    assert {l["id"]: l["verdict"] for l in lines} == {i: r["verdict"] for i, r in layer["rows"].items()}
    assert any(r["verdict"] == "ok" and r["layers"] >= 1 for r in layer["rows"].values())
    assert all(r["layers"] is None for r in layer["rows"].values() if r["verdict"] == "skipped")


@needs_qgis
def test_filter_and_export_algorithms(reconstructed, qgis):
    out, doc = reconstructed
    ok = sorted(l["id"] for l in read_lines(out) if l["verdict"] == "ok")
    assert ok
    dst = qgis["root"] / "ok.gpkg"
    proc, fdoc = run_alg(qgis, "arcpro:filter", {"INPUT": str(out / "index.gpkg"), "WHERE": 'verdict == "ok"',
                                                 "OUTPUT": str(dst)})
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    assert fdoc["results"]["OUTPUT"] == str(dst)
    layer = load_layer(qgis, f"{dst}|layername=buildings")
    assert layer["valid"] and layer["crs"] == "EPSG:28992" and sorted(layer["rows"]) == ok
    # a bad expression: arcpro's own one-line message reaches the user, no traceback
    proc, _ = run_alg(qgis, "arcpro:filter", {"INPUT": str(out / "index.gpkg"), "WHERE": "layers >=",
                                              "OUTPUT": str(qgis["root"] / "bad.gpkg")})
    assert proc.returncode != 0 and "arcpro filter: error:" in proc.stdout + proc.stderr
    assert "Traceback" not in proc.stdout + proc.stderr
    exp = qgis["root"] / "export"
    proc, edoc = run_alg(qgis, "arcpro:export", {"RUN_DIR": str(out), "FORMATS": "0,4", "OUTPUT": str(exp)})
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    assert (exp / "index.gpkg").is_file() and list(exp.glob("*.city.json"))
    assert edoc["results"]["INDEX"] == f"{exp / 'index.gpkg'}|layername=buildings"
    assert load_layer(qgis, edoc["results"]["INDEX"])["count"] == N_BUILDINGS


#: QGIS's Processing framework started and the plugin loaded as QGIS loads it (classFactory, then
#: initProcessing), in QGIS's own Python.
WITH_PLUGIN = """
    import os
    sys.path.append("/usr/share/qgis/python/plugins")
    from processing.core.Processing import Processing
    Processing.initialize()
    import processing
    sys.path.insert(0, os.environ["TEST_PLUGINS"])
    import arcpro_qgis
    plugin = arcpro_qgis.classFactory(None)
    plugin.initProcessing()
"""

CANCEL_SCRIPT = WITH_PLUGIN + """
    from qgis.core import QgsProcessingFeedback

    class CancelOnFirstBuilding(QgsProcessingFeedback):
        texts = []
        def setProgressText(self, text):
            super().setProgressText(text)
            self.texts.append(text)
            if text.startswith("buildings:"):
                self.cancel()  # what the Cancel button of the algorithm dialog does

    fb = CancelOnFirstBuilding()
    error = None
    try:
        results = processing.run("arcpro:reconstruct", json.loads(os.environ["TEST_PARAMS"]), feedback=fb)
    except Exception as e:
        results, error = None, f"{type(e).__name__}: {e}"
    print(json.dumps({"results": results, "error": error, "canceled": fb.isCanceled(), "texts": fb.texts}))
"""


@needs_qgis
def test_cancel_stops_the_run_cleanly_and_the_same_algorithm_resumes_it(reconstructed, qgis, city):
    out = qgis["root"] / "cancelled"
    params = reconstruct_params(city, out)
    # the run waits after its 2nd building until a signal comes, so the cancel lands mid-run (not on a timer)
    got = qgis_python(qgis, CANCEL_SCRIPT, env={"TEST_PLUGINS": str(qgis["plugins"]), "TEST_PARAMS": json.dumps(params),
                                                "ARCPRO_FAULT": "wait-after:2"})
    assert got["canceled"] and got["error"] is None, got
    assert got["results"]["OUTPUT"] == str(out) and got["results"]["INDEX"] is None
    assert "buildings: 1 of 8" in got["texts"]
    recorded = manifest_count(out)  # building 1 when the cancel came, perhaps building 2 before SIGINT landed
    assert recorded in (1, 2) and not (out / "report.json").exists(), "stopped mid-run, cleanly"
    # the same algorithm and run folder resume it: every building once, as the uninterrupted run
    proc, doc = run_alg(qgis, "arcpro:reconstruct", params)
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    assert f"{recorded} already recorded: resuming" in "\n".join(doc["log"]["info"])
    assert report(out)["resumed"] is True
    ref, _ = reconstructed
    assert (out / "programs.jsonl").read_text() == (ref / "programs.jsonl").read_text()


@needs_qgis
def test_a_wrong_arcpro_executable_is_a_clear_error(qgis, city, tmp_path):
    proc, _ = run_alg(qgis, "arcpro:reconstruct", reconstruct_params(city, tmp_path / "r"),
                      env={"ARCPRO_EXECUTABLE": str(tmp_path / "no-such-arcpro")})
    text = proc.stdout + proc.stderr
    assert proc.returncode != 0 and "$ARCPRO_EXECUTABLE is " in text and "no-such-arcpro" in text
    assert not (tmp_path / "r" / "manifest.sqlite").exists()


SETTING_SCRIPT = WITH_PLUGIN + """
    from processing.core.ProcessingConfig import ProcessingConfig
    registered = ProcessingConfig.getSetting("ARCPRO_EXECUTABLE")
    ProcessingConfig.setSettingValue("ARCPRO_EXECUTABLE", os.environ["TEST_BAD"])
    try:
        processing.run("arcpro:reconstruct", json.loads(os.environ["TEST_PARAMS"]))
        error = None
    except Exception as e:
        error = str(e)
    print(json.dumps({"registered": registered, "error": error}))
"""


@needs_qgis
def test_the_processing_setting_names_the_executable(qgis, city, tmp_path):
    """The provider's setting 'arcpro executable' (Options > Processing > Providers) is read first;
    a profile of its own, so the setting does not reach the other tests."""
    (tmp_path / "profile").mkdir()
    (tmp_path / "not-arcpro").write_text("a file, not an executable\n")  # the setting's own check wants a path
    got = qgis_python(qgis, SETTING_SCRIPT, env={
        "TEST_PLUGINS": str(qgis["plugins"]), "TEST_BAD": str(tmp_path / "not-arcpro"),
        "TEST_PARAMS": json.dumps(reconstruct_params(city, tmp_path / "r")),
        "QGIS_CUSTOM_CONFIG_PATH": str(tmp_path / "profile")})
    assert got["registered"] == "", got  # declared, empty by default
    assert got["error"] and "the Processing setting 'arcpro executable' is " in got["error"], got
    assert "not-arcpro" in got["error"] and not (tmp_path / "r" / "manifest.sqlite").exists()
