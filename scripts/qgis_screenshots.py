"""The pictures of docs/qgis.md, taken from the real QGIS desktop under Xvfb.

    .venv/bin/python scripts/qgis_screenshots.py [--out docs/images] [--buildings 24]

Builds the plugin zip with ``arcpro qgis-plugin``, unpacks it into a fresh QGIS profile, enables
it, synthesises a demo city, then starts ``qgis`` under ``xvfb-run`` with
scripts/qgis_screenshots_in_qgis.py, which runs "Reconstruct buildings" in QGIS and grabs the
Processing toolbox, the algorithm dialog, the map with the index layer and its attribute table.
Needs the QGIS packages of scripts/setup.sh (qgis, python3-qgis, xvfb).
"""
from __future__ import annotations

import argparse
import json
import os
import shutil
import subprocess
import sys
import tempfile
import zipfile
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
SHOTS = ("qgis_toolbox.png", "qgis_reconstruct_dialog.png", "qgis_map.png", "qgis_attributes.png")


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--out", type=Path, default=REPO / "docs" / "images")
    ap.add_argument("--buildings", type=int, default=24)
    ap.add_argument("--keep", action="store_true", help="keep the temporary folder")
    args = ap.parse_args()
    for tool in ("qgis", "qgis_process.bin", "xvfb-run"):
        if not shutil.which(tool):
            sys.exit(f"qgis_screenshots: {tool} not found: install qgis python3-qgis xvfb (scripts/setup.sh)")
    work = Path(tempfile.mkdtemp(prefix="arcpro-qgis-shots-"))
    plugins, profile, runtime, shots = (work / n for n in ("plugins", "profile", "runtime", "shots"))
    for d in (plugins, profile, runtime, shots):
        d.mkdir()
    runtime.chmod(0o700)
    arcpro = str(Path(sys.executable).with_name("arcpro"))
    subprocess.run([arcpro, "qgis-plugin", "--out", str(work)], check=True, stdout=subprocess.DEVNULL)
    with zipfile.ZipFile(work / "arcpro_qgis.zip") as z:
        z.extractall(plugins)
    env = {k: v for k, v in os.environ.items() if not k.startswith(("PYTHON", "VIRTUAL_ENV"))}
    # QGIS embeds the system Python, which finds its home from the first python3 on PATH (a venv's
    # or pyenv's would hide the qgis module); the plugin drops PYTHONHOME again for arcpro
    home = subprocess.run(["/usr/bin/python3", "-c", "import sys; print(sys.prefix)"], capture_output=True,
                          text=True, check=True).stdout.strip()
    env.update(PYTHONHOME=home, QGIS_CUSTOM_CONFIG_PATH=str(profile), QGIS_PLUGINPATH=str(plugins), XDG_RUNTIME_DIR=str(runtime))
    subprocess.run(["qgis_process.bin", "plugins", "enable", "arcpro_qgis"], check=True, capture_output=True,
                   env={**env, "QT_QPA_PLATFORM": "offscreen"})
    ini = profile / "profiles" / "default" / "QGIS" / "QGIS3.ini"
    ini.write_text(ini.read_text() + "\n[core]\nNewsFeed\\httpsfeedqgisorg\\disabled=true\n"
                   "\n[qgis]\ncheckVersion=false\nshowTips322=false\n")
    from arcpro_geo.synth.city import make_demo_city

    city = make_demo_city(work / "city", n_buildings=args.buildings, seed=0)
    params = {"POINTS": [str(p) for p in city.laz_paths], "FOOTPRINTS": str(city.footprints_path),
              "OUTPUT": str(work / "run"), "WORKERS": 1}
    env.update(SHOT_OUT=str(shots), SHOT_PARAMS=json.dumps(params))
    cmd = ["xvfb-run", "-a", "-s", "-screen 0 1400x900x24", "qgis", "--nologo", "--noversioncheck",
           "--code", str(REPO / "scripts" / "qgis_screenshots_in_qgis.py")]
    proc = subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=600)
    status = json.loads((shots / "status.json").read_text()) if (shots / "status.json").is_file() else {}
    if proc.returncode != 0 or status.get("error") or not status:
        print(proc.stdout[-3000:], proc.stderr[-3000:], status.get("error"), sep="\n", file=sys.stderr)
        print(f"qgis_screenshots: failed (QGIS exit {proc.returncode}); files in {work}", file=sys.stderr)
        return 1
    args.out.mkdir(parents=True, exist_ok=True)
    for name in SHOTS:
        shutil.copy2(shots / name, args.out / name)
    print(json.dumps({k: status[k] for k in ("shots", "layer", "log")}, indent=2))
    print(f"wrote {', '.join(SHOTS)} to {args.out}")
    if not args.keep:
        shutil.rmtree(work, ignore_errors=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
