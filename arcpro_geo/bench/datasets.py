"""Evaluation datasets: real LOD2 reference buildings (CityJSON) and real single-building clouds.

The LOD2 files are references without matching point clouds; ``arcpro_geo.metrics.sampling``
turns each reference into the sparse input the paper evaluates on. A building is the union of its
own geometry and that of its ``BuildingPart`` children (Den Haag stores most buildings as parts),
triangulated per polygon (earcut in the polygon's plane, holes kept, no Steiner points) and
expressed in a local frame: ``world = local + origin_m``, with the origin at the centre of the
building's xy bounding box and z = 0 (heights stay in the file's vertical datum, NAP here).
"""
from __future__ import annotations

import json
import os
import re
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Iterator

import numpy as np

from arcpro_geo.compiler.types import GROUND, ROOF, WALL

OTHER = 3  # any semantic surface that is not ground, wall or roof, or none at all
SEMANTIC_KIND = {"GroundSurface": GROUND, "WallSurface": WALL, "RoofSurface": ROOF}
#: A roof surface is "flat" when its normal is within this many degrees of vertical.
FLAT_ROOF_TOL_DEG = 5.0

#: Named reference datasets, relative to the shared data folder.
REFERENCE_DATASETS = {
    "denhaag": "lod2/DenHaag_01.city.json",
    "rotterdam": "lod2/rotterdam_subset.json",
}
AHN_BUILDINGS = "buildings"


SHARED_DATA_ENV = "ARCPRO_SHARED_DATA"


class SharedDataMissing(FileNotFoundError):
    """The shared real-data folder is not where it was looked for (the message says where)."""


def _checkout_root() -> Path | None:
    """The repository this module runs from, when it is a source checkout (editable install);
    None for an installed copy (site-packages has no ``pyproject.toml`` of ours above it)."""
    root = Path(__file__).resolve().parents[2]
    toml = root / "pyproject.toml"
    if toml.is_file() and 'name = "arcpro-geo"' in toml.read_text(encoding="utf-8", errors="replace"):
        return root
    return None


def shared_data_candidates() -> list[Path]:
    """Where :func:`shared_data_root` looks, in order: ``$ARCPRO_SHARED_DATA`` alone when it is
    set; otherwise ``../shared/data`` relative to the current directory, then relative to the
    repository when running from a checkout."""
    env = os.environ.get(SHARED_DATA_ENV)
    if env:
        return [Path(env)]
    out = [Path.cwd().resolve().parent / "shared" / "data"]
    repo = _checkout_root()
    if repo is not None and (repo.parent / "shared" / "data") not in out:
        out.append(repo.parent / "shared" / "data")
    return out


def shared_data_root() -> Path:
    """The shared real-data folder (never copied into the repository), or
    :class:`SharedDataMissing` naming every place it was looked for."""
    tried = shared_data_candidates()
    for p in tried:
        if p.is_dir():
            return p
    where = " nor ".join(str(p) for p in tried)
    how = (f"{SHARED_DATA_ENV} points to a missing folder" if os.environ.get(SHARED_DATA_ENV)
           else f"set {SHARED_DATA_ENV} to the folder that holds lod2/, buildings/ and delft/")
    raise SharedDataMissing(f"shared data folder not found: neither {where} exists ({how})")


