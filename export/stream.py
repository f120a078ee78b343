"""Records as a stream: what lets the writers hold one building at a time.

Writers take ``records`` as a list or any iterable in footprint order. Formats whose file starts
with something global (CityJSON's ``transform`` and extent, the USD stage's origin, an OBJ/GLB
origin, a GML envelope) get it from a :class:`CitySummary`, one cheap pass over the records
before the writing pass. A one-shot iterator (a generator) cannot be read twice, so it is first
spooled to a temporary file (:class:`RecordSpool`: the records pickled one after the other) while
its summary is taken; a list, or an object whose every ``iter()`` starts over (a run
directory's :class:`~.run_dir.RunRecords`), is read again as it is.
"""
from __future__ import annotations

import os
import pickle
import tempfile
from dataclasses import dataclass, field
from typing import Iterable, Iterator

import numpy as np

from .records import BuildingRecord


def building_origin(record: BuildingRecord) -> np.ndarray:
    """The building's local origin (USD): the floor (whole CRS units) of its minimum corner; for a
    building without geometry, the floor of its footprint's minimum corner at its ground height."""
    if record.has_geometry:
        return np.floor(record.model.vertices.min(0))
    if record.footprint is not None:
        x0, y0 = record.footprint.bounds[:2]
        gz = record.program.ground_z if record.program is not None else 0.0
        return np.floor([x0, y0, gz])
    return np.zeros(3)


@dataclass
class CitySummary:
    """What the writers need to know about the whole city before writing its first building.

    ``boxes`` holds the vertex bounding box (min x, y, z, max x, y, z) of every modelled building,
    in record order, ``box_index`` the record index of each."""

    n: int = 0
    n_modelled: int = 0
    ids: set = field(default_factory=set)
    duplicate: str | None = None
    multipart: list = field(default_factory=list)  # ids of buildings with several disjoint parts
    v_lo: np.ndarray | None = None
    v_hi: np.ndarray | None = None
    f_lo: np.ndarray | None = None  # footprints' bounds (x, y)
    f_hi: np.ndarray | None = None
    usd_origin: np.ndarray | None = None
    any_tile: bool = False
    last_modelled_in_tile: dict = field(default_factory=dict)  # tile (or None) -> last record index
    boxes: list = field(default_factory=list)
    box_index: list = field(default_factory=list)
    geom_types: set = field(default_factory=set)

    def add(self, r: BuildingRecord) -> None:
        from .cityjson import _components

        k = self.n
        self.n += 1
        if r.id in self.ids and self.duplicate is None:
            self.duplicate = r.id
        self.ids.add(r.id)
        o = building_origin(r)
        self.usd_origin = o if self.usd_origin is None else np.minimum(self.usd_origin, o)
        self.any_tile = self.any_tile or bool(r.tile)
        if r.footprint is not None:
            b = np.asarray(r.footprint.bounds, dtype=np.float64)
            self.f_lo = b[:2] if self.f_lo is None else np.minimum(self.f_lo, b[:2])
            self.f_hi = b[2:] if self.f_hi is None else np.maximum(self.f_hi, b[2:])
        if r.has_geometry:
            v = r.model.vertices
            lo, hi = v.min(0), v.max(0)
            self.v_lo = lo if self.v_lo is None else np.minimum(self.v_lo, lo)
            self.v_hi = hi if self.v_hi is None else np.maximum(self.v_hi, hi)
            self.n_modelled += 1
            self.last_modelled_in_tile[r.tile] = k
            self.boxes.append(np.concatenate([lo, hi]))
            self.box_index.append(k)
            if len(_components(r.model)) > 1:
                self.multipart.append(r.id)

    def bounds(self) -> tuple[np.ndarray, np.ndarray]:
        """The vertices' extent; without any, the footprints' at z = 0; else zeros (as
        ``cityjson._bounds``)."""
        if self.v_lo is not None:
            return self.v_lo, self.v_hi
        if self.f_lo is not None:
            return np.array([self.f_lo[0], self.f_lo[1], 0.0]), np.array([self.f_hi[0], self.f_hi[1], 0.0])
        return np.zeros(3), np.zeros(3)

    def check_unique(self) -> None:
        """The checks of ``cityjson._check_unique``: ids unique, no part id taken by a building."""
        from .cityjson import part_id

        if self.duplicate is not None:
            raise ValueError(f"duplicate building id {self.duplicate!r}: ids must be unique in a city file")
        for bid in self.multipart:
            if part_id(bid, 1) in self.ids:
                raise ValueError(f"building id {part_id(bid, 1)!r} clashes with a part of building {bid!r}")


class RecordSpool:
    """Records written once to a temporary file (pickled one after the other) and read back as
    often as wanted, one at a time. The file is the spool's own, deleted by :meth:`close`."""

    def __init__(self, records: Iterable[BuildingRecord], summary: CitySummary | None = None, dir=None):
        fd, self.path = tempfile.mkstemp(prefix=".records-", suffix=".spool", dir=dir)
        self.n = 0
        with os.fdopen(fd, "wb") as f:
            for r in records:
                if summary is not None:
                    summary.add(r)
                r.program_attributes()  # computed once here, spooled with the record for every writer
                pickle.dump(r, f, protocol=pickle.HIGHEST_PROTOCOL)  # one pickle per record: no shared memo
                self.n += 1

    def __iter__(self) -> Iterator[BuildingRecord]:
        with open(self.path, "rb") as f:
            for _ in range(self.n):
                yield pickle.load(f)

    def __len__(self) -> int:
        return self.n

    def close(self) -> None:
        if os.path.exists(self.path):
            os.unlink(self.path)

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()


def is_one_shot(records) -> bool:
    """Whether ``records`` is an iterator (``iter()`` returns it: it can be read only once)."""
    return iter(records) is records


def summarise(records: Iterable[BuildingRecord]) -> CitySummary:
    s = CitySummary()
    for r in records:
        s.add(r)
    return s


def prepared(records, summary: CitySummary | None = None, dir=None):
    """``(records, summary, spool)``: records that can be read again and their summary, and the
    spool to close (or None). A list or tuple is used as it is; any other iterable (a generator,
    a run directory's records, whose reading parses and may compile every program) is read once,
    into a :class:`RecordSpool`, unless a summary is given (the caller prepared it already)."""
    if isinstance(records, (list, tuple)) or (summary is not None and not is_one_shot(records)):
        return records, (summarise(records) if summary is None else summary), None
    fresh = CitySummary()
    spool = RecordSpool(records, fresh, dir=dir)
    return spool, (fresh if summary is None else summary), spool
