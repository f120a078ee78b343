"""``arcpro qgis-plugin --out DIR``: build the QGIS plugin zip (docs/qgis.md).

The zip holds the plugin folder ``arcpro_qgis/`` at its root, as QGIS's plugin installer expects
("Install from ZIP"): the sources shipped in the package (``arcpro_geo/qgis_plugin``, found
through :mod:`arcpro_geo.resources`, so a wheel install builds it too), ``metadata.txt`` stamped
with this version, and ``arcpro_install.txt`` naming the ``arcpro`` executable that built it, the
one the plugin runs unless configured otherwise.
"""
from __future__ import annotations

import argparse
import os
import re
import shutil
import sys
import zipfile
from pathlib import Path

PLUGIN_FOLDER = "arcpro_qgis"
RECORD_FILE = "arcpro_install.txt"  # read by arcpro_qgis/arcpro_cli.py
_SHIPPED = re.compile(r"^[A-Za-z0-9_]+\.(py|txt|svg)$")
_EPOCH = (1980, 1, 1, 0, 0, 0)  # fixed timestamps: the same sources give the same zip

_EPILOG = """examples:
  arcpro qgis-plugin --out dist/        -> dist/arcpro_qgis.zip (QGIS: Plugins > Install from ZIP)
  arcpro qgis-plugin --out dist/ --arcpro /opt/arcpro/.venv/bin/arcpro

The plugin runs the arcpro recorded here unless QGIS's Processing setting 'arcpro executable' or
$ARCPRO_EXECUTABLE names another; then it looks on PATH (docs/qgis.md).
"""


def register(subparsers, summary: str) -> None:
    p = subparsers.add_parser(
        "qgis-plugin", help=summary, epilog=_EPILOG, formatter_class=argparse.RawDescriptionHelpFormatter,
        description="Write the arcpro-geo QGIS plugin as a zip to install in QGIS (3.22 or newer). Its "
        "Processing provider offers Reconstruct buildings (arcpro run), Filter buildings by program (arcpro "
        "filter) and Export a run (arcpro export); QGIS's Python runs it, and it runs this arcpro command.")
    p.add_argument("--out", type=Path, required=True, metavar="DIR", help="output folder (created)")
    p.add_argument("--arcpro", default=None, metavar="PATH",
                   help="the arcpro executable the plugin runs by default (default: this one)")
    p.add_argument("--no-record", action="store_true",
                   help="record no executable: the plugin then uses its setting, $ARCPRO_EXECUTABLE or PATH")
    p.set_defaults(func=_build)


def this_arcpro() -> str | None:
    """The ``arcpro`` executable of the running install, absolute (None when there is none)."""
    argv0 = Path(sys.argv[0])
    if argv0.name in ("arcpro", "arcpro.exe") and argv0.is_file():
        return str(argv0.absolute())
    beside = Path(sys.executable).parent / ("arcpro.exe" if os.name == "nt" else "arcpro")
    if beside.is_file():
        return str(beside.absolute())
    found = shutil.which("arcpro")
    return str(Path(found).absolute()) if found else None


def build_plugin_zip(out_dir, arcpro: str | None) -> Path:
    """Write ``out_dir/arcpro_qgis.zip``; ``arcpro`` is recorded as the default executable."""
    from arcpro_geo import __version__
    from arcpro_geo.resources import qgis_plugin_dir

    src = qgis_plugin_dir()
    files = sorted(p for p in src.iterdir() if p.is_file() and _SHIPPED.match(p.name))
    if not any(p.name == "metadata.txt" for p in files):
        raise FileNotFoundError(f"{src / 'metadata.txt'}: the plugin's sources are incomplete (reinstall arcpro-geo)")
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    target = out_dir / f"{PLUGIN_FOLDER}.zip"
    tmp = target.with_name(f".{target.name}.tmp")

    def add(z: zipfile.ZipFile, name: str, data: bytes) -> None:
        info = zipfile.ZipInfo(f"{PLUGIN_FOLDER}/{name}", date_time=_EPOCH)
        info.external_attr = 0o644 << 16
        info.compress_type = zipfile.ZIP_DEFLATED
        z.writestr(info, data)

    with zipfile.ZipFile(tmp, "w") as z:
        for p in files:
            data = p.read_bytes()
            if p.name == "metadata.txt":
                data = re.sub(rb"(?m)^version=.*$", f"version={__version__}".encode(), data)
            add(z, p.name, data)
        if arcpro:
            add(z, RECORD_FILE, (arcpro + "\n").encode())
    os.replace(tmp, target)
    return target


def _build(args) -> int:
    from arcpro_geo.processing.cli import EXIT_OK, UsageError

    if args.out.exists() and not args.out.is_dir():
        raise UsageError(f"--out {args.out}: exists and is not a directory")
    arcpro = None
    if not args.no_record:
        arcpro = args.arcpro or this_arcpro()
        if args.arcpro and not (os.path.isfile(args.arcpro) and os.access(args.arcpro, os.X_OK)):
            raise UsageError(f"--arcpro {args.arcpro}: not an executable file")
        arcpro = str(Path(arcpro).absolute()) if arcpro else None
    target = build_plugin_zip(args.out, arcpro)
    print(f"{target}")
    print(f"QGIS: Plugins > Manage and Install Plugins > Install from ZIP; the plugin runs "
          f"{arcpro or 'the arcpro of its setting, $ARCPRO_EXECUTABLE or PATH'} (docs/qgis.md)")
    return EXIT_OK