@dataclass(frozen=True, eq=False)
class ReferenceBuilding:
    """One LOD2 reference building as a triangle mesh in a local metric frame."""

    id: str
    vertices_m: np.ndarray  # (V, 3) float64, local frame
    faces: np.ndarray  # (F, 3) int64, orientation of the source rings
    face_kind: np.ndarray  # (F,) uint8 GROUND / WALL / ROOF / OTHER
    face_part: np.ndarray  # (F,) int32 index into part_ids
    part_ids: tuple[str, ...]
    part_flat: tuple[bool | None, ...]  # per part: all roofs flat; None for a part without roofs
    origin_m: tuple[float, float, float]
    crs: str | None = None
    attributes: dict[str, Any] = field(default_factory=dict)

    @property
    def has_roof(self) -> bool:
        return any(f is not None for f in self.part_flat)

    @property
    def is_flat(self) -> bool:
        """True when every roofed part has only flat roofs (what the DSL can represent exactly)."""
        return self.has_roof and all(f for f in self.part_flat if f is not None)

    @property
    def roof_class(self) -> str:
        """``"flat"``, ``"pitched"`` or ``"none"`` (no roof surface at all)."""
        return "none" if not self.has_roof else ("flat" if self.is_flat else "pitched")

    @property
    def ground_z(self) -> float:
        """Lowest ground-surface height (or lowest vertex when no ground surface is labelled)."""
        used = self.faces[self.face_kind == GROUND] if (self.face_kind == GROUND).any() else self.faces
        return float(self.vertices_m[np.unique(used), 2].min())

    def footprint(self):
        """The building's footprint as its ground surfaces give it: the union of the GROUND
        triangles projected on xy (a shapely Polygon or MultiPolygon), None without ground."""
        import shapely

        tri = self.vertices_m[self.faces[self.face_kind == GROUND]][:, :, :2]
        if not len(tri):
            return None
        fp = shapely.union_all(shapely.polygons(np.concatenate([tri, tri[:, :1]], axis=1)), grid_size=1e-6)
        return None if fp.is_empty or fp.area <= 0 else fp

    def area_by_kind_m2(self) -> dict[int, float]:
        tri = self.vertices_m[self.faces]
        area = 0.5 * np.linalg.norm(np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]), axis=1)
        return {k: float(area[self.face_kind == k].sum()) for k in (GROUND, WALL, ROOF, OTHER)}

    def to_trimesh(self):
        import trimesh

        return trimesh.Trimesh(self.vertices_m, self.faces, process=False)


@dataclass(frozen=True, eq=False)
class ReferenceDataset:
    name: str
    path: Path
    buildings: tuple[ReferenceBuilding, ...]
    skipped: tuple[tuple[str, str], ...]  # (building id, reason)
    crs: str | None

    def __len__(self) -> int:
        return len(self.buildings)

    def by_roof_class(self, roof_class: str) -> tuple[ReferenceBuilding, ...]:
        return tuple(b for b in self.buildings if b.roof_class == roof_class)


# ---------------------------------------------------------------- polygon triangulation


def _newell_normal(ring: np.ndarray) -> np.ndarray:
    nxt = np.roll(ring, -1, axis=0)
    n = np.array(
        [
            np.sum((ring[:, 1] - nxt[:, 1]) * (ring[:, 2] + nxt[:, 2])),
            np.sum((ring[:, 2] - nxt[:, 2]) * (ring[:, 0] + nxt[:, 0])),
            np.sum((ring[:, 0] - nxt[:, 0]) * (ring[:, 1] + nxt[:, 1])),
        ]
    )
    return n


