"""A plain install (no extras): every command that needs an extra says which one and exits 2,
never with a ModuleNotFoundError traceback; the core commands work.

The commands run in a subprocess in which the extras' modules cannot be imported
(``sys.modules[name] = None`` makes ``import name`` fail as if it were not installed)."""
from __future__ import annotations

import json
import re
import subprocess
import sys
import textwrap
import tomllib
from pathlib import Path

import pytest

from arcpro_geo.processing.extras import EXTRAS

ROOT = Path(__file__).resolve().parents[1]
EXAMPLE = ROOT / "docs" / "examples" / "podium_towers.txt"
ALL_EXTRA_MODULES = sorted(m for ms in EXTRAS.values() for m in ms)

RUNNER = textwrap.dedent("""
    import contextlib, io, json, sys, traceback
    for name in sys.argv[1].split(","):
        if name:
            sys.modules[name] = None  # import name -> ModuleNotFoundError, as on a plain install
    from arcpro_geo.processing.cli import main
    results = []
    for argv in json.loads(sys.argv[2]):
        out, err = io.StringIO(), io.StringIO()
        with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
            try:
                code = main(argv)
            except SystemExit as e:
                code = e.code
            except BaseException:
                traceback.print_exc()
                code = "raised"
        results.append({"argv": argv, "code": code, "out": out.getvalue(), "err": err.getvalue()})
    print(json.dumps(results))
""")


def run_blocked(blocked, commands: list[list[str]], cwd: Path) -> list[dict]:
    proc = subprocess.run([sys.executable, "-c", RUNNER, ",".join(blocked), json.dumps(commands)],
                          capture_output=True, text=True, cwd=cwd, timeout=300)
    assert proc.returncode == 0, proc.stderr
    return json.loads(proc.stdout.strip().splitlines()[-1])


def needs_message(result: dict) -> list[str]:
    """The extras named by a missing-extra message (and its pip line agrees)."""
    err = result["err"]
    assert "Traceback" not in err and "ModuleNotFoundError" not in err, err
    m = re.search(r"(arcpro [a-z ]+): error: this command needs the (.+?) extras?: pip install 'arcpro-geo\[([a-z,]+)\]'", err)
    assert m, f"{result['argv']}: no missing-extra message in {err!r}"
    named = re.findall(r"'([a-z]+)'", m.group(2))
    assert named == m.group(3).split(","), err
    return named


# command, the extras it must name on a plain install
PLAIN_INSTALL = [
    (["run", "--points", "a.laz", "--footprints", "f.gpkg", "--out", "r"], ["model", "gis"]),
    (["demo", "--out", "d"], ["model", "gis"]),
    (["predict", "b.xyz", "-o", "b.txt"], ["model"]),
    (["predict", "b.laz", "-o", "b.txt"], ["model", "gis"]),
    (["train", "--config", "c.toml"], ["model"]),
    (["export", "r", "--formats", "cityjson,usd"], ["usd"]),
    (["export", "r", "--formats", "gpkg"], ["gis"]),
    (["filter", "city.gpkg", "--where", "layers >= 2", "--ids"], ["gis"]),
    (["filter", "city.usda", "--where", "layers >= 2", "--ids"], ["usd"]),
    (["program", "render", str(EXAMPLE), "-o", "p.png"], ["render"]),
]


def test_plain_install_names_the_extra_each_command_needs(tmp_path):
    results = run_blocked(ALL_EXTRA_MODULES, [argv for argv, _ in PLAIN_INSTALL], tmp_path)
    for (argv, extras), r in zip(PLAIN_INSTALL, results):
        assert r["code"] == 2, (argv, r)
        assert needs_message(r) == extras, (argv, r["err"])
        assert r["err"].startswith(f"arcpro {argv[0]}")
    assert results[-1]["err"].startswith("arcpro program render: error:")
    assert not (tmp_path / "r").exists() and not (tmp_path / "d").exists(), "nothing is written before the check"


def test_an_import_deep_inside_a_command_still_names_the_extra(tmp_path):
    """``arcpro bench`` has no up-front check: the CLI maps the ModuleNotFoundError itself."""
    (r,) = run_blocked(ALL_EXTRA_MODULES, [["bench", "speed", "--out", "b"]], tmp_path)
    assert r["code"] == 2 and needs_message(r)
    assert r["err"].startswith("arcpro bench speed: error:")


@pytest.mark.parametrize("blocked, argv, extras", [
    (EXTRAS["usd"], ["run", "--points", "a.laz", "--footprints", "f.gpkg", "--out", "r", "--formats", "usd"], ["usd"]),
    (EXTRAS["usd"], ["demo", "--out", "d"], ["usd"]),  # the demo writes every format by default
    (EXTRAS["distributed"], ["run", "--points", "a.laz", "--footprints", "f.gpkg", "--out", "r",
                             "--scheduler", "tcp://127.0.0.1:1"], ["distributed"]),
])
def test_one_extra_missing(tmp_path, blocked, argv, extras):
    (r,) = run_blocked(blocked, [argv], tmp_path)
    assert r["code"] == 2 and needs_message(r) == extras
    if extras == ["usd"]:
        assert r["err"].rstrip().endswith("or leave usd out of --formats"), r["err"]


def test_core_commands_work_without_any_extra(tmp_path):
    prog = str(EXAMPLE)
    commands = [["--help"], ["program", "check", prog], ["program", "show", prog],
                ["program", "compile", prog, "-o", "p.obj"], ["program", "compile", prog, "-o", "p.glb"],
                ["program", "convert", prog, "-o", "p.json"], ["synth", "--count", "1", "--out", "s"]]
    results = run_blocked(ALL_EXTRA_MODULES, commands, tmp_path)
    for r in results:
        assert r["code"] == 0, r
        assert "needs the" not in r["err"] and "Traceback" not in r["err"], r
    assert "COMMAND" in results[0]["out"]
    assert (tmp_path / "p.obj").stat().st_size > 0 and (tmp_path / "p.glb").stat().st_size > 0
    assert json.loads((tmp_path / "p.json").read_text())
    assert any((tmp_path / "s").iterdir())


def test_extras_match_pyproject():
    """Every extra of pyproject.toml is known, and each of its distributions installs one of the
    modules listed for it (so blocking those modules is what a plain install looks like)."""
    from importlib.metadata import packages_distributions

    optional = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]["optional-dependencies"]
    assert set(EXTRAS) == set(optional) - {"all", "dev"}
    modules_of: dict[str, set[str]] = {}
    for module, dists in packages_distributions().items():
        for d in dists:
            modules_of.setdefault(d.lower().replace("_", "-"), set()).add(module)
    for extra, reqs in optional.items():
        if extra in ("all", "dev"):
            continue
        for req in reqs:
            dist = re.match(r"[A-Za-z0-9_.-]+", req).group(0).lower().replace("_", "-")
            assert modules_of.get(dist, set()) & set(EXTRAS[extra]), f"{extra}: {dist} installs none of {EXTRAS[extra]}"
