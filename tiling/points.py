"""Point cloud readers: LAS/LAZ streamed in chunks, PLY/PCD via open3d, plain-text XYZ via numpy.

Every reader is a ``PointSource``: opening it reads only the header (so missing, foreign or
corrupt files fail before any work is done), ``bounds`` gives the x/y extent, and
``iter_chunks(n)`` yields ``PointChunk``s of at most ``n`` points. LAS/LAZ and XYZ stream, so a
file larger than memory never has to fit; PLY/PCD are read whole by open3d (they have no chunked
reader) and then handed out in chunks like the others.
"""
from __future__ import annotations

import itertools
import logging
import math
import os
from dataclasses import dataclass
from typing import Iterator

import numpy as np
import pyproj

from .crs import crs_name, horizontal
from .errors import CRSUnitError, GeographicCRSError, NonFiniteCoordinatesError, PointFileError, TilingConfigError
from .types import PointChunk

log = logging.getLogger(__name__)

LAS_SUFFIXES = (".las", ".laz")
OPEN3D_SUFFIXES = (".ply", ".pcd")
TEXT_SUFFIXES = (".xyz", ".txt")
SUPPORTED = LAS_SUFFIXES + OPEN3D_SUFFIXES + TEXT_SUFFIXES


@dataclass(frozen=True)
class SourceInfo:
    """What the header (or a scan) says about a point file."""

    path: str
    format: str
    count: int
    bounds: tuple[float, float, float, float] | None  # x/y extent, None if the file is empty
    crs: pyproj.CRS | None  # as recorded in the file


def open_point_source(path, nonfinite: str = "drop") -> "PointSource":
    """Open a point file by its suffix; raises ``PointFileError`` naming the file on any problem."""
    path = os.fspath(path)
    if not os.path.isfile(path):
        raise PointFileError(f"point file not found: {path}", path)
    suffix = os.path.splitext(path)[1].lower()
    if suffix in LAS_SUFFIXES:
        return LasSource(path, nonfinite)
    if suffix in OPEN3D_SUFFIXES:
        return Open3dSource(path, nonfinite)
    if suffix in TEXT_SUFFIXES:
        return TextXyzSource(path, nonfinite)
    raise PointFileError(f"{path}: unsupported point format {suffix!r}; supported: {', '.join(SUPPORTED)}", path)


