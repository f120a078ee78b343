"""Mesh files of one compiled building: OBJ, PLY and GLB, named by the building id.

World coordinates can be large (projected CRS metres), so no format here drops them to float32
on the way: OBJ is text at full precision, PLY is written with double-precision vertices (with the
per-face kind and layer as face properties), and GLB (whose positions are float32 by the glTF
spec) stores vertices relative to the building's centre and the centre in the node transform.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np

from .types import GROUND, ROOF, WALL, BuildingModel

#: Display colour (RGBA) of each surface kind, shared by the exporters and the renderer.
KIND_RGBA = {GROUND: (120, 110, 100, 255), WALL: (225, 220, 205, 255), ROOF: (190, 70, 55, 255)}

MESH_SUFFIXES = (".obj", ".ply", ".glb")


def export_mesh(model: BuildingModel, path) -> Path:
    """Write ``model`` to ``path`` (.obj, .ply or .glb, chosen by the suffix); return the path."""
    path = Path(path)
    suffix = path.suffix.lower()
    if suffix not in MESH_SUFFIXES:
        raise ValueError(f"unsupported mesh format {path.suffix!r}; use one of {', '.join(MESH_SUFFIXES)}")
    name = model.id or "building"
    if suffix == ".ply":
        data = _ply_bytes(model, name)
    elif suffix == ".obj":
        data = _obj_text(model, name).encode("utf-8")
    else:
        data = _glb_bytes(model, name)
    tmp = path.with_name(f".{path.name}.tmp")
    tmp.write_bytes(data)
    tmp.replace(path)
    return path


def face_colors(model: BuildingModel) -> np.ndarray:
    """(F, 4) uint8 RGBA per triangle by surface kind."""
    table = np.array([KIND_RGBA[k] for k in (GROUND, WALL, ROOF)], dtype=np.uint8)
    return table[model.face_kind]


def line_safe(name: str) -> str:
    """``name`` for a one-line text slot (OBJ ``o``, a PLY comment): line breaks and other
    unprintable characters become ``_``, so an id can never start a line of its own."""
    return "".join(ch if ch.isprintable() else "_" for ch in str(name)) or "_"


def _obj_text(model: BuildingModel, name: str) -> str:
    lines = ["# arcpro-geo building model", f"o {line_safe(name)}"]
    lines += [f"v {x!r} {y!r} {z!r}" for x, y, z in model.vertices.tolist()]
    lines += [f"f {a + 1} {b + 1} {c + 1}" for a, b, c in model.faces.tolist()]
    return "\n".join(lines) + "\n"


def _ply_bytes(model: BuildingModel, name: str) -> bytes:
    safe = line_safe(name)
    header = "\n".join([
        "ply",
        "format binary_little_endian 1.0",
        f"comment arcpro-geo building {safe}",
        "comment kind: 0 ground, 1 wall, 2 roof",
        f"element vertex {model.n_vertices}",
        "property double x", "property double y", "property double z",
        f"element face {model.n_faces}",
        "property list uchar int vertex_indices",
        "property uchar kind", "property int layer",
        "property uchar red", "property uchar green", "property uchar blue",
        "end_header",
    ]) + "\n"
    face_dtype = np.dtype([("n", "u1"), ("v", "<i4", (3,)), ("kind", "u1"), ("layer", "<i4"), ("rgb", "u1", (3,))])
    faces = np.empty(model.n_faces, dtype=face_dtype)
    faces["n"] = 3
    faces["v"] = model.faces
    faces["kind"] = model.face_kind
    faces["layer"] = model.face_layer
    faces["rgb"] = face_colors(model)[:, :3]
    return header.encode("ascii") + model.vertices.astype("<f8").tobytes() + faces.tobytes()


def _glb_bytes(model: BuildingModel, name: str) -> bytes:
    import trimesh

    centre = 0.5 * (model.vertices.min(axis=0) + model.vertices.max(axis=0))
    mesh = trimesh.Trimesh(model.vertices - centre, model.faces, process=False)
    mesh.visual.face_colors = face_colors(model)
    transform = np.eye(4)
    transform[:3, 3] = centre
    scene = trimesh.Scene()
    scene.add_geometry(mesh, geom_name=name, node_name=name, transform=transform)
    return scene.export(file_type="glb")
