"""OBJ / GLB of the whole city for quick viewing (trimesh Scene, one named node per building).

GLB stores float32, which at RD/UTM coordinates (10^5-10^6 m) is centimetres off at best; the
geometry is shifted to a local origin (the city's minimum corner, whole CRS units) and the origin
and CRS are recorded in the file (glTF ``asset.extras`` and the scene's extras, an OBJ comment) and in the file name's
sidecar ``<name>.origin.json``. Faces are coloured by kind (roof red-ish, wall light, ground grey).
"""
from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from arcpro_geo.compiler.types import GROUND, ROOF, WALL

from .records import BuildingRecord, CityMeta

KIND_RGBA = {GROUND: (115, 115, 115, 255), WALL: (230, 224, 209, 255), ROOF: (199, 64, 51, 255)}


def city_origin(records: list[BuildingRecord]) -> np.ndarray:
    pts = [r.model.vertices.min(0) for r in records if r.has_geometry]
    return np.floor(np.min(pts, axis=0)) if pts else np.zeros(3)


def city_scene(records: list[BuildingRecord], meta: CityMeta):
    """``(trimesh.Scene, origin)``: one node per modelled building, named by its id."""
    import trimesh

    origin = city_origin(records)
    scene = trimesh.Scene()
    for r in records:
        if not r.has_geometry:
            continue
        m = r.model
        colors = np.array([KIND_RGBA[int(k)] for k in m.face_kind], dtype=np.uint8)
        mesh = trimesh.Trimesh(m.vertices - origin, m.faces, face_colors=colors, process=False)
        mesh.metadata["name"] = r.id
        scene.add_geometry(mesh, node_name=r.id, geom_name=r.id)
    scene.metadata.update({"arcpro_origin": [float(v) for v in origin], "arcpro_crs": meta.crs})
    return scene, origin


#: glTF is +Y up (glTF 2.0, 3.4 "Coordinate System and Units"); the city is Z up. The root node
#: turns the Z-up CRS axes into glTF's: a rotation of -90 degrees about X, (x, y, z) -> (x, z, -y),
#: so that viewers and DCC importers (Blender) stand the city upright with east along +X.
Z_UP_TO_Y_UP = [-(0.5 ** 0.5), 0.0, 0.0, 0.5 ** 0.5]  # quaternion x, y, z, w
ROOT_NODE = "city"


def _z_up_root(tree: dict) -> None:
    """Put the scene's root nodes under one node carrying the Z-up -> Y-up rotation."""
    scene = tree["scenes"][tree.get("scene", 0)]
    tree.setdefault("nodes", []).append({"name": ROOT_NODE, "rotation": Z_UP_TO_Y_UP,
                                         "children": list(scene.get("nodes", []))})
    scene["nodes"] = [len(tree["nodes"]) - 1]


def _sidecar(path: Path, origin: np.ndarray, meta: CityMeta) -> None:
    doc = {"origin": [float(v) for v in origin], "crs": meta.crs,
           "note": "file coordinates + origin = CRS coordinates"}
    path.with_name(path.name + ".origin.json").write_text(json.dumps(doc, indent=1))


def write_glb(records: list[BuildingRecord], meta: CityMeta, path) -> Path:
    """Binary glTF; ``asset.extras`` holds the origin and CRS; one root node turns the Z-up
    coordinates to glTF's +Y up (:data:`Z_UP_TO_Y_UP`)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    scene, origin = city_scene(records, meta)
    extras = {"arcpro_origin": [float(v) for v in origin], "arcpro_crs": meta.crs, "title": meta.title}

    def post(tree: dict) -> None:
        tree["asset"].update(extras=extras)
        _z_up_root(tree)

    data = scene.export(file_type="glb", tree_postprocessor=post)
    tmp = path.with_name(path.name + ".part")
    tmp.write_bytes(data)
    tmp.replace(path)
    _sidecar(path, origin, meta)
    return path


def write_obj(records: list[BuildingRecord], meta: CityMeta, path, *, summary=None) -> Path:
    """Wavefront OBJ, one ``o <id>`` group per building, float64 text relative to the origin;
    written one building at a time (the origin from the city's summary, :mod:`.stream`)."""
    from arcpro_geo.compiler.io import line_safe

    from .stream import prepared

    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    records, summary, spool = prepared(records, summary, path.parent)
    try:
        origin = np.floor(summary.v_lo) if summary.v_lo is not None else np.zeros(3)
        tmp = path.with_name(path.name + ".part")
        with open(tmp, "w") as f:
            f.write(f"# arcpro-geo city: {line_safe(meta.title)}\n"
                    f"# origin {origin[0]:.3f} {origin[1]:.3f} {origin[2]:.3f} (add to every vertex for CRS {meta.crs})\n")
            base = 1
            for r in records:
                if not r.has_geometry:
                    continue
                m = r.model
                lines = [f"o {line_safe(r.id)}"]
                lines += [f"v {x:.4f} {y:.4f} {z:.4f}" for x, y, z in (m.vertices - origin)]
                lines += [f"f {a + base} {b + base} {c + base}" for a, b, c in m.faces]
                f.write("\n".join(lines) + "\n")
                base += len(m.vertices)
    finally:
        if spool is not None:
            spool.close()
    tmp.replace(path)
    _sidecar(path, origin, meta)
    return path
