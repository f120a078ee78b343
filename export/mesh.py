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


def _building_scene(r: BuildingRecord, origin: np.ndarray, meta: CityMeta):
    """A scene of the one building ``r``, as :func:`city_scene` adds it."""
    import trimesh

    m = r.model
    colors = np.array([KIND_RGBA[int(k)] for k in m.face_kind], dtype=np.uint8)
    mesh = trimesh.Trimesh(m.vertices - origin, m.faces, face_colors=colors, process=False)
    mesh.metadata["name"] = r.id
    scene = trimesh.Scene()
    scene.add_geometry(mesh, node_name=r.id, geom_name=r.id)
    scene.metadata.update({"arcpro_origin": [float(v) for v in origin], "arcpro_crs": meta.crs})
    return scene


def _parse_glb(data: bytes) -> tuple[dict, bytes]:
    import struct

    n_json = struct.unpack_from("<I", data, 12)[0]
    tree = json.loads(data[20:20 + n_json])
    rest = 20 + n_json
    binary = data[rest + 8:rest + 8 + struct.unpack_from("<I", data, rest)[0]] if len(data) > rest else b""
    return tree, binary


class _GlbParts:
    """The city GLB's growing lists, each kept in a temporary file as JSON text (items joined by
    ","), and its BIN chunk in another; buffers and accessors are shared between buildings where
    their bytes are the same, as trimesh's exporter shares them within a scene (by content)."""

    def __init__(self, folder: Path):
        import tempfile

        self._dir = tempfile.TemporaryDirectory(prefix=".glb-", dir=folder)
        d = Path(self._dir.name)
        self.files = {k: open(d / k, "w+", encoding="utf-8") for k in ("accessors", "meshes", "nodes", "bufferViews")}
        self.counts = dict.fromkeys(self.files, 0)
        self.bin = open(d / "bin", "w+b")
        self.bin_size = 0
        self._views: dict[bytes, int] = {}
        self._accessors: dict[tuple[str, int], int] = {}

    def _append(self, key: str, item) -> int:
        f = self.files[key]
        f.write(("," if self.counts[key] else "") + json.dumps(item, separators=(",", ":")))
        self.counts[key] += 1
        return self.counts[key] - 1

    def _view(self, data: bytes) -> int:
        import hashlib

        digest = hashlib.blake2b(data, digest_size=16).digest()
        i = self._views.get(digest)
        if i is None:
            i = self._views[digest] = self._append("bufferViews", {"buffer": 0, "byteOffset": self.bin_size,
                                                                   "byteLength": len(data)})
            self.bin.write(data)
            self.bin_size += len(data)
        return i

    def add(self, tree: dict, binary: bytes) -> None:
        """Append one building's exported glTF (one mesh, one node) to the city's parts."""
        views = tree.get("bufferViews", [])
        acc_map = []
        for acc in tree.get("accessors", []):
            v = views[acc["bufferView"]]
            gv = self._view(binary[v["byteOffset"]:v["byteOffset"] + v["byteLength"]])
            blob = dict(acc)
            blob["bufferView"] = gv
            key = json.dumps({k: x for k, x in blob.items() if k not in ("count", "max", "min")}, sort_keys=True)
            i = self._accessors.get((key, gv))
            if i is None:
                i = self._accessors[(key, gv)] = self._append("accessors", blob)
            acc_map.append(i)
        mesh_map = []
        for mesh in tree.get("meshes", []):
            for prim in mesh.get("primitives", []):
                prim["attributes"] = {k: acc_map[i] for k, i in prim["attributes"].items()}
                if "indices" in prim:
                    prim["indices"] = acc_map[prim["indices"]]
            mesh_map.append(self._append("meshes", mesh))
        for node in tree.get("nodes", []):
            if "mesh" in node:
                node["mesh"] = mesh_map[node["mesh"]]
            self._append("nodes", node)

    def size(self, key: str) -> int:
        f = self.files[key]
        f.flush()
        return f.seek(0, 2)

    def text(self, key: str):
        f = self.files[key]
        f.seek(0)
        while chunk := f.read(1 << 20):
            yield chunk

    def close(self) -> None:
        for f in self.files.values():
            f.close()
        self.bin.close()
        self._dir.cleanup()


