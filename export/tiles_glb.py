"""One 3D Tiles content file: a GLB holding several buildings as one mesh, each building a feature
(``EXT_mesh_features``: a ``_FEATURE_ID_0`` vertex attribute) whose id and program attributes sit in
a property table (``EXT_structural_metadata``), so a viewer can pick, show and style buildings by
their program (CesiumJS: ``feature.getProperty("max_height")``, ``Cesium3DTileStyle``).

Triangles do not share vertices: every face keeps its flat normal and its kind's colour (roof
red-ish, wall light, ground grey, as in the city GLB). Positions are float32 metres in the tile
frame (Z up); the one scene node carries the Z-up -> Y-up rotation, because glTF is +Y up and 3D
Tiles turns glTF content back to Z up (3D Tiles 1.1, "glTF transforms").

Property values: strings (UTF-8, ``stringOffsets`` UINT32), INT32, FLOAT64; lists as JSON text (as in
the GeoPackage index). A value that a building lacks is the property's ``noData``.
"""
from __future__ import annotations

import json
import re
import struct

import numpy as np

from arcpro_geo.compiler.types import WALL

from .mesh import KIND_RGBA, Z_UP_TO_Y_UP

CLASS = "building"
SCHEMA_ID = "arcpro"
NO_DATA = {"INT32": -2147483648, "FLOAT64": -1.0e300, "STRING": ""}
_NAME = re.compile(r"^[a-zA-Z_][a-zA-Z0-9_]*$")
_FLOAT, _UBYTE, _UINT = 5126, 5121, 5125
_ARRAY_BUFFER = 34962


def srgb_to_linear(c: np.ndarray) -> np.ndarray:
    """sRGB-encoded [0, 1] -> linear (glTF ``COLOR_0`` is linear)."""
    return np.where(c <= 0.04045, c / 12.92, ((c + 0.055) / 1.055) ** 2.4)


_KIND_LINEAR = {k: np.append(srgb_to_linear(np.array(v[:3]) / 255.0), 1.0) for k, v in KIND_RGBA.items()}


def property_type(values) -> str:
    """The metadata type of one attribute from its (non-None) values: INT32, FLOAT64 or STRING."""
    kinds = {type(v) for v in values}
    if kinds <= {int} and all(-2**31 < v < 2**31 for v in values):
        return "INT32"
    if kinds <= {int, float}:
        return "FLOAT64"
    return "STRING"


def schema(columns: dict[str, str]) -> dict:
    """``EXT_structural_metadata`` schema of one class ``building`` with ``columns`` (name -> type)."""
    props = {}
    for name, kind in columns.items():
        if not _NAME.match(name):
            raise ValueError(f"3D Tiles: attribute name {name!r} is not a valid metadata property name")
        p = {"type": "STRING"} if kind == "STRING" else {"type": "SCALAR", "componentType": kind}
        if name != "id":
            p["noData"] = NO_DATA[kind]
        else:
            p["required"] = True
        props[name] = p
    return {"id": SCHEMA_ID, "classes": {CLASS: {"name": "Building", "properties": props}}}


def _text(v) -> str:
    return json.dumps(list(v)) if isinstance(v, (list, tuple)) else str(v)


class _Bin:
    """The GLB's binary chunk: buffer views appended at 8-byte aligned offsets (what
    EXT_structural_metadata asks of property-table views)."""

    def __init__(self):
        self.chunks, self.size, self.views = [], 0, []

    def add(self, data: bytes, target: int | None = None, stride: int | None = None) -> int:
        pad = -self.size % 8
        if pad:
            self.chunks.append(b"\0" * pad)
            self.size += pad
        view = {"buffer": 0, "byteOffset": self.size, "byteLength": len(data)}
        if target is not None:
            view["target"] = target
        if stride is not None:
            view["byteStride"] = stride
        self.chunks.append(data)
        self.size += len(data)
        self.views.append(view)
        return len(self.views) - 1

    def bytes(self) -> bytes:
        data = b"".join(self.chunks)
        return data + b"\0" * (-len(data) % 4)


def _property_table(rows: list[dict], columns: dict[str, str], buf: _Bin) -> dict:
    props = {}
    for name, kind in columns.items():
        values = [row.get(name) for row in rows]
        if kind == "STRING":
            encoded = [("" if v is None else _text(v)).encode("utf-8") for v in values]
            offsets = np.concatenate([[0], np.cumsum([len(b) for b in encoded])]).astype("<u4")
            props[name] = {"values": buf.add(b"".join(encoded) or b"\0"), "stringOffsets": buf.add(offsets.tobytes()),
                           "stringOffsetType": "UINT32"}
        else:
            dtype = "<i4" if kind == "INT32" else "<f8"
            arr = np.array([NO_DATA[kind] if v is None else v for v in values], dtype=dtype)
            props[name] = {"values": buf.add(arr.tobytes())}
    return {"class": CLASS, "count": len(rows), "properties": props}


