"""CityJSON 2.0 and CityJSONSeq writers: one ``Building`` per record, LOD 2.2 solids with semantic
surfaces, integer vertices under a ``transform``.

Why the details are as they are:

* vertices are quantised to millimetres (``scale`` 0.001) relative to the city's minimum corner,
  the same as 3DBAG, and shared between surfaces and buildings after quantisation, so the file is
  compact and topology is explicit (validators warn on duplicates);
* a building whose mesh has several connected parts (disjoint roots) is a ``Building`` with one
  ``BuildingPart`` child per part, each holding one ``Solid`` (a CityJSON 2.0 ``Building`` may not
  hold a ``MultiSolid``, and a ``CompositeSolid`` of disjoint solids is not one); the attributes
  and the program stay on the ``Building``, each part records its index (``part``);
* one semantic object per (surface kind, layer), carrying the layer name, so a viewer can pick a
  layer's roof;
* buildings without a model (skipped, failed) are kept with their verdict and reason and an empty
  geometry list, so the file accounts for every footprint.
"""
from __future__ import annotations

import json
import os
import tempfile
from pathlib import Path

import numpy as np

from arcpro_geo.compiler.surfacecheck import _NEIGHBOURS, SNAP_UNITS, VertexPool  # noqa: F401  (the writers' rounding)
from arcpro_geo.compiler.surfacecheck import city_ring as _ring
from arcpro_geo.compiler.types import CITY_SURFACE, BuildingModel
from arcpro_geo.dsl import program_to_json

from .records import BuildingRecord, CityMeta, crs_url, record_attributes
from .stream import CitySummary, prepared

CITYJSON_VERSION = "2.0"
SCALE = 0.001


def city_transform(records: list[BuildingRecord]) -> dict:
    """``transform`` for ``records``: millimetre scale, translate = the minimum corner (x, y, z)."""
    lo = _bounds(records)[0]
    return {"scale": [SCALE, SCALE, SCALE], "translate": [float(v) for v in lo]}


def _bounds(records: list[BuildingRecord]) -> tuple[np.ndarray, np.ndarray]:
    pts = [r.model.vertices for r in records if r.has_geometry]
    if pts:
        allp = np.concatenate(pts)
        return allp.min(0), allp.max(0)
    feet = [r.footprint.bounds for r in records if r.footprint is not None]
    if feet:
        b = np.array(feet)
        return np.array([b[:, 0].min(), b[:, 1].min(), 0.0]), np.array([b[:, 2].max(), b[:, 3].max(), 0.0])
    return np.zeros(3), np.zeros(3)


def _components(model: BuildingModel) -> list[list[int]]:
    """Surface indices grouped by connected part (surfaces sharing a vertex are connected)."""
    parent = list(range(len(model.vertices)))

    def find(a):
        while parent[a] != a:
            parent[a] = parent[parent[a]]
            a = parent[a]
        return a

    for s in model.surfaces:
        ring = list(s.exterior) + [v for h in s.holes for v in h]
        for v in ring[1:]:
            ra, rb = find(ring[0]), find(v)
            if ra != rb:
                parent[rb] = ra
    groups: dict[int, list[int]] = {}
    for si, s in enumerate(model.surfaces):
        groups.setdefault(find(s.exterior[0]), []).append(si)
    return list(groups.values())


def _solid(model: BuildingModel, comp: list[int], q: np.ndarray, pool: VertexPool) -> dict:
    """The LOD2 ``Solid`` of the surfaces ``comp`` of ``model``, with its semantics."""
    sem_index: dict[tuple[int, int], int] = {}
    sem_surfaces: list[dict] = []
    names = [l.name for l in model.program.layers]
    shell, values = [], []
    for si in comp:
        s = model.surfaces[si]
        ext = _ring(s.exterior, q, pool)
        if ext is None:
            continue
        holes = [r for r in (_ring(h, q, pool) for h in s.holes) if r is not None]
        shell.append([ext, *holes])
        slope = None if s.slope is None else round(s.slope, 2)
        azimuth = None if s.azimuth is None else round(s.azimuth, 2) % 360.0
        key = (s.kind, s.layer, slope, azimuth)
        if key not in sem_index:
            sem_index[key] = len(sem_surfaces)
            sem = {"type": CITY_SURFACE[s.kind], "layer": names[s.layer]}
            if slope is not None:  # roof faces: slope (degrees), downhill azimuth (from north)
                sem["slope"] = slope
            if azimuth is not None:
                sem["azimuth"] = azimuth
            sem_surfaces.append(sem)
        values.append(sem_index[key])
    return {"type": "Solid", "lod": model.lod, "boundaries": [shell],
            "semantics": {"surfaces": sem_surfaces, "values": [values]}}


def model_geometry(model: BuildingModel, pool: VertexPool) -> list[dict]:
    """One LOD2 ``Solid`` per connected part of ``model`` (one for most buildings)."""
    q = pool.quantise(model.vertices)
    return [_solid(model, comp, q, pool) for comp in _components(model)]


