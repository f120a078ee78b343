"""Optional dependencies ("extras" in ``pyproject.toml``) and which command needs which.

``pip install arcpro-geo`` gives the core: programs, the compiler, synthesis, CityJSON/CityGML/OBJ/
GLB writers and the filter on those files. Everything else comes with an extra. A command checks
what it needs before it starts (:func:`require`, with :func:`importlib.util.find_spec`, so nothing
heavy is imported), and the CLI turns any import of a missing extra's module that still happens
later into the same message (:func:`extra_of_module`): never a ``ModuleNotFoundError`` traceback.
"""
from __future__ import annotations

import importlib.util
from typing import Iterable

from .cli import UsageError

#: extra -> the top-level modules it installs (as imported, not as distributed)
EXTRAS: dict[str, tuple[str, ...]] = {
    "model": ("torch", "safetensors"),
    "gis": ("laspy", "lazrs", "pyproj", "pyogrio", "geopandas", "pandas", "pyarrow", "open3d", "osmium", "CSF"),
    "usd": ("pxr",),
    "render": ("pyvista", "vtk", "matplotlib"),
    "distributed": ("dask", "distributed"),
}
_MODULE_EXTRA = {m: extra for extra, modules in EXTRAS.items() for m in modules}

#: export format -> the extra its writer (and reader) needs; formats not listed need none
FORMAT_EXTRAS = {"usd": "usd", "gpkg": "gis", "parquet": "gis", "3dtiles": "gis"}


class MissingExtraError(UsageError):
    """A command needs extras that are not installed: a usage error (exit code 2), printed as
    ``arcpro COMMAND: error: this command needs the 'model' extra: pip install ...``."""

    def __init__(self, extras: Iterable[str], modules: Iterable[str], hint: str = ""):
        self.extras, self.modules = tuple(dict.fromkeys(extras)), tuple(dict.fromkeys(modules))
        self.hint = hint
        super().__init__()

    def __str__(self) -> str:
        names = " and ".join(f"'{e}'" for e in self.extras)
        noun = "extra" if len(self.extras) == 1 else "extras"
        return (f"this command needs the {names} {noun}: pip install 'arcpro-geo[{','.join(self.extras)}]' "
                f"(not installed: {', '.join(self.modules)}){self.hint}")


def _installed(module: str) -> bool:
    try:
        return importlib.util.find_spec(module) is not None
    except (ImportError, ValueError):  # a broken or blocked package counts as missing
        return False


def missing_modules(extra: str) -> list[str]:
    """The modules of ``extra`` that cannot be imported here."""
    return [m for m in EXTRAS[extra] if not _installed(m)]


def require(*extras: str | None) -> None:
    """Raise :class:`MissingExtraError` naming every extra of ``extras`` (None ignored) that is
    not fully installed."""
    absent = {e: missing_modules(e) for e in dict.fromkeys(x for x in extras if x)}
    absent = {e: m for e, m in absent.items() if m}
    if absent:
        raise MissingExtraError(absent, [m for ms in absent.values() for m in ms])


def format_extras(formats: Iterable[str]) -> list[str]:
    return [FORMAT_EXTRAS[f] for f in formats if f in FORMAT_EXTRAS]


def require_for_run(formats: Iterable[str], scheduler: str | None = None) -> None:
    """What ``arcpro run`` / ``arcpro demo`` need: the model, the GIS readers, the writers of
    ``formats`` and, on a Dask cluster, ``distributed``."""
    formats = list(formats)
    try:
        require("model", "gis", *format_extras(formats), "distributed" if scheduler else None)
    except MissingExtraError as e:
        only_formats = [f for f in formats if FORMAT_EXTRAS.get(f) in e.extras and FORMAT_EXTRAS[f] != "gis"]
        if only_formats:
            e.hint = f"; or leave {', '.join(only_formats)} out of --formats"
        raise


def extra_of_module(name: str | None) -> str | None:
    """The extra that installs module ``name`` (``"torch.nn"`` -> ``"model"``), or None."""
    return _MODULE_EXTRA.get((name or "").partition(".")[0])


def from_import_error(e: ImportError) -> MissingExtraError | None:
    """The missing extra behind ``e``, or None when ``e`` is about something else."""
    if not isinstance(e, ModuleNotFoundError):
        return None
    extra = extra_of_module(e.name)
    return None if extra is None else MissingExtraError([extra], [e.name.partition(".")[0]])
