"""Program checks: the rules every program obeys before the compiler sees it.

Checks run in an order that keeps a hostile file cheap: limits first (counts only), then numbers,
then the polygon tests (shapely), then nesting.
"""
from __future__ import annotations

import math
import re
from dataclasses import dataclass

from shapely.geometry import LinearRing, Polygon

from .errors import ProgramCheckError
from .grammar import GROUND_ASCII, GROUND_NAME, MAX_LAYERS, MAX_TOTAL_VERTICES, MAX_VERTICES_PER_CONTOUR
from .program import Layer, Program, polygon_area
from .roofcheck import roof_problem

_NAME = re.compile(r"^[A-Za-z_][A-Za-z0-9_]*$")

#: Largest magnitude of any coordinate, height or ground z (program units). Projected CRSs stay
#: within about 2e7 m; beyond this, sums such as ground + heights or areas lose all precision or
#: overflow (``ground_z = 1e308`` compiles to a mesh of volume NaN).
MAX_ABS_VALUE = 1e8


@dataclass(frozen=True)
class Tolerance:
    """The one tolerance object of the core.

    ``length`` is the distance (program units) within which a child may stick out of its parent
    and below which two vertices count as the same; ``area`` the smallest contour area.
    """

    length: float = 1e-3
    area: float = 1e-6

    @classmethod
    def for_scale(cls, extent: float) -> "Tolerance":
        """Tolerance proportional to a program's horizontal extent (for normalised programs)."""
        e = max(float(extent), 1e-9)
        return cls(length=1e-4 * e, area=1e-8 * e * e)


DEFAULT_TOLERANCE = Tolerance()


def _loc(where, name: str | None, key: str, fallback: str) -> str:
    if where and name in where and key in where[name]:
        return where[name][key]
    return fallback


def check_program(program: Program, tol: Tolerance = DEFAULT_TOLERANCE, where=None) -> None:
    """Raise :class:`ProgramCheckError` naming the first broken rule and where it is.

    ``where`` maps layer name -> {"name"|"parent"|"h"|"c": location string} (the text parser
    passes line/column positions); without it, locations are given as ``layers[i].field``.
    """
    layers = program.layers
    if not isinstance(program.ground_z, (int, float)) or not math.isfinite(program.ground_z):
        raise ProgramCheckError(
            f"ground z must be a finite number, got {program.ground_z!r}", _loc(where, GROUND_NAME, "z", "ground_z")
        )
    if abs(program.ground_z) > MAX_ABS_VALUE:
        raise ProgramCheckError(f"ground z {program.ground_z:g} is out of range (|z| <= {MAX_ABS_VALUE:g})",
                                _loc(where, GROUND_NAME, "z", "ground_z"))
    if len(layers) == 0:
        raise ProgramCheckError("a program needs at least one layer", "layers")
    if len(layers) > MAX_LAYERS:
        raise ProgramCheckError(f"{len(layers)} layers exceed the limit of {MAX_LAYERS}", "layers")
    total = 0
    for i, layer in enumerate(layers):
        n = len(layer.contour)
        if n > MAX_VERTICES_PER_CONTOUR:
            raise ProgramCheckError(
                f"contour of {layer.name} has {n} vertices, limit {MAX_VERTICES_PER_CONTOUR}",
                _loc(where, layer.name, "c", f"layers[{i}].contour"),
            )
        total += n
    if total > MAX_TOTAL_VERTICES:
        raise ProgramCheckError(f"{total} vertices in all exceed the limit of {MAX_TOTAL_VERTICES}", "layers")

    defined: dict[str, int] = {}
    polys: dict[str, Polygon] = {}
    for i, layer in enumerate(layers):
        name = layer.name
        if not isinstance(name, str) or not _NAME.match(name) or name in (GROUND_NAME, GROUND_ASCII):
            raise ProgramCheckError(f"invalid layer name {name!r}", _loc(where, name, "name", f"layers[{i}].name"))
        if name in defined:
            raise ProgramCheckError(f"layer {name} is defined twice", _loc(where, name, "name", f"layers[{i}].name"))
        if layer.parent is not None and layer.parent not in defined:
            raise ProgramCheckError(
                f"parent {layer.parent} is not defined before {name}",
                _loc(where, name, "parent", f"layers[{i}].parent"),
            )
        if not isinstance(layer.h, (int, float)) or not math.isfinite(layer.h) or layer.h <= 0:
            raise ProgramCheckError(
                f"height of {name} must be a positive finite number, got {layer.h!r}",
                _loc(where, name, "h", f"layers[{i}].h"),
            )
        if layer.h > MAX_ABS_VALUE:
            raise ProgramCheckError(f"height of {name} {layer.h:g} is out of range (h <= {MAX_ABS_VALUE:g})",
                                    _loc(where, name, "h", f"layers[{i}].h"))
        polys[name] = check_contour(layer.contour, tol, f"contour of {name}", _loc(where, name, "c", f"layers[{i}].contour"))
        check_roof(layer, _loc(where, name, "roof", f"layers[{i}].roof"))
        if layer.parent is not None:
            parent_poly = polys[layer.parent]
            if not parent_poly.buffer(tol.length, join_style="mitre").covers(polys[name]):
                outside = polys[name].difference(parent_poly).area
                raise ProgramCheckError(
                    f"contour of {name} is not inside its parent {layer.parent} "
                    f"({outside:.6g} units² outside, tolerance {tol.length:g})",
                    _loc(where, name, "c", f"layers[{i}].contour"),
                )
        defined[name] = i


def check_roof(layer: Layer, where: str | None = None) -> None:
    """Raise :class:`ProgramCheckError` if the layer's roof breaks a rule of
    :func:`~arcpro_geo.dsl.roofcheck.roof_problem`."""
    why = roof_problem(layer.contour, layer.roof)
    if why is not None:
        kind = layer.roof.type if isinstance(layer.roof.type, str) else "?"
        raise ProgramCheckError(f"roof of {layer.name} ({kind}): {why}", where)


def check_contour(contour, tol: Tolerance = DEFAULT_TOLERANCE, what: str = "contour", where: str | None = None) -> Polygon:
    """Validate one contour; return it as a shapely polygon."""
    n = len(contour)
    if n < 3:
        raise ProgramCheckError(f"{what} has {n} vertices; a polygon needs at least 3", where)
    for k, p in enumerate(contour):
        if len(p) != 2 or not all(isinstance(v, (int, float)) and math.isfinite(v) for v in p):
            raise ProgramCheckError(f"{what}: vertex {k} is not a pair of finite numbers: {p!r}", where)
        if max(abs(p[0]), abs(p[1])) > MAX_ABS_VALUE:
            raise ProgramCheckError(f"{what}: vertex {k} {tuple(p)!r} is out of range (|x|, |y| <= {MAX_ABS_VALUE:g})",
                                    where)
    for k in range(n):
        if math.dist(contour[k], contour[(k + 1) % n]) <= tol.length * 1e-3:
            raise ProgramCheckError(f"{what}: vertices {k} and {(k + 1) % n} coincide", where)
    if not LinearRing(contour).is_simple:
        raise ProgramCheckError(f"{what} intersects itself", where)
    area = polygon_area(contour)
    if area <= 0:
        raise ProgramCheckError(
            f"{what} is clockwise or degenerate (signed area {area:.6g}); contours are counter-clockwise",
            where,
        )
    if area < tol.area:
        raise ProgramCheckError(f"{what} has area {area:.3g}, below the minimum {tol.area:g}", where)
    return Polygon(contour)