class PointSource:
    """Base class: ``info`` (header facts) and ``iter_chunks``."""

    info: SourceInfo

    def __init__(self, path: str, nonfinite: str):
        self.path = path
        self.nonfinite = nonfinite
        self._xy = None  # pyproj Transformer to the run's CRS, for a file in another CRS
        self._zscale = 1.0  # z unit -> metres (a vertical CRS in feet)
        self.conversion: str | None = None  # what set_target does to this file's coordinates, in words

    def set_target(self, declared: pyproj.CRS | None, run_crs: pyproj.CRS | None) -> None:
        """Points of this file are in ``declared`` (its own CRS or --points-crs); hand them out in
        ``run_crs``: x/y reprojected when the horizontal CRSs differ, z converted to metres when the
        vertical unit is not the metre. ``info.bounds`` follows."""
        from .crs import same_crs, vertical_unit

        notes = []
        if declared is not None and run_crs is not None and not same_crs(declared, run_crs):
            self._xy = pyproj.Transformer.from_crs(horizontal(declared), horizontal(run_crs), always_xy=True)
            if self.info.bounds is not None:
                b = self._xy.transform_bounds(*self.info.bounds, densify_pts=21)
                object.__setattr__(self.info, "bounds", tuple(float(v) for v in b))
            notes.append(f"x/y reprojected {crs_name(declared)} -> {crs_name(run_crs)}")
        if declared is not None:
            unit, factor = vertical_unit(declared)
            if factor != 1.0:
                self._zscale = factor
                notes.append(f"z converted from {unit} to metres (x {factor:g})")
        self.conversion = "; ".join(notes) or None
        if self.conversion:
            log.warning("%s: %s", self.path, self.conversion)

    def iter_chunks(self, chunk_size: int, crs: str | None) -> Iterator[PointChunk]:
        raise NotImplementedError

    def read_ranges(self, ranges: list[tuple[int, int]], chunk_size: int, crs: str | None) -> Iterator[PointChunk]:
        """The points of the ``[start, stop)`` ranges of point indices in the file (ascending, not
        overlapping), in file order, in chunks of at most ``chunk_size`` points: the same points
        ``iter_chunks`` hands out for those indices. A range that starts or ends inside a chunk
        from which non-finite points were dropped is read as that whole chunk (only whole chunks
        can be cut where points were dropped; ``TilingPlan`` asks for such chunks whole).

        This one streams the file again and cuts the chunks (text files); LAS/LAZ seeks to the
        ranges and PLY/PCD slices the cloud it holds."""
        if not ranges:
            return
        k = 0
        for chunk in self.iter_chunks(chunk_size, crs):
            a = chunk.offset
            b = a + len(chunk) + chunk.n_nonfinite_dropped
            while k < len(ranges) and ranges[k][1] <= a:
                k += 1
            if k == len(ranges):
                return
            j = k
            while j < len(ranges) and ranges[j][0] < b:
                lo, hi = max(ranges[j][0], a), min(ranges[j][1], b)
                if chunk.n_nonfinite_dropped or (lo == a and hi == b):
                    yield chunk
                    break
                yield _slice_chunk(chunk, lo - a, hi - a)
                j += 1

    def _make_chunk(self, xyz: tuple[np.ndarray, np.ndarray, np.ndarray], offset: int, crs: str | None,
                    **extra) -> PointChunk:
        """Drop (or refuse) non-finite coordinates, then build the chunk."""
        x, y, z = (np.ascontiguousarray(a, dtype=np.float64) for a in xyz)
        if self._xy is not None:
            x, y = (np.asarray(a, dtype=np.float64) for a in self._xy.transform(x, y))
        if self._zscale != 1.0:
            z = z * self._zscale
        finite = np.isfinite(x) & np.isfinite(y) & np.isfinite(z)
        n_bad = int(finite.size - np.count_nonzero(finite))
        if n_bad:
            if self.nonfinite == "error":
                first = int(offset + np.flatnonzero(~finite)[0])
                raise NonFiniteCoordinatesError(
                    f"{self.path}: {n_bad} point(s) with NaN/inf coordinates (first at point {first}); "
                    "clean the file or let the reader drop them (nonfinite='drop')", self.path)
            x, y, z = x[finite], y[finite], z[finite]
            extra = {k: (v[finite] if v is not None else None) for k, v in extra.items()}
        return PointChunk(x=x, y=y, z=z, crs=crs, source=self.path, offset=offset,
                          n_nonfinite_dropped=n_bad, **extra)


