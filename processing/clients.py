"""The JavaScript clients arcpro-geo uses (CesiumJS for ``arcpro view``; the tests add the Khronos
glTF validator and loaders.gl): npm packages installed once per machine, with the ordinary npm
client, under ``$ARCPRO_CLIENTS`` (default ``~/.cache/arcpro-geo/clients``), one folder per
package and version. Nothing of them is committed to the repository or shipped in the wheel.
"""
from __future__ import annotations

import os
import shutil
import subprocess
from pathlib import Path

CESIUM = "cesium@1.145.0"


class ClientError(RuntimeError):
    """An npm client is not installed and cannot be installed here (the message says why)."""


def clients_dir() -> Path:
    return Path(os.environ.get("ARCPRO_CLIENTS") or Path.home() / ".cache" / "arcpro-geo" / "clients")


def _split(spec: str) -> tuple[str, str]:
    at = spec.rindex("@")
    if at <= 0:
        raise ValueError(f"npm spec {spec!r} must pin a version: name@version")
    return spec[:at], spec[at + 1:]


def npm_package(*specs: str, install: bool = True, timeout_s: int = 1800) -> Path:
    """The ``node_modules`` folder holding the pinned npm packages ``specs`` (``name@version``),
    installed by ``npm install`` on first use when ``install``; raises :class:`ClientError`."""
    names = [_split(s) for s in specs]
    home = clients_dir() / "+".join(f"{n.replace('/', '_').lstrip('@')}-{v}" for n, v in names)
    modules = home / "node_modules"
    if all((modules / n / "package.json").is_file() for n, _ in names):
        return modules
    what = " ".join(specs)
    if not install:
        raise ClientError(f"{what} is not installed under {home}")
    if shutil.which("npm") is None or shutil.which("node") is None:
        raise ClientError(f"{what} is needed and node/npm are not installed to fetch it (apt-get install npm)")
    home.mkdir(parents=True, exist_ok=True)
    try:
        proc = subprocess.run(["npm", "install", "--prefix", str(home), "--no-audit", "--no-fund", "--no-save", *specs],
                              capture_output=True, text=True, timeout=timeout_s)
    except subprocess.TimeoutExpired:
        raise ClientError(f"npm install {what} did not finish in {timeout_s} s") from None
    if proc.returncode != 0 or not all((modules / n / "package.json").is_file() for n, _ in names):
        raise ClientError(f"npm could not install {what} into {home}: {proc.stderr.strip()[-1500:]}")
    return modules


def cesium_build(install: bool = True) -> Path:
    """CesiumJS's built folder (``Cesium.js``, ``Workers/``, ``Assets/``, ``Widgets/``) of the pinned
    npm package ``cesium``; ``$ARCPRO_CESIUM`` may name another such folder."""
    own = os.environ.get("ARCPRO_CESIUM")
    if own:
        build = Path(own)
        if not (build / "Cesium.js").is_file():
            raise ClientError(f"ARCPRO_CESIUM={own}: no Cesium.js there (it must name CesiumJS's Build/Cesium folder)")
        return build
    build = npm_package(CESIUM, install=install) / "cesium" / "Build" / "Cesium"
    if not (build / "Cesium.js").is_file():
        raise ClientError(f"{build}: the cesium package has no Build/Cesium/Cesium.js")
    return build