def part_id(building_id: str, k: int) -> str:
    """The id of part ``k`` (from 1) of a building with several parts."""
    return f"{building_id}-part{k}"


def _extent(model: BuildingModel, comp: list[int] | None = None) -> list[float]:
    if comp is None:
        v = model.vertices
    else:
        idx = sorted({k for si in comp for r in (model.surfaces[si].exterior, *model.surfaces[si].holes) for k in r})
        v = model.vertices[idx]
    return [float(x) for x in (*v.min(0), *v.max(0))]


def city_objects(record: BuildingRecord, pool: VertexPool) -> dict[str, dict]:
    """The ``Building`` city object of ``record`` (attributes always, geometry when modelled) and,
    for a building of several disjoint parts, its ``BuildingPart`` children (one Solid each)."""
    attrs = record_attributes(record)
    if record.program is not None:
        attrs["program_json"] = program_to_json(record.program)
    obj: dict = {"type": "Building", "attributes": attrs, "geometry": []}
    out = {record.id: obj}
    if not record.has_geometry:
        return out
    m = record.model
    q = pool.quantise(m.vertices)
    comps = _components(m)
    solids = [_solid(m, comp, q, pool) for comp in comps]
    obj["geographicalExtent"] = _extent(m)
    if len(solids) == 1:
        obj["geometry"] = solids
        return out
    obj["children"] = []
    for k, (solid, comp) in enumerate(zip(solids, comps), start=1):
        pid = part_id(record.id, k)
        obj["children"].append(pid)
        out[pid] = {"type": "BuildingPart", "parents": [record.id], "attributes": {"part": k},
                    "geographicalExtent": _extent(m, comp), "geometry": [solid]}
    return out


def _metadata(records: list[BuildingRecord], meta: CityMeta, bounds=None) -> dict:
    lo, hi = _bounds(records) if bounds is None else bounds
    md: dict = {"title": meta.title, "geographicalExtent": [float(v) for v in (*lo, *hi)]}
    url = crs_url(meta.crs)
    if url:
        md["referenceSystem"] = url
    return md


def build_cityjson(records: list[BuildingRecord], meta: CityMeta) -> dict:
    """The whole CityJSON document (a dict ready for ``json.dump``)."""
    _check_unique(records)
    transform = city_transform(records)
    pool = VertexPool(transform)
    objects = {}
    for r in records:
        objects.update(city_objects(r, pool))
    return {
        "type": "CityJSON", "version": CITYJSON_VERSION, "transform": transform,
        "metadata": _metadata(records, meta), "CityObjects": objects, "vertices": pool.vertices,
    }


def _check_unique(records: list[BuildingRecord]) -> None:
    seen: set[str] = set()
    for r in records:
        if r.id in seen:
            raise ValueError(f"duplicate building id {r.id!r}: ids must be unique in a city file")
        seen.add(r.id)
    for r in records:
        if r.has_geometry and len(_components(r.model)) > 1 and part_id(r.id, 1) in seen:
            raise ValueError(f"building id {part_id(r.id, 1)!r} clashes with a part of building {r.id!r}")


def _write_atomic(path: Path, text_chunks) -> Path:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + ".part")
    with open(tmp, "w", encoding="utf-8") as f:
        for chunk in text_chunks:
            f.write(chunk)
    tmp.replace(path)
    return path


class _EvictingPool(VertexPool):
    """The city's ``VertexPool``, kept small: a building's points are looked up only among those
    of earlier buildings whose boxes come within a few millimetres of its own (no other point can
    be within ``SNAP_UNITS`` of one of its vertices), so each building's entries are dropped once
    the last building near it has been written; the vertices written go to ``sink`` as they are
    kept. Gives the vertex indices of the whole-city pool exactly."""

    MARGIN_UNITS = 3  # > the 2 units (snap + rounding) by which two merged points can differ

    def __init__(self, transform: dict, summary: CitySummary, sink):
        super().__init__(transform)
        self._sink = sink
        self.n_vertices = 0
        self._owned: dict[int, list] = {}  # record index -> its keys in _index and _kept
        self._owner: int | None = None
        self._expire: dict[int, list[int]] = {}  # record index k -> buildings to drop after k
        self._last = _last_neighbours(summary, self.MARGIN_UNITS * float(self.scale.max()))
        for i, last in self._last.items():
            self._expire.setdefault(last, []).append(i)

    def begin(self, k: int) -> None:
        self._owner = k
        self._owned[k] = []

    def end(self, k: int) -> None:
        for i in self._expire.pop(k, ()):
            for key, kept in self._owned.pop(i, ()):
                if kept:
                    self._kept.pop(key, None)
                else:
                    self._index.pop(key, None)
        if k not in self._last:
            self._owned.pop(k, None)

    def add(self, q: tuple[int, int, int]) -> int:
        i = self._index.get(q)
        if i is None:
            x, y, z = q
            i = next((j for j in (self._kept.get((x + a, y + b, z + c)) for a, b, c in _NEIGHBOURS)
                      if j is not None), None)
            owned = self._owned.get(self._owner)
            if i is None:
                i = self._kept[q] = self.n_vertices
                self.n_vertices += 1
                self._sink(q)
                if owned is not None:
                    owned.append((q, True))
            self._index[q] = i
            if owned is not None:
                owned.append((q, False))
        return i


