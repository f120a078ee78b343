"""Read our USD city stages back (programs, attributes, world-space meshes) and write subsets of
them (what ``arcpro filter`` does on a stage)."""
from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from . import usd as _usd  # noqa: F401  (registers the schema)
from arcpro_geo.compiler.types import KIND_NAMES

from .read_cityjson import program_from_attributes
from pxr import Sdf, Usd, UsdGeom  # noqa: E402

BUILDINGS = Sdf.Path("/City/Buildings")


@dataclass(frozen=True, eq=False)
class UsdBuilding:
    id: str
    prim_path: str
    attributes: dict  # arcpro:* attribute name (without the namespace) -> value
    program: object | None  # arcpro_geo.dsl.Program
    points: np.ndarray | None  # (V, 3) float64 world coordinates (Xform translate applied)
    faces: np.ndarray | None  # (F, 3) int
    surface_type: tuple[str, ...]  # per face: ground / wall / roof
    face_layer: np.ndarray | None


def _attrs(prim: Usd.Prim) -> dict:
    out = {}
    for a in prim.GetAttributes():
        name = a.GetName()
        if name.startswith("arcpro:") and a.HasAuthoredValue():
            v = a.Get()
            out[name.split(":", 1)[1]] = list(v) if hasattr(v, "__len__") and not isinstance(v, str) else v
    return out


def building_prims(stage: Usd.Stage) -> list[Usd.Prim]:
    root = stage.GetPrimAtPath(BUILDINGS)
    if not root:
        raise ValueError(f"{stage.GetRootLayer().identifier}: no {BUILDINGS} prim; not an arcpro-geo city stage")
    children = root.GetFilteredChildren(Usd.PrimIsActive & Usd.PrimIsDefined & ~Usd.PrimIsAbstract)  # unloaded too
    return [p for p in children if p.HasAttribute("arcpro:id")]


def _program_of(attrs: dict):
    return program_from_attributes({"program_json": attrs.get("programJson"), "program": attrs.get("program")})


def read_usd(path, load: bool = True) -> list[UsdBuilding]:
    """Every building of the stage at ``path``; ``load=False`` reads only the root layer (programs
    and attributes, no meshes), which is fast for queries."""
    stage = Usd.Stage.Open(str(path), Usd.Stage.LoadAll if load else Usd.Stage.LoadNone)
    out = []
    for prim in building_prims(stage):
        attrs = _attrs(prim)
        mesh_prim = prim.GetChild(prim.GetName())
        if not mesh_prim:
            mesh_prim = prim.GetChild("Mesh")  # files written before the Mesh had the building's name
        points = faces = layer = None
        kinds: tuple[str, ...] = ()
        if mesh_prim and mesh_prim.IsA(UsdGeom.Mesh):
            mesh = UsdGeom.Mesh(mesh_prim)
            xf = UsdGeom.Xformable(prim).ComputeLocalToWorldTransform(Usd.TimeCode.Default())
            t = np.array(xf.ExtractTranslation(), dtype=np.float64)
            points = np.asarray(mesh.GetPointsAttr().Get(), dtype=np.float64) + t
            faces = np.asarray(mesh.GetFaceVertexIndicesAttr().Get(), dtype=np.int64).reshape(-1, 3)
            pv = UsdGeom.PrimvarsAPI(mesh)
            kinds = tuple(KIND_NAMES.get(k, str(k)) if isinstance(k, int) else str(k)
                          for k in pv.GetPrimvar("arcpro:surfaceType").Get())  # int codes (tokens before)
            layer = np.asarray(pv.GetPrimvar("arcpro:layer").Get(), dtype=np.int32)
        out.append(UsdBuilding(attrs.get("id", prim.GetName()), str(prim.GetPath()), attrs, _program_of(attrs),
                               points, faces, kinds, layer))
    return out


def subset_usd(src, dst, keep_ids: set[str]) -> Path:
    """Write ``dst``: the stage ``src`` flattened (payloads loaded, so one self-contained layer)
    with only the buildings whose ``arcpro:id`` is in ``keep_ids``."""
    stage = Usd.Stage.Open(str(src), Usd.Stage.LoadAll)
    drop = [p.GetPath() for p in building_prims(stage) if p.GetAttribute("arcpro:id").Get() not in keep_ids]
    layer = stage.Flatten()
    edit = Usd.Stage.Open(layer)
    for path in drop:
        edit.RemovePrim(path)
    dst = Path(dst)
    dst.parent.mkdir(parents=True, exist_ok=True)
    layer.Export(str(dst))
    return dst
