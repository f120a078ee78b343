"""The arcpro-geo QGIS plugin: a Processing provider whose algorithms drive the ``arcpro`` CLI.

This folder is the plugin as QGIS installs it (``arcpro qgis-plugin --out DIR`` zips it with the
folder ``arcpro_qgis/`` at the root). QGIS runs its own Python, not arcpro-geo's environment, so
nothing here imports ``arcpro_geo``: the algorithms run the ``arcpro`` executable as a subprocess
(``arcpro_cli.py``) and read its ``--progress json`` stream. Only ``classFactory`` is defined at
import time, so this package also imports, without QGIS, in arcpro-geo's own environment.
"""


def classFactory(iface):  # noqa: N802 (the name QGIS calls)
    from .plugin import ArcproPlugin

    return ArcproPlugin(iface)
