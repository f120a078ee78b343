"""CRS handling: parsing user spellings, naming, comparing, reprojecting and describing extents.

A CRS is carried through the stage as a short string (``"EPSG:28992"`` where an authority code
exists, WKT otherwise) so the value types stay plain and picklable for process pools and Dask.
"""
from __future__ import annotations

import numpy as np
import pyproj
import shapely

from .errors import TilingConfigError


def parse_crs(value, option: str = "crs") -> pyproj.CRS:
    """A pyproj CRS from a user spelling (``EPSG:28992``, ``28992``, WKT, PROJ string)."""
    if isinstance(value, pyproj.CRS):
        return value
    text = str(value).strip()
    if text.isdigit():
        text = f"EPSG:{text}"
    try:
        return pyproj.CRS.from_user_input(text)
    except pyproj.exceptions.CRSError as e:
        raise TilingConfigError(
            f"tiling: option {option}: cannot understand CRS {value!r} ({e}); "
            "write it as an authority code such as EPSG:28992"
        ) from None


def crs_name(crs: pyproj.CRS | None) -> str | None:
    """Short stable name: 'EPSG:xxxx' when the CRS has an authority code, else its WKT."""
    if crs is None:
        return None
    auth = crs.to_authority(min_confidence=90)
    if auth is not None:
        return f"{auth[0]}:{auth[1]}"
    return crs.to_wkt()


def horizontal(crs: pyproj.CRS) -> pyproj.CRS:
    """The horizontal part of a compound CRS (e.g. EPSG:7415 -> EPSG:28992); else the CRS."""
    if crs.is_compound and crs.sub_crs_list:
        return crs.sub_crs_list[0]
    return crs


def vertical_unit(crs: pyproj.CRS) -> tuple[str, float]:
    """(unit name, metres per unit) of the heights: the vertical part of a compound CRS (EPSG:7415:
    metre; NAVD88 height (ftUS): US survey foot), or of a 3D CRS; ("metre", 1.0) otherwise."""
    axes = []
    if crs.is_compound and len(crs.sub_crs_list) > 1:
        axes = crs.sub_crs_list[1].axis_info
    elif crs.is_vertical:
        axes = crs.axis_info
    elif len(crs.axis_info) == 3:
        axes = crs.axis_info[2:]
    for a in axes:
        if a.direction in ("up", "down") or len(axes) == 1:
            return a.unit_name, float(a.unit_conversion_factor)
    return "metre", 1.0


def horizontal_unit(crs: pyproj.CRS) -> tuple[str, float]:
    """(unit name, metres per unit) of x/y of a projected CRS; ("metre", 1.0) for others."""
    h = horizontal(crs)
    if h.is_projected and h.axis_info:
        return h.axis_info[0].unit_name, float(h.axis_info[0].unit_conversion_factor)
    return "metre", 1.0


def same_crs(a: pyproj.CRS, b: pyproj.CRS) -> bool:
    """Equal horizontal CRSs (axis order ignored: everything here is x=east, y=north)."""
    return horizontal(a).equals(horizontal(b), ignore_axis_order=True)


def reproject_geometries(geoms: np.ndarray, src: pyproj.CRS, dst: pyproj.CRS) -> np.ndarray:
    """Reproject an array of shapely geometries (x/y only) from ``src`` to ``dst``."""
    if same_crs(src, dst):
        return geoms
    tr = pyproj.Transformer.from_crs(horizontal(src), horizontal(dst), always_xy=True)

    def fn(coords: np.ndarray) -> np.ndarray:
        x, y = tr.transform(coords[:, 0], coords[:, 1])
        return np.column_stack([x, y])

    return shapely.transform(geoms, fn)


def format_bounds(bounds, crs: str | None) -> str:
    """'[minx, miny, maxx, maxy] in EPSG:xxxx' with sensible precision for degrees or metres."""
    minx, miny, maxx, maxy = (float(v) for v in bounds)
    digits = 6 if max(abs(minx), abs(maxx), abs(miny), abs(maxy)) <= 360 else 2
    where = crs if crs and len(crs) < 40 else ("a custom CRS" if crs else "an unknown CRS")
    return f"[{minx:.{digits}f}, {miny:.{digits}f}, {maxx:.{digits}f}, {maxy:.{digits}f}] in {where}"