def triangulate_polygon_3d(vertices: np.ndarray, rings: list[list[int]]) -> np.ndarray:
    """Triangles (T, 3) of global vertex indices for one planar polygon with holes, oriented like
    its exterior ring. Empty for a degenerate polygon."""
    import mapbox_earcut

    rings = [list(r) for r in rings if len(r) >= 3]
    if not rings:
        return np.zeros((0, 3), dtype=np.int64)
    idx = np.concatenate([np.asarray(r, dtype=np.int64) for r in rings])
    pts = vertices[idx]
    normal = _newell_normal(vertices[np.asarray(rings[0])])
    length = np.linalg.norm(normal)
    if length <= 1e-12:
        return np.zeros((0, 3), dtype=np.int64)
    normal = normal / length
    helper = np.array([1.0, 0.0, 0.0]) if abs(normal[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    u = np.cross(normal, helper)
    u /= np.linalg.norm(u)
    w = np.cross(normal, u)
    local = pts - pts.mean(axis=0)
    xy = np.column_stack([local @ u, local @ w])
    ends = np.cumsum([len(r) for r in rings]).astype(np.uint32)
    tri = np.asarray(mapbox_earcut.triangulate_float64(xy, ends), dtype=np.int64).reshape(-1, 3)
    if len(tri) == 0:
        return np.zeros((0, 3), dtype=np.int64)
    # keep the exterior ring's orientation (outward for valid CityJSON solids)
    t = pts[tri]
    tn = np.cross(t[:, 1] - t[:, 0], t[:, 2] - t[:, 0])
    flip = tn @ normal < 0
    tri[flip] = tri[flip][:, ::-1]
    return idx[tri]


# ---------------------------------------------------------------- CityJSON reading


def _surfaces_with_semantics(geom: dict) -> Iterator[tuple[list[list[int]], int | None]]:
    """Yield (rings, semantic surface index) for every surface of a CityJSON geometry."""
    gtype, bnd = geom["type"], geom["boundaries"]
    values = (geom.get("semantics") or {}).get("values")
    if gtype in ("MultiSurface", "CompositeSurface"):
        shells, vals = [bnd], [values]
    elif gtype == "Solid":
        shells, vals = bnd, values if values is not None else [None] * len(bnd)
    elif gtype in ("MultiSolid", "CompositeSolid"):
        shells = [sh for solid in bnd for sh in solid]
        vals = [v for sv in values for v in sv] if values is not None else [None] * len(shells)
    else:
        return
    for shell, shell_vals in zip(shells, vals):
        for k, rings in enumerate(shell):
            yield rings, (shell_vals[k] if shell_vals is not None else None)


def _lod_key(geom: dict) -> float:
    try:
        return float(str(geom.get("lod", 0)))
    except ValueError:
        return 0.0


def _best_geometry(obj: dict) -> dict | None:
    geoms = [g for g in obj.get("geometry", []) if g.get("type") in
             ("Solid", "MultiSolid", "CompositeSolid", "MultiSurface", "CompositeSurface")]
    return max(geoms, key=_lod_key) if geoms else None


def _decoded_vertices(doc: dict) -> np.ndarray:
    v = np.asarray(doc["vertices"], dtype=np.float64).reshape(-1, 3)
    tr = doc.get("transform")
    if tr:
        v = v * np.asarray(tr["scale"], dtype=np.float64) + np.asarray(tr["translate"], dtype=np.float64)
    return v


def _crs_of(doc: dict) -> str | None:
    meta = doc.get("metadata") or {}
    ref = meta.get("referenceSystem")
    if not ref:
        return None
    m = re.search(r"EPSG(?:/0/|::)(\d+)", str(ref))
    return f"EPSG:{m.group(1)}" if m else str(ref)


def _building_mesh(doc, verts, bid, flat_tol_deg):
    obj = doc["CityObjects"][bid]
    members = [(bid, obj)] + [(c, doc["CityObjects"][c]) for c in obj.get("children", [])
                              if c in doc["CityObjects"]]
    tris, kinds, parts, part_ids, part_flat = [], [], [], [], []
    cos_tol = np.cos(np.radians(flat_tol_deg))
    for oid, member in members:
        geom = _best_geometry(member)
        if geom is None:
            continue
        sem = (geom.get("semantics") or {}).get("surfaces", [])
        start = len(tris)
        for rings, si in _surfaces_with_semantics(geom):
            t = triangulate_polygon_3d(verts, rings)
            kind = SEMANTIC_KIND.get(sem[si]["type"], OTHER) if si is not None and si < len(sem) else OTHER
            tris.extend(t)
            kinds.extend([kind] * len(t))
        if len(tris) == start:
            continue
        pi = len(part_ids)
        parts.extend([pi] * (len(tris) - start))
        part_ids.append(oid)
        roof = np.asarray(tris[start:])[np.asarray(kinds[start:]) == ROOF]
        if len(roof) == 0:
            part_flat.append(None)
        else:
            t = verts[roof]
            n = np.cross(t[:, 1] - t[:, 0], t[:, 2] - t[:, 0])
            nz = np.abs(n[:, 2]) / np.maximum(np.linalg.norm(n, axis=1), 1e-300)
            part_flat.append(bool((nz >= cos_tol).all()))
    if not tris:
        return None
    return np.asarray(tris, dtype=np.int64), np.asarray(kinds, np.uint8), np.asarray(parts, np.int32), part_ids, part_flat


def read_reference_buildings(path: str | Path, name: str | None = None, flat_tol_deg: float = FLAT_ROOF_TOL_DEG,
                             limit: int | None = None, union_parts: bool = True) -> ReferenceDataset:
    """Read every top-level ``Building`` of a CityJSON file (1.x or 2.0) as a ``ReferenceBuilding``.

    With ``union_parts`` a building of several closed parts becomes the boolean union of its parts
    (interior walls removed; semantics carried through); if a part is not a closed manifold the
    parts are kept side by side. Buildings without usable surface geometry are listed in
    ``skipped`` with the reason."""
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"reference dataset not found: {path}")
    try:
        doc = json.loads(path.read_text())
    except json.JSONDecodeError as exc:
        raise ValueError(f"{path}: not valid JSON: {exc}") from exc
    if doc.get("type") != "CityJSON" or "CityObjects" not in doc:
        raise ValueError(f"{path}: not a CityJSON document (type={doc.get('type')!r})")
    verts = _decoded_vertices(doc)
    crs = _crs_of(doc)
    buildings, skipped = [], []
    for bid, obj in doc["CityObjects"].items():
        if obj.get("type") != "Building" or obj.get("parents"):
            continue
        if limit is not None and len(buildings) >= limit:
            break
        mesh = _building_mesh(doc, verts, bid, flat_tol_deg)
        if mesh is None:
            skipped.append((bid, "no surface geometry"))
            continue
        faces, kinds, parts, part_ids, part_flat = mesh
        used, inverse = np.unique(faces, return_inverse=True)
        world = verts[used]
        lo, hi = world.min(axis=0), world.max(axis=0)
        origin = np.array([(lo[0] + hi[0]) / 2, (lo[1] + hi[1]) / 2, 0.0])
        local, faces = world - origin, inverse.reshape(-1, 3).astype(np.int64)
        if union_parts and len(part_ids) > 1:
            merged = _union_parts(local, faces, parts)
            if merged is not None:
                local, faces, src = merged
                kinds, parts = kinds[src], parts[src]
        buildings.append(ReferenceBuilding(
            id=bid, vertices_m=local, faces=faces, face_kind=kinds, face_part=parts,
            part_ids=tuple(part_ids), part_flat=tuple(part_flat),
            origin_m=tuple(float(o) for o in origin), crs=crs, attributes=dict(obj.get("attributes") or {}),
        ))
    return ReferenceDataset(name or path.stem, path, tuple(buildings), tuple(skipped), crs)


def load_reference_dataset(name: str, data_root: str | Path | None = None, limit: int | None = None,
                           union_parts: bool = True) -> ReferenceDataset:
    """One of ``REFERENCE_DATASETS`` (``denhaag``, ``rotterdam``) from the shared data folder."""
    if name not in REFERENCE_DATASETS:
        raise ValueError(f"unknown reference dataset {name!r}; known: {', '.join(sorted(REFERENCE_DATASETS))}")
    root = Path(data_root) if data_root is not None else shared_data_root()
    return read_reference_buildings(root / REFERENCE_DATASETS[name], name=name, limit=limit, union_parts=union_parts)


def _union_parts(vertices: np.ndarray, faces: np.ndarray, face_part: np.ndarray):
    """The exterior of a multi-part building: the boolean union of its part solids (manifold3d,
    which carries each triangle's source face through as ``face_id``). Touching parts otherwise
    leave interior walls in the reference surface, which HD and the sampler would both see.
    Returns (vertices, faces, source face index) or None when a part is not a closed manifold."""
    import manifold3d as m3d

    solids = []
    for p in np.unique(face_part):
        sel = np.flatnonzero(face_part == p)
        used, inv = np.unique(faces[sel], return_inverse=True)
        mesh = m3d.Mesh64(
            vert_properties=np.ascontiguousarray(vertices[used], dtype=np.float64),
            tri_verts=np.ascontiguousarray(inv.reshape(-1, 3), dtype=np.uint64),
            face_id=np.ascontiguousarray(sel, dtype=np.uint64),
        )
        solid = m3d.Manifold(mesh)
        if solid.status() != m3d.Error.NoError or solid.is_empty():
            return None
        solids.append(solid)
    union = m3d.Manifold.batch_boolean(solids, m3d.OpType.Add)
    if union.status() != m3d.Error.NoError or union.is_empty():
        return None
    out = union.to_mesh64()
    src = np.asarray(out.face_id, dtype=np.int64)
    if len(src) != out.tri_verts.shape[0] or (src < 0).any() or (src >= len(faces)).any():
        return None
    return (np.asarray(out.vert_properties, dtype=np.float64)[:, :3],
            np.asarray(out.tri_verts, dtype=np.int64).reshape(-1, 3), src)


# ---------------------------------------------------------------- real single-building clouds


@dataclass(frozen=True, eq=False)
class BuildingCloud:
    name: str
    points_m: np.ndarray  # (N, 3) float64, the file's local metres
    path: Path


def read_building_cloud(path: str | Path) -> BuildingCloud:
    """One single-building PLY point cloud (x, y, z; other properties ignored)."""
    import trimesh

    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"point cloud not found: {path}")
    cloud = trimesh.load(path, process=False)
    pts = np.asarray(getattr(cloud, "vertices", np.zeros((0, 3))), dtype=np.float64)
    if pts.ndim != 2 or pts.shape[1] != 3 or len(pts) == 0:
        raise ValueError(f"{path}: no points read")
    return BuildingCloud(path.stem, pts, path)


