"""Errors raised by the tiling stage, in the project's three tiers.

Tier 1 (configuration) errors are raised before any data is read; tier 2 (input) errors are fatal
and name the file; per-building problems are never raised: they are recorded in the
``TilingSummary`` so the run can give that building a verdict and go on.
"""
from __future__ import annotations


class TilingError(Exception):
    """Base class of every error the tiling stage raises."""


class TilingConfigError(TilingError, ValueError):
    """A bad option (tier 1): raised by ``TilingOptions`` before any file is opened."""


class InputError(TilingError):
    """A fatal input problem (tier 2). ``path`` names the offending file where there is one."""

    def __init__(self, message: str, path: str | None = None):
        super().__init__(message)
        self.path = path


class PointFileError(InputError):
    """A point file is missing, unreadable, of an unknown format, corrupt or truncated."""


class NonFiniteCoordinatesError(PointFileError):
    """A point file holds NaN/inf coordinates and ``nonfinite="error"`` was asked for."""


class FootprintFileError(InputError):
    """A footprint file is missing, unreadable, empty, or its id field is unusable."""


class MissingCRSError(InputError):
    """No CRS is known for the points (none in the file, none given) and one is required."""


class CRSMismatchError(InputError):
    """Point files disagree on their CRS."""


class GeographicCRSError(InputError):
    """The points are in a geographic CRS (degrees): heights and contours need metres."""


class NoOverlapError(InputError):
    """Points and footprints do not overlap at all: almost always a wrong CRS."""


class CRSUnitError(InputError):
    """The points' CRS has x/y in a unit other than the metre (US feet, ...)."""
