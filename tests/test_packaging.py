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
