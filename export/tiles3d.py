"""3D Tiles 1.1 tileset of a city: ``3dtiles/tileset.json`` and one GLB per content tile
(``3dtiles/tiles/<name>.glb``, buildings as ``EXT_mesh_features`` features with their program
attributes in ``EXT_structural_metadata``, see :mod:`.tiles_glb`).

* Placement: every vertex is reprojected from the run's CRS to ECEF by pyproj and written in an
  east-north-up frame at the city origin (the centre of its extent, at its lowest point); that
  frame is the root tile's ``transform`` (:mod:`.ecef`).
* Content tiles follow the run's tiles (the records' ``tile``), a tile of more than
  :data:`MAX_BUILDINGS` buildings split in halves along its longer side; records without a tile
  are grouped the same way.
* Hierarchy: content tiles are leaves (``geometricError`` 0); above them a k-d tree of at most
  :data:`FANOUT` children per node, ``refine: ADD``, without content, each node's
  ``geometricError`` the diagonal of its box (what is missing when it is drawn without its
  children), the tileset's the root's. Bounding volumes are boxes in the root frame.
* Buildings without geometry (skipped, failed without fallback) cannot be drawn and are not in
  the tileset; ``tileset.json`` counts them in ``asset.extras``.
"""
from __future__ import annotations

import json
import logging
import os
import re
import shutil
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from .ecef import EcefPlacement
from .records import BuildingRecord, CityMeta, record_attributes
from .tiles_glb import building_glb, property_type

log = logging.getLogger(__name__)

MAX_BUILDINGS = 256
FANOUT = 4


@dataclass
class _Node:
    lo: np.ndarray
    hi: np.ndarray
    name: str | None = None  # content tiles only
    items: list = field(default_factory=list)  # (record index, local vertices) of a content tile
    children: list = field(default_factory=list)

    @property
    def diagonal(self) -> float:
        return float(np.linalg.norm(self.hi - self.lo))

    def box(self) -> list[float]:
        c = (self.lo + self.hi) / 2
        h = np.maximum((self.hi - self.lo) / 2, 0.01)
        return [float(v) for v in (*c, h[0], 0, 0, 0, h[1], 0, 0, 0, h[2])]


def _split(items: list, key) -> list[list]:
    """Halve ``items`` along the longer horizontal axis of their centres until each holds at most
    :data:`MAX_BUILDINGS`."""
    if len(items) <= MAX_BUILDINGS:
        return [items]
    centres = np.array([key(i) for i in items])
    axis = int(np.argmax(np.ptp(centres, axis=0)))
    order = np.argsort(centres[:, axis], kind="stable")
    half = len(items) // 2
    return _split([items[i] for i in order[:half]], key) + _split([items[i] for i in order[half:]], key)


def _tree(nodes: list[_Node]) -> _Node:
    """A k-d tree over content tiles: nodes of at most :data:`FANOUT` children."""
    if len(nodes) == 1 and nodes[0].name is None:
        return nodes[0]
    if len(nodes) <= FANOUT:
        return _Node(np.min([n.lo for n in nodes], 0), np.max([n.hi for n in nodes], 0), children=nodes)
    centres = np.array([(n.lo + n.hi)[:2] / 2 for n in nodes])
    axis = int(np.argmax(np.ptp(centres, axis=0)))
    order = np.argsort(centres[:, axis], kind="stable")
    parts = [part for part in np.array_split(order, FANOUT) if len(part)]
    return _tree([nodes[part[0]] if len(part) == 1 else _tree([nodes[i] for i in part]) for part in parts])


def _file_name(tile: str | None, taken: set[str]) -> str:
    base = re.sub(r"[^A-Za-z0-9._-]", "_", tile or "city").strip(".") or "tile"
    name, k = base, 2
    while name in taken:
        name, k = f"{base}_{k}", k + 1
    taken.add(name)
    return name


def _columns(rows: list[dict]) -> dict[str, str]:
    names = ["id"] + sorted({k for r in rows for k in r} - {"id"})
    return {n: property_type([r[n] for r in rows if r.get(n) is not None]) for n in names}


