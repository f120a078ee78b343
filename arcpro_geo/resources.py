"""Files shipped inside the installed package: the default model, the USD schema and the QGIS plugin.

Every path to package data goes through here, found with :mod:`importlib.resources` from the
installed package, so that a normal install (``pip install arcpro-geo``), an editable one and a
checkout all find the same files. Nothing here imports torch: the weights are reached from the
top package (``arcpro_geo/model/weights/`` lies inside ``arcpro_geo/`` in every layout), not by
importing ``arcpro_geo.model``.
"""
from __future__ import annotations

from importlib.resources import files
from pathlib import Path

#: The shipped default checkpoint, relative to the ``arcpro_geo`` package.
DEFAULT_WEIGHTS_RESOURCE = ("arcpro_geo", "model/weights/default.safetensors")
#: The ``ArcProProgramAPI`` USD schema folder (plugInfo.json, generatedSchema.usda).
USD_SCHEMA_RESOURCE = ("arcpro_geo.export", "usd_schema")
#: The QGIS plugin's folder (``arcpro qgis-plugin`` zips it).
QGIS_PLUGIN_RESOURCE = ("arcpro_geo", "qgis_plugin")


class ResourceError(RuntimeError):
    """A shipped file cannot be reached as a file on disk."""


def package_path(package: str, relative: str) -> Path:
    """``relative`` (a ``/``-separated path) inside the installed ``package``, as a filesystem path.

    The path is returned whether or not the file exists (callers say what is missing and how to
    fix it). Packages imported from a zip archive have no such path: that is an error."""
    node = files(package)
    for part in relative.split("/"):
        node = node / part
    if not isinstance(node, Path):
        raise ResourceError(f"{package}/{relative} is not a file on disk (package imported from {node!r}); "
                            "install arcpro-geo unpacked (pip install arcpro-geo)")
    return node


def default_weights() -> Path:
    """The shipped default model checkpoint (``default.safetensors``)."""
    return package_path(*DEFAULT_WEIGHTS_RESOURCE)


def usd_schema_dir() -> Path:
    """The folder of the ``ArcProProgramAPI`` USD schema plugin."""
    return package_path(*USD_SCHEMA_RESOURCE)


def qgis_plugin_dir() -> Path:
    """The folder of the QGIS plugin's sources (metadata.txt, the provider, the algorithms)."""
    return package_path(*QGIS_PLUGIN_RESOURCE)
