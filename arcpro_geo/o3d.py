"""open3d, imported without the web viewer it imports unasked.

``import open3d`` runs ``open3d.visualization``, which imports ``draw_plotly`` and with it plotly
and dash: about 0.6 s of every process's start-up (``python -X importtime``), for a viewer this
package never uses (pyvista draws the pictures). :func:`open3d` puts a stand-in for that one
module in place first; its three functions import the real module when called, so nothing of
open3d is lost. Every import of open3d in the package goes through here.
"""
from __future__ import annotations

import importlib
import sys
import types

PLOTLY_MODULE = "open3d.visualization.draw_plotly"
PLOTLY_FUNCTIONS = ("get_plotly_fig", "draw_plotly", "draw_plotly_server")


def _deferred(name: str):
    def call(*args, **kwargs):
        real = sys.modules.get(PLOTLY_MODULE)
        if real is None or getattr(real, "__arcpro_stand_in__", False):
            sys.modules.pop(PLOTLY_MODULE, None)
            real = importlib.import_module(PLOTLY_MODULE)
            viz = sys.modules.get("open3d.visualization")
            if viz is not None:
                for fn in PLOTLY_FUNCTIONS:
                    setattr(viz, fn, getattr(real, fn))
        return getattr(real, name)(*args, **kwargs)

    call.__name__ = call.__qualname__ = name
    call.__doc__ = f"open3d.visualization.{name}, imported on first call (plotly and dash with it)."
    return call


def open3d():
    """The ``open3d`` module (ImportError where it is not installed)."""
    mod = sys.modules.get("open3d")
    if mod is not None:
        return mod
    if PLOTLY_MODULE not in sys.modules:
        stand_in = types.ModuleType(PLOTLY_MODULE, "stand-in until first use (arcpro_geo.o3d)")
        stand_in.__arcpro_stand_in__ = True
        for fn in PLOTLY_FUNCTIONS:
            setattr(stand_in, fn, _deferred(fn))
        sys.modules[PLOTLY_MODULE] = stand_in
    try:
        import open3d as mod
    except BaseException:
        if getattr(sys.modules.get(PLOTLY_MODULE), "__arcpro_stand_in__", False):
            del sys.modules[PLOTLY_MODULE]
        raise
    return mod
