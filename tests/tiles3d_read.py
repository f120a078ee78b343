"""Reading our 3D Tiles back the way the 3D Tiles 1.1 specification says a client must place them,
written independently of the writer: a tile's content goes through the glTF node transforms, then
the glTF Y-up -> 3D Tiles Z-up rotation ((x, y, z) -> (x, -z, y)), then the tile transforms from
the root down; the property table is decoded from the buffer views."""
from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from arcpro_geo.export.tiles_glb import read_glb

Y_UP_TO_Z_UP = np.array([[1, 0, 0], [0, 0, -1], [0, 1, 0]], dtype=np.float64)


def quat_matrix(q) -> np.ndarray:
    x, y, z, w = q
    return np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
                     [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
                     [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)]])


def _accessor(doc: dict, binary: bytes, index: int) -> np.ndarray:
    acc = doc["accessors"][index]
    view = doc["bufferViews"][acc["bufferView"]]
    dtype = {5126: np.float32, 5121: np.uint8, 5125: np.uint32, 5123: np.uint16}[acc["componentType"]]
    width = {"SCALAR": 1, "VEC3": 3, "VEC4": 4}[acc["type"]]
    data = np.frombuffer(binary, dtype=dtype, count=acc["count"] * width,
                         offset=view["byteOffset"] + acc.get("byteOffset", 0))
    return data.reshape(acc["count"], width) if width > 1 else data


def _view(doc, binary, index) -> bytes:
    v = doc["bufferViews"][index]
    return binary[v["byteOffset"]:v["byteOffset"] + v["byteLength"]]


def property_table(doc: dict, binary: bytes) -> list[dict]:
    """The rows of the GLB's first property table, noData values as None."""
    meta = doc["extensions"]["EXT_structural_metadata"]
    table = meta["propertyTables"][0]
    classes = meta["schema"]["classes"][table["class"]]["properties"]
    rows = [{} for _ in range(table["count"])]
    for name, prop in table["properties"].items():
        decl = classes[name]
        if decl["type"] == "STRING":
            offsets = np.frombuffer(_view(doc, binary, prop["stringOffsets"]), dtype="<u4")
            raw = _view(doc, binary, prop["values"])
            values = [raw[offsets[i]:offsets[i + 1]].decode("utf-8") for i in range(table["count"])]
        else:
            dtype = {"INT32": "<i4", "FLOAT64": "<f8"}[decl["componentType"]]
            values = np.frombuffer(_view(doc, binary, prop["values"]), dtype=dtype).tolist()
        for row, v in zip(rows, values):
            row[name] = None if "noData" in decl and v == decl["noData"] else v
    return rows


def walk(tile: dict, parent=np.eye(4)):
    """``(tile, its world transform (4x4))`` for every tile, depth first."""
    m = parent @ (np.array(tile["transform"]).reshape(4, 4).T if "transform" in tile else np.eye(4))
    yield tile, m
    for child in tile.get("children", []):
        yield from walk(child, m)


def read_tileset(tileset: Path) -> dict:
    """Building id -> ``{"ecef": (N, 3) triangle corners in ECEF, "row": its property row, "tile": uri}``."""
    doc = json.loads(Path(tileset).read_text())
    out = {}
    for tile, m in walk(doc["root"]):
        if "content" not in tile:
            continue
        gltf, binary = read_glb((Path(tileset).parent / tile["content"]["uri"]).read_bytes())
        node = gltf["nodes"][gltf["scenes"][gltf["scene"]]["nodes"][0]]
        prim = gltf["meshes"][node["mesh"]]["primitives"][0]
        pos = _accessor(gltf, binary, prim["attributes"]["POSITION"]).astype(np.float64)
        fid = _accessor(gltf, binary, prim["attributes"]["_FEATURE_ID_0"]).astype(int)
        local = pos @ quat_matrix(node.get("rotation", [0, 0, 0, 1])).T @ Y_UP_TO_Z_UP.T
        ecef = local @ m[:3, :3].T + m[:3, 3]
        for i, row in enumerate(property_table(gltf, binary)):
            out[row["id"]] = {"ecef": ecef[fid == i], "row": row, "tile": tile["content"]["uri"]}
    return out