def city_origin_crs(records: list[BuildingRecord]) -> np.ndarray:
    """The tileset origin in CRS units: the centre of the modelled buildings' extent, at their
    lowest point."""
    lo = np.min([r.model.vertices.min(0) for r in records if r.has_geometry], axis=0)
    hi = np.max([r.model.vertices.max(0) for r in records if r.has_geometry], axis=0)
    return np.array([(lo[0] + hi[0]) / 2, (lo[1] + hi[1]) / 2, lo[2]])


def tileset_dict(root: _Node, placement: EcefPlacement | None, extras: dict) -> dict:
    def tile(node: _Node) -> dict:
        d = {"boundingVolume": {"box": node.box()}, "geometricError": 0.0 if node.name else node.diagonal}
        if node.name:
            d["content"] = {"uri": f"tiles/{node.name}.glb"}
        else:
            d["refine"] = "ADD"
            if node.children:
                d["children"] = [tile(c) for c in node.children]
        return d

    top = tile(root)
    if placement is not None:  # after the bounding volume, before the children
        top = {"boundingVolume": top.pop("boundingVolume"), "transform": placement.matrix(), **top}
    return {"asset": {"version": "1.1", "generator": "arcpro-geo", "extras": extras},
            "geometricError": max(root.diagonal, 1.0), "root": top}


def write_3dtiles(records: list[BuildingRecord], meta: CityMeta, path) -> Path:
    """Write ``tileset.json`` at ``path`` (normally ``<out>/3dtiles/tileset.json``) and its GLBs in
    ``tiles/`` beside it; returns ``path``. Raises :class:`~.ecef.PlacementError` when the city has
    no usable CRS."""
    path = Path(path)
    modelled = [r for r in records if r.has_geometry]
    extras = {"arcpro_crs": meta.crs, "model_id": meta.model_id,  # not the title: the folder's name
              "buildings": len(modelled), "buildings_without_geometry": len(records) - len(modelled)}
    extras = {k: v for k, v in extras.items() if v is not None}
    placement = None
    if modelled:
        placement = EcefPlacement.at(meta.crs, city_origin_crs(modelled))
        extras.update(arcpro_origin=[float(v) for v in placement.origin_crs], projection=placement.operation)
        if placement.vertical_note:
            extras["height_note"] = placement.vertical_note
            log.warning("3D Tiles: %s", placement.vertical_note)
    tmp = path.parent.with_name(path.parent.name + ".part")
    shutil.rmtree(tmp, ignore_errors=True)
    (tmp / "tiles").mkdir(parents=True)

    rows = []
    for r in modelled:
        row = {"id": r.id}
        row.update(record_attributes(r))
        rows.append(row)
    columns = _columns(rows) if rows else {}
    local = [placement.to_local(r.model.vertices) for r in modelled] if modelled else []
    groups: dict[str | None, list[int]] = {}
    for i, r in enumerate(modelled):
        groups.setdefault(r.tile, []).append(i)
    taken: set[str] = set()
    leaves = []
    for tile_id in sorted(groups, key=lambda t: (t is None, t or "")):
        for part in _split(groups[tile_id], key=lambda i: local[i].mean(0)[:2]):
            name = _file_name(tile_id, taken)
            verts = [local[i] for i in part]
            leaf = _Node(np.min([v.min(0) for v in verts], 0), np.max([v.max(0) for v in verts], 0), name=name)
            meshes = [(local[i], modelled[i].model.faces, modelled[i].model.face_kind) for i in part]
            data = building_glb(meshes, [rows[i] for i in part], columns, {"arcpro_tile": tile_id})
            (tmp / "tiles" / f"{name}.glb").write_bytes(data)
            leaves.append(leaf)
    root = _tree(leaves) if leaves else _Node(np.zeros(3), np.zeros(3))
    doc = tileset_dict(root, placement, extras)
    (tmp / path.name).write_text(json.dumps(doc, indent=1, allow_nan=False) + "\n", encoding="utf-8")
    if path.parent.exists():
        shutil.rmtree(path.parent)
    os.replace(tmp, path.parent)
    return path