class LasSource(PointSource):
    """LAS/LAZ 1.2-1.4 via laspy (lazrs backend), streamed with ``chunk_iterator``."""

    def __init__(self, path: str, nonfinite: str):
        super().__init__(path, nonfinite)
        import laspy

        try:
            with laspy.open(path) as reader:
                h = reader.header
                crs = self._header_crs(h)
                count = int(h.point_count)
                _check_las_numbers(path, h)
                bounds = (float(h.mins[0]), float(h.mins[1]), float(h.maxs[0]), float(h.maxs[1])) if count else None
                self._dims = set(h.point_format.dimension_names)
                version = f"{h.version.major}.{h.version.minor}"
        except UnicodeDecodeError as e:
            raise PointFileError(f"{path}: corrupt LAS header: {_undecodable_las_field(path) or 'a text field'} "
                                 f"is not valid text ({e.reason} at byte {e.start})", path) from None
        except (laspy.errors.LaspyException, OSError, ValueError, RuntimeError) as e:
            raise PointFileError(f"{path}: not a readable LAS/LAZ file ({e})", path) from None
        self.info = SourceInfo(path, f"LAS {version}", count, bounds, crs)

    def _header_crs(self, header) -> pyproj.CRS | None:
        try:
            return header.parse_crs()
        except Exception as e:  # laspy raises various types for malformed GeoTIFF/WKT VLRs
            log.warning("%s: CRS record present but unreadable (%s); treating the file as having no CRS",
                        self.path, e)
            return None

    def iter_chunks(self, chunk_size: int, crs: str | None) -> Iterator[PointChunk]:
        import laspy

        offset = 0
        try:
            with laspy.open(self.path, decompression_selection=_las_selection()) as reader:
                for pts in reader.chunk_iterator(chunk_size):
                    n = len(pts)
                    yield self._las_chunk(pts, offset, crs)
                    offset += n
        except (laspy.errors.LaspyException, OSError, RuntimeError, ValueError) as e:
            # lazrs reports truncation as a RuntimeError ("failed to fill whole buffer")
            raise PointFileError(
                f"{self.path}: corrupt or truncated point data after {offset} of {self.info.count} points ({e})",
                self.path) from None
        if offset < self.info.count:
            raise PointFileError(f"{self.path}: truncated: header promises {self.info.count} points, "
                                 f"only {offset} could be read", self.path)


    def _las_chunk(self, pts, offset: int, crs: str | None) -> PointChunk:
        extra = {"classification": np.asarray(pts.classification, dtype=np.uint8),
                 "intensity": np.asarray(pts.intensity) if "intensity" in self._dims else None,
                 "return_number": np.asarray(pts.return_number, dtype=np.uint8),
                 "number_of_returns": np.asarray(pts.number_of_returns, dtype=np.uint8),
                 "rgb": (np.column_stack([np.asarray(pts.red), np.asarray(pts.green), np.asarray(pts.blue)])
                         if {"red", "green", "blue"} <= self._dims else None)}
        return self._make_chunk((pts.x, pts.y, pts.z), offset, crs, **extra)

    def read_ranges(self, ranges: list[tuple[int, int]], chunk_size: int, crs: str | None) -> Iterator[PointChunk]:
        """Seeks to each range (a LAZ file decodes from the start of the compressed chunk that
        holds it, 50,000 points in most files) and reads it in chunks of at most ``chunk_size``."""
        import laspy

        if not ranges:
            return
        pos = ranges[0][0]
        try:
            with laspy.open(self.path, decompression_selection=_las_selection()) as reader:
                for start, stop in ranges:
                    pos = start
                    reader.seek(start)
                    while pos < stop:
                        pts = reader.read_points(min(chunk_size, stop - pos))
                        if len(pts) == 0:
                            raise PointFileError(f"{self.path}: truncated: header promises {self.info.count} "
                                                 f"points, only {pos} could be read", self.path)
                        yield self._las_chunk(pts, pos, crs)
                        pos += len(pts)
        except (laspy.errors.LaspyException, OSError, RuntimeError, ValueError) as e:
            raise PointFileError(
                f"{self.path}: corrupt or truncated point data after {pos} of {self.info.count} points ({e})",
                self.path) from None


def _slice_chunk(chunk: PointChunk, a: int, b: int) -> PointChunk:
    """Points ``a:b`` of a chunk from which nothing was dropped, as a chunk of their own."""
    import dataclasses

    cut = {f.name: getattr(chunk, f.name)[a:b] for f in dataclasses.fields(chunk)
           if isinstance(getattr(chunk, f.name), np.ndarray)}
    return dataclasses.replace(chunk, offset=chunk.offset + a, **cut)


