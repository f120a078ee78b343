"""Placing a city on the globe: CRS coordinates -> earth-centred, earth-fixed (ECEF, EPSG:4978)
and a local east-north-up (ENU) frame, what 3D Tiles wants (3D Tiles 1.1, "Coordinate reference
system": tile coordinates are in EPSG:4978 after the tile transforms).

Every vertex is reprojected by pyproj, then written relative to an ENU frame at the city's origin
whose 4x4 matrix is the tileset root's ``transform``. Rotating the CRS axes rigidly onto ENU would
not do: grid north differs from true north (meridian convergence, about half a degree at Delft in
RD New) and the projection's scale differs from 1, metres over a city.

Heights: a CRS without a vertical datum (EPSG:28992) gives no meaning to z; pyproj then takes z as
a height above the CRS's ellipsoid. A compound CRS (EPSG:7415, RD + NAP) is converted to
ellipsoidal heights only where PROJ has the geoid grid (``nl_nsgi_nlgeo2018.tif``); without it PROJ
falls back to the same ellipsoidal reading, and :func:`EcefPlacement.vertical_note` says so.
"""
from __future__ import annotations

import warnings
from dataclasses import dataclass, field

import numpy as np

ECEF = "EPSG:4978"


class PlacementError(ValueError):
    """The city cannot be placed on the globe (no CRS, or one PROJ cannot transform)."""


def enu_frame(ecef_origin: np.ndarray) -> np.ndarray:
    """3x3 matrix whose columns are the east, north and up unit vectors (ECEF) at ``ecef_origin``
    (geodetic up on the WGS84 ellipsoid)."""
    import pyproj

    lon, lat, _ = pyproj.Transformer.from_crs(ECEF, "EPSG:4979", always_xy=True).transform(*ecef_origin)
    lo, la = np.radians(lon), np.radians(lat)
    east = np.array([-np.sin(lo), np.cos(lo), 0.0])
    north = np.array([-np.sin(la) * np.cos(lo), -np.sin(la) * np.sin(lo), np.cos(la)])
    up = np.array([np.cos(la) * np.cos(lo), np.cos(la) * np.sin(lo), np.sin(la)])
    return np.stack([east, north, up], axis=1)


def _group(crs):
    import pyproj

    with warnings.catch_warnings():  # a missing grid is reported by the note
        warnings.simplefilter("ignore", UserWarning)
        return pyproj.transformer.TransformerGroup(crs, ECEF, always_xy=True)


def _best_transformer(crs) -> tuple[object, str | None]:
    """PROJ's most accurate operation to ECEF and None; or, where its grids are missing, the best
    one that runs and a note saying what is lost. For a compound CRS without its geoid grid the
    horizontal part's operation is used (z read as ellipsoidal height): PROJ's own fallback for
    the compound CRS would also drop to a ballpark *horizontal* shift (about 100 m off in RD New)."""
    group = _group(crs)
    if group.transformers and group.best_available:
        return group.transformers[0], None
    missing = sorted({g.short_name for op in group.unavailable_operations for g in op.grids if not g.available})
    why = f"PROJ grids {', '.join(missing)} are not installed" if missing else "PROJ's best operation is unavailable"
    if crs.is_compound and crs.sub_crs_list:
        flat = _group(crs.sub_crs_list[0])
        if flat.transformers:
            return flat.transformers[0], (f"{why}: heights were not converted to the ellipsoid (z taken as height "
                                          f"above the ellipsoid of {crs.sub_crs_list[0].name})")
    if not group.transformers:
        raise PlacementError(f"3D Tiles: PROJ has no available operation from {crs.name} to ECEF ({ECEF}); {why}")
    return group.transformers[0], f"{why}: placed with the less accurate {group.transformers[0].description}"


@dataclass(frozen=True)
class EcefPlacement:
    """CRS coordinates -> the local ENU frame at ``origin_crs`` (metres, Z up)."""

    crs: str
    origin_crs: np.ndarray  # (3,) in CRS units
    origin_ecef: np.ndarray  # (3,) metres
    rotation: np.ndarray  # (3, 3): columns east, north, up in ECEF
    operation: str  # the PROJ operation used
    vertical_note: str | None  # why heights may be off, None when PROJ used its best operation
    _transformer: object = field(repr=False, compare=False)

    @classmethod
    def at(cls, crs: str | None, origin_crs) -> "EcefPlacement":
        if not crs:
            raise PlacementError("3D Tiles need the city's CRS to place it on the globe, and the run records none "
                                 "(pass --crs, e.g. --crs EPSG:28992)")
        import pyproj

        try:
            tr, note = _best_transformer(pyproj.CRS.from_user_input(crs))
        except pyproj.exceptions.ProjError as e:  # CRSError is one
            raise PlacementError(f"3D Tiles: cannot transform CRS {crs!r} to ECEF ({ECEF}): {e}") from None
        origin_crs = np.asarray(origin_crs, dtype=np.float64)
        origin = np.array(tr.transform(*origin_crs), dtype=np.float64)
        if not np.all(np.isfinite(origin)):
            raise PlacementError(f"3D Tiles: the city origin {origin_crs.tolist()} in {crs} has no ECEF position")
        return cls(crs, origin_crs, origin, enu_frame(origin), tr.description, note, tr)

    def to_ecef(self, xyz: np.ndarray) -> np.ndarray:
        xyz = np.asarray(xyz, dtype=np.float64)
        x, y, z = self._transformer.transform(xyz[:, 0], xyz[:, 1], xyz[:, 2])
        return np.stack([x, y, z], axis=1)

    def to_local(self, xyz: np.ndarray) -> np.ndarray:
        """(N, 3) CRS coordinates -> (N, 3) metres in the ENU frame (x east, y north, z up)."""
        return (self.to_ecef(xyz) - self.origin_ecef) @ self.rotation

    def matrix(self) -> list[float]:
        """The local frame -> ECEF as a column-major 4x4 (3D Tiles ``transform``)."""
        m = np.eye(4)
        m[:3, :3] = self.rotation
        m[:3, 3] = self.origin_ecef
        return [float(v) for v in m.T.ravel()]