def _last_neighbours(summary: CitySummary, margin: float) -> dict[int, int]:
    """Record index of every modelled building -> the index of the last modelled building whose
    box, grown by ``margin``, meets its own (itself at least)."""
    if not summary.boxes:
        return {}
    import shapely

    b = np.asarray(summary.boxes)
    idx = np.asarray(summary.box_index)
    boxes = shapely.box(b[:, 0] - margin, b[:, 1] - margin, b[:, 3] + margin, b[:, 4] + margin)
    tree = shapely.STRtree(boxes)
    a, c = tree.query(boxes, predicate="intersects")
    zok = (b[a, 2] - margin <= b[c, 5] + margin) & (b[c, 2] - margin <= b[a, 5] + margin)
    last = idx.copy()
    np.maximum.at(last, a[zok], idx[c[zok]])
    return {int(i): int(j) for i, j in zip(idx, last)}


def _dumps(obj) -> str:
    return json.dumps(obj, separators=(",", ":"), ensure_ascii=False)


def cityjson_chunks(records, meta: CityMeta, summary: CitySummary | None = None, tmp_dir=None):
    """The text of the CityJSON document of ``records``, written as the records come: the header
    (from the summary), one city object at a time, then the vertices (spooled to a temporary file
    as they are made). Equal to ``json.dumps(build_cityjson(records, meta))`` with the writer's
    separators."""
    records, summary, spool = prepared(records, summary, tmp_dir)
    try:
        summary.check_unique()
        lo = summary.bounds()[0]
        transform = {"scale": [SCALE, SCALE, SCALE], "translate": [float(v) for v in lo]}
        fd, vpath = tempfile.mkstemp(prefix=".vertices-", suffix=".json", dir=tmp_dir)
        with os.fdopen(fd, "w+", encoding="utf-8") as vf:
            first = [True]

            def sink(q):
                vf.write(("[" if first[0] else ",[") + f"{q[0]},{q[1]},{q[2]}]")
                first[0] = False

            pool = _EvictingPool(transform, summary, sink)
            head = {"type": "CityJSON", "version": CITYJSON_VERSION, "transform": transform,
                    "metadata": _metadata([], meta, summary.bounds())}
            yield _dumps(head)[:-1] + ',"CityObjects":{'
            sep = ""
            for k, r in enumerate(records):
                pool.begin(k)
                for oid, obj in city_objects(r, pool).items():
                    yield sep + _dumps(oid) + ":" + _dumps(obj)
                    sep = ","
                pool.end(k)
            yield '},"vertices":['
            vf.seek(0)
            while chunk := vf.read(1 << 20):
                yield chunk
            yield "]}"
        os.unlink(vpath)
    finally:
        if spool is not None:
            spool.close()


def write_cityjson(records: list[BuildingRecord], meta: CityMeta, path, *, summary: CitySummary | None = None) -> Path:
    """Write ``path`` (conventionally ``*.city.json``), one building at a time (``records``: a
    list or any iterable in footprint order; ``summary``: their :class:`~.stream.CitySummary`,
    when the caller has it)."""
    path = Path(path)
    return _write_atomic(path, cityjson_chunks(records, meta, summary, tmp_dir=path.parent))


def cityjsonseq_lines(records: list[BuildingRecord], meta: CityMeta, summary: CitySummary | None = None,
                      tmp_dir=None):
    """The CityJSONSeq stream: the header object, then one ``CityJSONFeature`` per building with
    its own vertex list (same transform as the header); one building in memory at a time."""
    records, summary, spool = prepared(records, summary, tmp_dir)
    try:
        summary.check_unique()
        transform = {"scale": [SCALE, SCALE, SCALE], "translate": [float(v) for v in summary.bounds()[0]]}
        header = {"type": "CityJSON", "version": CITYJSON_VERSION, "transform": transform,
                  "metadata": _metadata([], meta, summary.bounds()), "CityObjects": {}, "vertices": []}
        yield json.dumps(header, separators=(",", ":"), ensure_ascii=False) + "\n"
        for r in records:
            pool = VertexPool(transform)
            feature = {"type": "CityJSONFeature", "id": r.id, "CityObjects": city_objects(r, pool),
                       "vertices": pool.vertices}
            yield json.dumps(feature, separators=(",", ":"), ensure_ascii=False) + "\n"
    finally:
        if spool is not None:
            spool.close()


def write_cityjsonseq(records: list[BuildingRecord], meta: CityMeta, path, *,
                      summary: CitySummary | None = None) -> Path:
    """Write ``path`` (conventionally ``*.city.jsonl``), one building at a time."""
    path = Path(path)
    return _write_atomic(path, cityjsonseq_lines(records, meta, summary, tmp_dir=path.parent))