def _las_selection():
    """The LAZ layers a chunk is made of: x/y with the return numbers, z, classification, intensity
    and RGB. In the layered point formats 6-10 (LAS 1.4) lazrs then skips GPS time, scan angle,
    user data, point source id, flags, NIR, wave packets and extra bytes (those read as zeros, and
    no chunk field holds them); formats 0-5 are one stream and are decoded whole either way."""
    import laspy

    S = laspy.DecompressionSelection
    return S.XY_RETURNS_CHANNEL | S.Z | S.CLASSIFICATION | S.INTENSITY | S.RGB


def _check_las_numbers(path: str, header) -> None:
    """Scales must be finite and non-zero, offsets and the header's extent finite: otherwise every
    coordinate is NaN, infinite or collapsed onto one value (a corrupt or wrongly written file)."""
    for k, axis in enumerate("xyz"):
        scale, offset = float(header.scales[k]), float(header.offsets[k])
        if not math.isfinite(scale) or scale == 0.0:
            raise PointFileError(f"{path}: LAS header field '{axis} scale' is {scale!r}; it must be a finite, non-zero "
                                 "number (the file is corrupt or was written wrongly)", path)
        if not math.isfinite(offset):
            raise PointFileError(f"{path}: LAS header field '{axis} offset' is {offset!r}; it must be a finite number",
                                 path)
        if int(header.point_count):
            for which, values in (("min", header.mins), ("max", header.maxs)):
                if not math.isfinite(float(values[k])):
                    raise PointFileError(f"{path}: LAS header field '{which} {axis}' is {float(values[k])!r}; it must "
                                         "be a finite number", path)


def _undecodable_las_field(path: str) -> str | None:
    """Which text field of a LAS header (or of a VLR header) is not valid text, or None."""
    import struct

    try:
        with open(path, "rb") as f:
            head = f.read(375)
            if len(head) < 227:
                return None
            fields = [("system identifier", 26, 32), ("generating software", 58, 32)]
            for name, off, n in fields:
                try:
                    head[off:off + n].decode("utf-8")
                except UnicodeDecodeError:
                    return f"field '{name}'"
            header_size, = struct.unpack("<H", head[94:96])
            n_vlrs, = struct.unpack("<I", head[100:104])
            f.seek(header_size)
            for k in range(min(n_vlrs, 10_000)):
                vh = f.read(54)
                if len(vh) < 54:
                    return None
                for name, off, n in (("user id", 2, 16), ("description", 22, 32)):
                    try:
                        vh[off:off + n].decode("utf-8")
                    except UnicodeDecodeError:
                        return f"variable-length record {k}: field '{name}'"
                length, = struct.unpack("<H", vh[20:22])
                f.seek(length, os.SEEK_CUR)
    except OSError:
        return None
    return None


class Open3dSource(PointSource):
    """PLY / PCD via open3d's tensor API (keeps float64 and a ``classification`` attribute)."""

    def __init__(self, path: str, nonfinite: str):
        super().__init__(path, nonfinite)
        xyz, cls, rgb = self._read()
        finite = np.isfinite(xyz).all(axis=1)
        bounds = None
        if finite.any():
            f = xyz[finite]
            bounds = (float(f[:, 0].min()), float(f[:, 1].min()), float(f[:, 0].max()), float(f[:, 1].max()))
        self._xyz, self._cls, self._rgb = xyz, cls, rgb
        self.info = SourceInfo(path, os.path.splitext(path)[1].lower()[1:].upper(), int(xyz.shape[0]), bounds, None)

    def _read(self) -> tuple[np.ndarray, np.ndarray | None, np.ndarray | None]:
        from arcpro_geo.o3d import open3d

        o3d = open3d()

        pcd = o3d.t.io.read_point_cloud(self.path)
        if "positions" not in pcd.point:
            # open3d does not raise: it logs a warning and returns an empty cloud
            raise PointFileError(f"{self.path}: open3d could not read any points (corrupt or not a point "
                                 "cloud file)", self.path)
        xyz = pcd.point.positions.numpy().astype(np.float64)
        cls = None
        for key in ("classification", "scalar_Classification", "class"):
            if key in pcd.point:
                cls = pcd.point[key].numpy().reshape(-1).astype(np.uint8)
                break
        rgb = pcd.point.colors.numpy().reshape(-1, 3) if "colors" in pcd.point else None
        return xyz, cls, rgb

    def iter_chunks(self, chunk_size: int, crs: str | None) -> Iterator[PointChunk]:
        n = self._xyz.shape[0]
        for start in range(0, n, chunk_size):
            block = self._xyz[start:start + chunk_size]
            cls = self._cls[start:start + chunk_size] if self._cls is not None else None
            rgb = self._rgb[start:start + chunk_size] if self._rgb is not None else None
            yield self._make_chunk((block[:, 0], block[:, 1], block[:, 2]), start, crs, classification=cls, rgb=rgb)

    def read_ranges(self, ranges: list[tuple[int, int]], chunk_size: int, crs: str | None) -> Iterator[PointChunk]:
        for lo, hi in ranges:
            for start in range(lo, hi, chunk_size):
                end = min(start + chunk_size, hi)
                block = self._xyz[start:end]
                cls = self._cls[start:end] if self._cls is not None else None
                rgb = self._rgb[start:end] if self._rgb is not None else None
                yield self._make_chunk((block[:, 0], block[:, 1], block[:, 2]), start, crs, classification=cls,
                                       rgb=rgb)