def write_glb(records: list[BuildingRecord], meta: CityMeta, path, *, summary=None) -> Path:
    """Binary glTF; ``asset.extras`` holds the origin and CRS; one root node turns the Z-up
    coordinates to glTF's +Y up (:data:`Z_UP_TO_Y_UP`).

    Written one building at a time: each building is exported alone by trimesh and its accessors,
    buffer views, mesh and node appended to temporary files (shared by content as trimesh shares
    them in a whole-scene export), then the JSON chunk and the BIN chunk are assembled; the file
    is the one ``city_scene(...).export("glb")`` writes."""
    import struct

    from .stream import prepared

    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    records, summary, spool = prepared(records, summary, path.parent)
    try:
        origin = np.floor(summary.v_lo) if summary.v_lo is not None else np.zeros(3)
        extras = {"arcpro_origin": [float(v) for v in origin], "arcpro_crs": meta.crs, "title": meta.title}
        tmp = path.with_name(path.name + ".part")
        if not summary.n_modelled:  # nothing to stream: the empty scene, as trimesh writes it
            import trimesh

            scene = trimesh.Scene()
            scene.metadata.update({"arcpro_origin": [float(v) for v in origin], "arcpro_crs": meta.crs})

            def post(tree: dict) -> None:
                tree["asset"].update(extras=extras)
                _z_up_root(tree)

            tmp.write_bytes(scene.export(file_type="glb", tree_postprocessor=post))
        else:
            parts = _GlbParts(path.parent)
            try:
                head = None
                for r in records:
                    if not r.has_geometry:
                        continue
                    tree, binary = _parse_glb(_building_scene(r, origin, meta).export(file_type="glb"))
                    if head is None:
                        head = tree
                    parts.add(tree, binary)
                n_nodes = parts.counts["nodes"]
                root = {"name": ROOT_NODE, "rotation": Z_UP_TO_Y_UP, "children": list(range(n_nodes))}
                scene = dict(head["scenes"][head.get("scene", 0)])
                scene["nodes"] = [n_nodes]
                asset = dict(head["asset"])
                asset.update(extras=extras)

                def dumps(x):
                    return json.dumps(x, separators=(",", ":"))

                small = ['{"scene":0,"scenes":[' + dumps(scene) + '],"asset":' + dumps(asset) + ',"accessors":[',
                         '],"meshes":[', '],"nodes":[', "," + dumps(root) + '],"buffers":[' +
                         dumps({"byteLength": parts.bin_size}) + '],"bufferViews":[', "]}"]
                # JSON text is ASCII (json.dumps escapes the rest, as trimesh's does): characters are bytes
                n_json = sum(map(len, small)) + sum(parts.size(k) for k in ("accessors", "meshes", "nodes", "bufferViews"))
                pad = 4 - ((n_json + 20) % 4)
                n_json += pad
                with open(tmp, "wb") as f:
                    f.write(struct.pack("<III", 0x46546C67, 2, n_json + parts.bin_size + 28))
                    f.write(struct.pack("<I", n_json) + b"JSON")
                    for piece in (small[0], *parts.text("accessors"), small[1], *parts.text("meshes"), small[2],
                                  *parts.text("nodes"), small[3], *parts.text("bufferViews"), small[4], " " * pad):
                        f.write(piece.encode("ascii"))
                    f.write(struct.pack("<II", parts.bin_size, 0x004E4942))
                    parts.bin.seek(0)
                    while chunk := parts.bin.read(1 << 20):
                        f.write(chunk)
            finally:
                parts.close()
        tmp.replace(path)
    finally:
        if spool is not None:
            spool.close()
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