def building_glb(meshes: list[tuple[np.ndarray, np.ndarray, np.ndarray]], rows: list[dict],
                 columns: dict[str, str], extras: dict | None = None) -> bytes:
    """A GLB of ``meshes`` (per building: local Z-up vertices (V, 3), faces (F, 3), face kinds (F,)),
    building ``i`` being feature ``i`` with the property-table row ``rows[i]``."""
    if not meshes or len(meshes) != len(rows):
        raise ValueError("building_glb needs one property row per mesh, and at least one mesh")
    corners = [v[f].reshape(-1, 3) for v, f, _ in meshes]
    pos = np.concatenate(corners).astype(np.float32)
    tri = pos.reshape(-1, 3, 3).astype(np.float64)
    n = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    length = np.linalg.norm(n, axis=1, keepdims=True)
    n = np.where(length > 0, n / np.where(length > 0, length, 1.0), np.array([0.0, 0.0, 1.0]))
    normals = np.repeat(n, 3, axis=0).astype(np.float32)
    kinds = np.concatenate([k for _, _, k in meshes])
    colors = np.stack([_KIND_LINEAR.get(int(k), _KIND_LINEAR[WALL]) for k in np.repeat(kinds, 3)])
    colors = np.round(colors * 255).astype(np.uint8)
    feature = np.concatenate([np.full(3 * len(f), i, dtype=np.float32) for i, (_, f, _) in enumerate(meshes)])

    buf = _Bin()
    accessors = [
        {"bufferView": buf.add(pos.tobytes(), _ARRAY_BUFFER), "componentType": _FLOAT, "count": len(pos), "type": "VEC3",
         "min": pos.min(0).tolist(), "max": pos.max(0).tolist()},
        {"bufferView": buf.add(normals.tobytes(), _ARRAY_BUFFER), "componentType": _FLOAT, "count": len(pos), "type": "VEC3"},
        {"bufferView": buf.add(colors.tobytes(), _ARRAY_BUFFER, stride=4), "componentType": _UBYTE, "normalized": True,
         "count": len(pos), "type": "VEC4"},
        {"bufferView": buf.add(feature.tobytes(), _ARRAY_BUFFER), "componentType": _FLOAT, "count": len(pos), "type": "SCALAR"},
    ]
    table = _property_table(rows, columns, buf)
    primitive = {
        "attributes": {"POSITION": 0, "NORMAL": 1, "COLOR_0": 2, "_FEATURE_ID_0": 3}, "material": 0, "mode": 4,
        "extensions": {"EXT_mesh_features": {"featureIds": [
            {"featureCount": len(meshes), "attribute": 0, "propertyTable": 0, "label": "building"}]}},
    }
    binary = buf.bytes()
    doc = {
        "asset": {"version": "2.0", "generator": "arcpro-geo"},
        "extensionsUsed": ["EXT_mesh_features", "EXT_structural_metadata"],
        "extensions": {"EXT_structural_metadata": {"schema": schema(columns), "propertyTables": [table]}},
        "scene": 0, "scenes": [{"nodes": [0]}],
        "nodes": [{"name": "buildings", "mesh": 0, "rotation": Z_UP_TO_Y_UP}],
        "meshes": [{"name": "buildings", "primitives": [primitive]}],
        "materials": [{"name": "building", "pbrMetallicRoughness": {"baseColorFactor": [1, 1, 1, 1],
                                                                    "metallicFactor": 0.0, "roughnessFactor": 1.0}}],
        "accessors": accessors, "bufferViews": buf.views, "buffers": [{"byteLength": len(binary)}],
    }
    if extras:
        doc["asset"]["extras"] = extras
    return glb_bytes(doc, binary)


def glb_bytes(doc: dict, binary: bytes) -> bytes:
    """The GLB container: header, JSON chunk (space padded), BIN chunk (zero padded)."""
    js = json.dumps(doc, separators=(",", ":"), ensure_ascii=False, allow_nan=False).encode("utf-8")
    js += b" " * (-len(js) % 4)
    total = 12 + 8 + len(js) + 8 + len(binary)
    return (struct.pack("<4sII", b"glTF", 2, total) + struct.pack("<I4s", len(js), b"JSON") + js
            + struct.pack("<I4s", len(binary), b"BIN\0") + binary)


def read_glb(data: bytes) -> tuple[dict, bytes]:
    """``(json, bin)`` of a GLB (used by tests and by tools reading our tiles back)."""
    magic, version, total = struct.unpack_from("<4sII", data, 0)
    if magic != b"glTF" or version != 2 or total != len(data):
        raise ValueError("not a GLB 2.0 file")
    n, kind = struct.unpack_from("<I4s", data, 12)
    doc = json.loads(data[20:20 + n])
    rest = 20 + n
    binary = b""
    if rest < len(data):
        m, _ = struct.unpack_from("<I4s", data, rest)
        binary = data[rest + 8:rest + 8 + m]
    return doc, binary