class TextXyzSource(PointSource):
    """Plain-text ``x y z [class]`` (whitespace or comma separated, '#' comments), streamed.

    A fourth column, if every row has one, is read as the LAS classification. The bounds come
    from one streaming scan at open time, so the overlap check can run before any work.
    """

    def __init__(self, path: str, nonfinite: str):
        super().__init__(path, nonfinite)
        count, bounds, ncols = 0, None, None
        mins, maxs = np.full(2, np.inf), np.full(2, -np.inf)
        for block, _ in self._blocks(200_000):
            ncols = block.shape[1] if ncols is None else ncols
            count += block.shape[0]
            ok = np.isfinite(block[:, :3]).all(axis=1)
            if ok.any():
                mins = np.minimum(mins, block[ok, :2].min(axis=0))
                maxs = np.maximum(maxs, block[ok, :2].max(axis=0))
        if np.isfinite(mins).all():
            bounds = (float(mins[0]), float(mins[1]), float(maxs[0]), float(maxs[1]))
        self._has_class = bool(ncols and ncols >= 4)
        self.info = SourceInfo(path, "XYZ", count, bounds, None)

    def _blocks(self, rows: int) -> Iterator[tuple[np.ndarray, int]]:
        delimiter, offset, lineno = None, 0, 0
        try:
            with open(self.path, "r", encoding="utf-8", errors="strict") as fh:
                data = (ln for ln in fh if ln.strip() and not ln.lstrip().startswith(("#", "//")))
                while True:
                    lines = list(itertools.islice(data, rows))
                    if not lines:
                        return
                    if delimiter is None:
                        delimiter = "," if "," in lines[0] else None
                        if not _is_numeric_row(lines[0], delimiter):  # a header line such as "x y z"
                            lines = lines[1:]
                    lineno += len(lines)
                    if not lines:
                        continue
                    block = np.loadtxt(lines, delimiter=delimiter, ndmin=2, dtype=np.float64)
                    if block.shape[1] < 3:
                        raise ValueError(f"needs at least 3 columns (x y z), found {block.shape[1]}")
                    yield block, offset
                    offset += block.shape[0]
        except (ValueError, UnicodeDecodeError) as e:
            raise PointFileError(f"{self.path}: not a readable XYZ text file near data row {offset + 1}-"
                                 f"{lineno}: {e}", self.path) from None

    def iter_chunks(self, chunk_size: int, crs: str | None) -> Iterator[PointChunk]:
        for block, offset in self._blocks(chunk_size):
            cls = block[:, 3].astype(np.uint8) if self._has_class and block.shape[1] >= 4 else None
            yield self._make_chunk((block[:, 0], block[:, 1], block[:, 2]), offset, crs, classification=cls)


