"""A compiled building's mesh as one compact, exact byte string (and back), so a run can keep every
building's ``BuildingModel`` on disk (the run manifest) instead of in memory until the export.

The blob is zlib-compressed: a small JSON header (the arrays' lengths, the LOD and the surfaces:
kind, layer, rings, slope, azimuth) and the arrays' raw little-endian bytes (vertices float64,
faces / face layers / face surfaces int32, face kinds uint8). Decoding gives arrays equal to the
encoded ones bit for bit (faces come back int64, as the compiler makes them), so an export from
decoded meshes writes the same bytes as one from the models in memory. The program is not in the
blob: the manifest's result (and ``programs.jsonl``) carry it, and ``decode_model`` takes it.
"""
from __future__ import annotations

import json
import struct
import zlib

import numpy as np

from arcpro_geo.compiler.types import BuildingModel, Surface

MAGIC = b"APM1"
_HEADER = struct.Struct("<4sI")  # magic, length of the JSON header


def encode_model(model: BuildingModel) -> bytes:
    """``model``'s mesh and surfaces as one compressed blob (without its program)."""
    faces = np.asarray(model.faces)
    if faces.size and (faces.min() < 0 or faces.max() >= 2**31):
        raise ValueError(f"building {model.id}: face indices out of int32 range")
    surfaces = [[int(s.kind), int(s.layer), [int(v) for v in s.exterior], [[int(v) for v in h] for h in s.holes],
                 None if s.slope is None else float(s.slope), None if s.azimuth is None else float(s.azimuth)]
                for s in model.surfaces]
    head = json.dumps({"v": len(model.vertices), "f": len(faces), "lod": model.lod, "surfaces": surfaces},
                      separators=(",", ":")).encode()
    arrays = [np.ascontiguousarray(model.vertices, dtype="<f8"), np.ascontiguousarray(faces, dtype="<i4"),
              np.ascontiguousarray(model.face_kind, dtype="u1"), np.ascontiguousarray(model.face_layer, dtype="<i4"),
              np.ascontiguousarray(model.face_surface, dtype="<i4")]
    raw = b"".join([_HEADER.pack(MAGIC, len(head)), head, *(a.tobytes() for a in arrays)])
    return zlib.compress(raw, 1)


def decode_model(blob: bytes, building_id: str, program) -> BuildingModel:
    """The ``BuildingModel`` of ``blob`` (made by :func:`encode_model`) with ``program``."""
    raw = zlib.decompress(blob)
    magic, n = _HEADER.unpack_from(raw)
    if magic != MAGIC:
        raise ValueError(f"building {building_id}: not a stored mesh")
    head = json.loads(raw[_HEADER.size:_HEADER.size + n])
    pos = _HEADER.size + n
    nv, nf = head["v"], head["f"]

    def take(dtype, count, shape=None):
        nonlocal pos
        a = np.frombuffer(raw, dtype=dtype, count=count, offset=pos)
        pos += a.nbytes
        return a.reshape(shape) if shape else a

    vertices = take("<f8", nv * 3, (nv, 3)).astype(np.float64)
    faces = take("<i4", nf * 3, (nf, 3)).astype(np.int64)
    face_kind = take("u1", nf).astype(np.uint8)
    face_layer = take("<i4", nf).astype(np.int32)
    face_surface = take("<i4", nf).astype(np.int32)
    surfaces = tuple(Surface(kind=k, layer=l, exterior=tuple(ext), holes=tuple(tuple(h) for h in holes),
                             slope=slope, azimuth=azimuth)
                     for k, l, ext, holes, slope, azimuth in head["surfaces"])
    return BuildingModel(id=building_id, program=program, vertices=vertices, faces=faces, face_kind=face_kind,
                         face_layer=face_layer, face_surface=face_surface, surfaces=surfaces, lod=head["lod"])