def load_building_clouds(folder: str | Path | None = None, limit: int | None = None) -> list[BuildingCloud]:
    """The AHN3 single-building clouds (``buildings/*.ply``), in numeric file order."""
    folder = Path(folder) if folder is not None else shared_data_root() / AHN_BUILDINGS
    files = sorted(folder.glob("*.ply"), key=lambda p: (int(p.stem) if p.stem.isdigit() else 1 << 62, p.stem))
    if not files:
        raise FileNotFoundError(f"no .ply files in {folder}")
    return [read_building_cloud(p) for p in files[:limit]]


def neighbour_footprints(buildings) -> dict:
    """Per building id, the union of the other buildings' footprints within ``PARTY_WALL_M`` of its
    own, in its reference's local frame, or None where none is that close: what
    :func:`arcpro_geo.metrics.mesh.mesh_distances` takes to leave party walls out."""
    import shapely
    import shapely.affinity

    from arcpro_geo.metrics.mesh import PARTY_WALL_M

    world = {}
    for b in buildings:
        fp = b.footprint()
        if fp is not None:
            world[b.id] = shapely.affinity.translate(fp, b.origin_m[0], b.origin_m[1])
    ids = list(world)
    tree = shapely.STRtree([world[i] for i in ids])
    out = {}
    for b in buildings:
        if b.id not in world:
            out[b.id] = None
            continue
        near = [ids[j] for j in tree.query(world[b.id], predicate="dwithin", distance=PARTY_WALL_M) if ids[j] != b.id]
        out[b.id] = (shapely.affinity.translate(shapely.union_all([world[i] for i in near]), -b.origin_m[0],
                                                -b.origin_m[1]) if near else None)
    return out