def _is_numeric_row(line: str, delimiter: str | None) -> bool:
    try:
        [float(v) for v in line.split(delimiter)]
        return True
    except ValueError:
        return False


def resolve_points_crs(sources: list[PointSource], override: str | None) -> pyproj.CRS | None:
    """The run's CRS, and every source told how to hand its points out in it.

    ``override`` (--points-crs) declares the CRS of every file (a file's own record is overridden,
    with a warning). Otherwise each file keeps its own CRS; files in different CRSs are
    reprojected to the first file's (x/y; z stays on its vertical datum, converted to metres),
    with a warning per file. A mix of files with and without a CRS is an error (the ones without
    cannot be placed). Geographic CRSs (degrees) and CRSs whose horizontal unit is not the metre
    are refused, naming the file. A vertical unit other than the metre (a compound CRS with a
    height in feet) is converted, and the run's CRS is then the horizontal one (its heights are
    metres).
    """
    from .crs import parse_crs, same_crs, vertical_unit
    from .errors import CRSMismatchError

    if override is not None:
        crs = parse_crs(override, option="points_crs")
        if horizontal(crs).is_geographic:
            raise TilingConfigError(f"tiling: option points_crs (--points-crs): {override} is a geographic CRS "
                                    f"({crs.name}, degrees); the points must be in a projected CRS in metres, e.g. "
                                    f"the footprints' or a UTM zone: reproject them first (pdal translate with "
                                    "filters.reprojection)")
        _check_metric(crs, f"tiling: option points_crs (--points-crs): {override}", TilingConfigError)
        for s in sources:
            if s.info.crs is not None and not same_crs(s.info.crs, crs):
                log.warning("%s: file CRS %s overridden by points_crs=%s", s.path, crs_name(s.info.crs), override)
        run = _run_crs(crs)
        for s in sources:
            s.set_target(crs, run)
        return run
    with_crs = [s for s in sources if s.info.crs is not None]
    if not with_crs:
        return None
    for s in with_crs:
        if horizontal(s.info.crs).is_geographic:
            raise GeographicCRSError(f"{s.path}: the points are in a geographic CRS ({crs_name(s.info.crs)}, "
                                     f"{s.info.crs.name}: degrees, not metres); reproject the file to a projected "
                                     "CRS in metres first (pdal translate with filters.reprojection), e.g. the "
                                     "footprints' CRS or a UTM zone", s.path)
        _check_metric(s.info.crs, f"{s.path}: the points' CRS {crs_name(s.info.crs)}", CRSUnitError, s.path)
    first = with_crs[0]
    without = [s for s in sources if s.info.crs is None]
    if without:
        raise CRSMismatchError(f"{without[0].path} has no CRS record while {first.path} is "
                               f"{crs_name(first.info.crs)}; pass --points-crs {crs_name(first.info.crs)} "
                               "if all files share it", without[0].path)
    run = _run_crs(first.info.crs)
    for s in sources:
        s.set_target(s.info.crs, run)
    return run


def _run_crs(crs: pyproj.CRS) -> pyproj.CRS:
    """The CRS the run's coordinates are in: ``crs``, or its horizontal part where its heights are
    converted to metres from another unit."""
    from .crs import vertical_unit

    return horizontal(crs) if vertical_unit(crs)[1] != 1.0 else crs


def _check_metric(crs: pyproj.CRS, what: str, error, path: str | None = None) -> None:
    from .crs import horizontal_unit

    unit, factor = horizontal_unit(crs)
    if factor != 1.0:
        msg = (f"{what} has x/y in {unit}, not metres: heights, contours and tolerances are metres, so "
               "reproject the points to a metric CRS first (pdal translate with filters.reprojection)")
        raise error(msg, path) if path is not None else error(msg)
