"""The four code folders install as one namespace, and the core imports without torch."""
import pathlib
import subprocess
import sys
import tomllib

ROOT = pathlib.Path(__file__).resolve().parents[1]


def test_every_package_folder_is_listed_in_pyproject():
    cfg = tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["setuptools"]
    listed = set(cfg["packages"])
    dirs = {v: k for k, v in cfg["package-dir"].items()}
    found = set()
    for init in ROOT.glob("**/__init__.py"):
        rel = init.parent.relative_to(ROOT)
        if rel.parts[0] in (".venv", "tests", "build", "docs", "benchmarks"):
            continue
        top = rel.parts[0]
        if top not in dirs:
            continue
        found.add(".".join([dirs[top], *rel.parts[1:]]))
    assert found <= listed, f"packages missing from pyproject.toml: {sorted(found - listed)}"


def test_core_packages_import_without_torch():
    code = (
        "import sys\n"
        "import arcpro_geo.dsl, arcpro_geo.compiler, arcpro_geo.synth, arcpro_geo.tiling, arcpro_geo.export\n"
        "assert 'torch' not in sys.modules, 'torch imported outside arcpro_geo.model'\n"
    )
    subprocess.run([sys.executable, "-c", code], check=True)


def test_cli_help_lists_the_commands():
    out = subprocess.run([sys.executable, "-m", "arcpro_geo.processing", "--help"], capture_output=True, text=True, check=True)
    assert "arcpro-geo" in out.stdout and "COMMAND" in out.stdout


def _build_wheel(tmp_path) -> pathlib.Path:
    """The wheel of a copy of what pyproject.toml packages (the checkout is left untouched)."""
    import shutil

    cfg = tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["setuptools"]
    src = tmp_path / "src"
    src.mkdir()
    for name in ("pyproject.toml", "README.md"):
        shutil.copy2(ROOT / name, src / name)
    for folder in sorted(set(cfg["package-dir"].values())):
        shutil.copytree(ROOT / folder, src / folder, ignore=shutil.ignore_patterns("__pycache__", "*.pyc"))
    subprocess.run([sys.executable, "-m", "pip", "wheel", "-q", "--no-deps", "--no-build-isolation",
                    "--no-index", "-w", str(tmp_path / "dist"), str(src)], check=True, capture_output=True)
    (wheel,) = (tmp_path / "dist").glob("arcpro_geo-*.whl")
    return wheel


def test_wheel_holds_every_package_the_weights_and_the_usd_schema(tmp_path):
    import zipfile

    from arcpro_geo.resources import DEFAULT_WEIGHTS_RESOURCE, USD_SCHEMA_RESOURCE

    cfg = tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["setuptools"]
    with zipfile.ZipFile(_build_wheel(tmp_path)) as z:
        names = {i.filename: i.file_size for i in z.infolist()}
        entry_points = next(z.read(n).decode() for n in names if n.endswith(".dist-info/entry_points.txt"))
    # every package, and every module of it, installs under arcpro_geo/
    for pkg in cfg["packages"]:
        assert pkg.replace(".", "/") + "/__init__.py" in names, f"package {pkg} missing from the wheel"
    for wheel_pkg, folder in cfg["package-dir"].items():
        for py in (ROOT / folder).rglob("*.py"):
            if "__pycache__" in py.parts:
                continue
            rel = py.relative_to(ROOT / folder).as_posix()
            assert f"{wheel_pkg.replace('.', '/')}/{rel}" in names, f"{folder}/{rel} missing from the wheel"
    assert not any(n.split("/")[0] in ("processing", "export", "tiling", "tests") for n in names), \
        "a generic top-level package would land in site-packages"
    # the shipped model, byte for byte in size, and the USD schema plugin, where resources.py looks
    # the QGIS plugin's data files (arcpro qgis-plugin zips them from the installed package)
    for data in ("metadata.txt", "icon.svg"):
        assert f"arcpro_geo/qgis_plugin/{data}" in names, f"qgis_plugin/{data} missing from the wheel"
    pkg, rel = DEFAULT_WEIGHTS_RESOURCE
    weights = f"{pkg.replace('.', '/')}/{rel}"
    assert names.get(weights) == (ROOT / "arcpro_geo/model/weights/default.safetensors").stat().st_size > 0
    pkg, rel = USD_SCHEMA_RESOURCE
    for f in ("plugInfo.json", "generatedSchema.usda"):
        assert f"{pkg.replace('.', '/')}/{rel}/{f}" in names, f"USD schema file {f} missing from the wheel"
    assert "arcpro = arcpro_geo.processing.cli:main" in entry_points


def test_resources_point_into_the_imported_package_without_torch():
    code = (
        "import sys, arcpro_geo\n"
        "from pathlib import Path\n"
        "from arcpro_geo.resources import default_weights, usd_schema_dir\n"
        "import arcpro_geo.export\n"
        "top = Path(arcpro_geo.__file__).parent\n"
        "assert default_weights() == top / 'model' / 'weights' / 'default.safetensors', default_weights()\n"
        "assert default_weights().is_file() and (usd_schema_dir() / 'plugInfo.json').is_file()\n"
        "assert usd_schema_dir() == Path(arcpro_geo.export.__file__).parent / 'usd_schema'\n"
        "assert 'torch' not in sys.modules\n"
    )
    subprocess.run([sys.executable, "-c", code], check=True)
