"""USD stage of a city (usd-core): ``/City`` (default prim) > ``Buildings`` (Scope) > one Xform per
building with its Mesh, the program attached as ``arcpro:*`` attributes of the applied API schema
``ArcProProgramAPI`` (a codeless schema in ``usd_schema/``).

Why it is laid out like this:

* CRS coordinates are large (RD, UTM: 10^5-10^6 m) and USD points are float32 (about 3 cm steps at
  10^6 m): each building Xform carries a double-precision ``xformOp:translate`` to its local origin
  and the points are local, so geometry keeps millimetres;
* with tiles, the meshes live in one layer per tile (``tiles/<tile>.usdc``) that the root stage
  references as per-building payloads, while the building prims and their program attributes stay
  in the root layer: a viewer can open the city unloaded, query programs, and load only parts;
* per-face semantics are uniform int primvars (``primvars:arcpro:surfaceType`` 0 ground, 1 wall,
  2 roof; ``primvars:arcpro:layer``) plus a GeomSubset partition per kind named after it, so
  material binding and picking work in ordinary tools and DCC importers turn them into face
  attributes (Blender cannot convert token primvars); ``displayColor`` colours roofs red-ish,
  walls light, ground grey;
* for DCC users (Blender's ``wm.usd_import`` with its default options): the Mesh prim has the
  building's prim name, so the object that the importer makes of the Xform and its only child is
  named after the building, and every attribute of the city files is also authored as a custom
  ``userProperties:<name>`` attribute of a type such importers convert (heights as JSON text),
  which arrive as the object's custom properties; the schema attributes (``custom = false``,
  typed, ``double[]`` heights) stay what USD tools and ``read_usd`` use.
"""
from __future__ import annotations

import json
import re
from pathlib import Path

import numpy as np

from arcpro_geo.compiler.types import GROUND, KIND_NAMES, ROOF, WALL
from arcpro_geo.resources import usd_schema_dir

from .records import ROOF_ATTRIBUTES, BuildingRecord, CityMeta, record_attributes
from .stream import CitySummary, building_origin, prepared

SCHEMA_DIR = usd_schema_dir()
SCHEMA_NAME = "ArcProProgramAPI"
KIND_COLOR = {GROUND: (0.45, 0.45, 0.45), WALL: (0.9, 0.88, 0.82), ROOF: (0.78, 0.25, 0.2)}

from pxr import Gf, Plug, Sdf, Tf, Usd, UsdGeom, Vt  # noqa: E402  (after PXR_PLUGINPATH_NAME, see __init__)

Plug.Registry().RegisterPlugins(str(SCHEMA_DIR))


def schema_registered() -> bool:
    """Whether ``ArcProProgramAPI`` is known to this process's schema registry (it is not when
    pxr's registry was built before this module was imported; files are identical either way
    because every attribute is authored explicitly)."""
    return Usd.SchemaRegistry().FindAppliedAPIPrimDefinition(SCHEMA_NAME) is not None


def prim_name(building_id: str, taken: set[str]) -> str:
    """A valid, unique prim name for ``building_id`` (the id itself is kept in ``arcpro:id``)."""
    base = Tf.MakeValidIdentifier(building_id) or "_"
    name, k = base, 2
    while name in taken:
        name, k = f"{base}_{k}", k + 1
    taken.add(name)
    return name


def tile_file_name(tile: str, taken: dict[str, str]) -> str:
    """A file name (without suffix) for ``tile``, distinct for distinct tiles: the id with characters
    other than letters, digits, ``.``, ``_`` and ``-`` replaced (tile ids are usually file-safe
    already: ``339_1789``), uniquified when two ids map to the same name. ``taken`` maps each
    tile id seen so far to its name."""
    if tile in taken:
        return taken[tile]
    base = re.sub(r"[^A-Za-z0-9._-]", "_", tile).strip(".") or "tile"
    name, k, used = base, 2, set(taken.values())
    while name in used:
        name, k = f"{base}_{k}", k + 1
    taken[tile] = name
    return name


def program_values(record: BuildingRecord) -> dict:
    """``arcpro:*`` attribute name -> (Sdf type, value) for ``record``; unknown values are left out."""
    out = {"arcpro:id": (Sdf.ValueTypeNames.String, record.id),
           "arcpro:verdict": (Sdf.ValueTypeNames.Token, record.verdict)}
    p = record.program
    if p is not None:
        a = record.program_attributes()  # the program's attributes and its text and JSON forms
        out.update({
            "arcpro:program": (Sdf.ValueTypeNames.String, a["program"]),
            "arcpro:programJson": (Sdf.ValueTypeNames.String, a["program_json"]),
            "arcpro:layerCount": (Sdf.ValueTypeNames.Int, a["layers"]),
            "arcpro:rootCount": (Sdf.ValueTypeNames.Int, a["roots"]),
            "arcpro:depth": (Sdf.ValueTypeNames.Int, a["depth"]),
            "arcpro:vertexCount": (Sdf.ValueTypeNames.Int, a["vertices"]),
            "arcpro:heights": (Sdf.ValueTypeNames.DoubleArray, Vt.DoubleArray([float(h) for h in a["heights"]])),
            "arcpro:groundZ": (Sdf.ValueTypeNames.Double, float(a["ground_z"])),
            "arcpro:maxHeight": (Sdf.ValueTypeNames.Double, float(a["max_height"])),
            "arcpro:footprintArea": (Sdf.ValueTypeNames.Double, float(a["footprint_area"])),
        })
        out.update(_roof_values(a))
    for key, attr, typ in (("reason", "arcpro:reason", Sdf.ValueTypeNames.String),
                           ("fit_rmse", "arcpro:fitRmse", Sdf.ValueTypeNames.Double),
                           ("fit_p90", "arcpro:fitP90", Sdf.ValueTypeNames.Double),
                           ("model_id", "arcpro:modelId", Sdf.ValueTypeNames.String),
                           ("tile", "arcpro:tile", Sdf.ValueTypeNames.String)):
        v = getattr(record, key)
        if v is not None:
            out[attr] = (typ, float(v) if typ == Sdf.ValueTypeNames.Double else str(v))
    return out


def usd_name(key: str) -> str:
    """``h_roof_50p`` -> ``arcpro:hRoof50p``."""
    head, *rest = key.split("_")
    return "arcpro:" + head + "".join(w[:1].upper() + w[1:] for w in rest)


def _roof_values(a: dict) -> dict:
    """The roof attributes (``records.ROOF_ATTRIBUTES``) as typed ``arcpro:*`` values; unknown
    (None) values are left out."""
    out = {}
    for key, kind in ROOF_ATTRIBUTES.items():
        v = a.get(key)
        if v is None:
            continue
        if kind is str:
            out[usd_name(key)] = (Sdf.ValueTypeNames.Token, str(v))
        elif kind is int:
            out[usd_name(key)] = (Sdf.ValueTypeNames.Int, int(v))
        elif kind is float:
            out[usd_name(key)] = (Sdf.ValueTypeNames.Double, float(v))
        elif key == "roofs":
            out[usd_name(key)] = (Sdf.ValueTypeNames.TokenArray, Vt.TokenArray([str(x) for x in v]))
        else:
            out[usd_name(key)] = (Sdf.ValueTypeNames.DoubleArray, Vt.DoubleArray([float(x) for x in v]))
    return out


def user_properties(record: BuildingRecord) -> dict:
    """``userProperties:<name>`` -> (Sdf type, value): the id and every attribute the other formats
    store (``record_attributes``), as the scalar types DCC importers turn into custom properties
    (lists as JSON text, like the GeoPackage)."""
    out = {"userProperties:id": (Sdf.ValueTypeNames.String, record.id)}
    for key, value in record_attributes(record).items():
        if isinstance(value, bool):
            typ = Sdf.ValueTypeNames.Bool
        elif isinstance(value, (int, np.integer)):
            typ, value = Sdf.ValueTypeNames.Int, int(value)
        elif isinstance(value, (float, np.floating)):
            typ, value = Sdf.ValueTypeNames.Double, float(value)
        elif isinstance(value, (list, tuple)):
            typ, value = Sdf.ValueTypeNames.String, json.dumps(list(value))
        else:
            typ, value = Sdf.ValueTypeNames.String, str(value)
        out[f"userProperties:{key}"] = (typ, value)
    return out


def _author_program(prim: Usd.Prim, record: BuildingRecord) -> None:
    prim.AddAppliedSchema(SCHEMA_NAME)
    mirror = {}
    for name, (typ, value) in program_values(record).items():
        prim.CreateAttribute(name, typ, custom=False).Set(value)
        mirror[name.split(":", 1)[1]] = list(value) if isinstance(value, (Vt.DoubleArray, Vt.TokenArray)) else value
    prim.SetCustomDataByKey("arcpro", mirror)  # convenience copy; the attributes are the truth
    for name, (typ, value) in user_properties(record).items():
        prim.CreateAttribute(name, typ, custom=True).Set(value)


def _author_mesh(stage: Usd.Stage, path: Sdf.Path, record: BuildingRecord, origin: np.ndarray) -> None:
    m = record.model
    mesh = UsdGeom.Mesh.Define(stage, path)
    local = (m.vertices - origin).astype(np.float32)
    mesh.CreatePointsAttr(Vt.Vec3fArray.FromNumpy(local))
    mesh.CreateFaceVertexCountsAttr(Vt.IntArray.FromNumpy(np.full(len(m.faces), 3, dtype=np.int32)))
    mesh.CreateFaceVertexIndicesAttr(Vt.IntArray.FromNumpy(m.faces.astype(np.int32).ravel()))
    mesh.CreateSubdivisionSchemeAttr(UsdGeom.Tokens.none)
    mesh.CreateOrientationAttr(UsdGeom.Tokens.rightHanded)  # faces CCW seen from outside
    mesh.CreateExtentAttr(Vt.Vec3fArray([Gf.Vec3f(*map(float, local.min(0))), Gf.Vec3f(*map(float, local.max(0)))]))
    pv = UsdGeom.PrimvarsAPI(mesh)
    kinds = m.face_kind.astype(int)
    colors = np.array([KIND_COLOR[k] for k in range(3)], dtype=np.float32)[kinds]
    disp = mesh.CreateDisplayColorPrimvar(UsdGeom.Tokens.uniform)
    disp.Set(Vt.Vec3fArray.FromNumpy(colors))
    pv.CreatePrimvar("arcpro:surfaceType", Sdf.ValueTypeNames.IntArray, UsdGeom.Tokens.uniform).Set(
        Vt.IntArray.FromNumpy(kinds.astype(np.int32)))
    pv.CreatePrimvar("arcpro:layer", Sdf.ValueTypeNames.IntArray, UsdGeom.Tokens.uniform).Set(
        Vt.IntArray.FromNumpy(m.face_layer.astype(np.int32)))
    pv.CreatePrimvar("arcpro:surface", Sdf.ValueTypeNames.IntArray, UsdGeom.Tokens.uniform).Set(
        Vt.IntArray.FromNumpy(m.face_surface.astype(np.int32)))
    for k in (GROUND, WALL, ROOF):
        idx = np.flatnonzero(kinds == k).astype(np.int32)
        if len(idx):
            UsdGeom.Subset.CreateGeomSubset(mesh, KIND_NAMES[k], UsdGeom.Tokens.face, Vt.IntArray.FromNumpy(idx),
                                            "arcpro:surfaceType", UsdGeom.Tokens.partition)


def _new_stage(path: Path) -> Usd.Stage:
    if path.exists():
        path.unlink()
    stage = Usd.Stage.CreateNew(str(path))
    UsdGeom.SetStageUpAxis(stage, UsdGeom.Tokens.z)
    UsdGeom.SetStageMetersPerUnit(stage, 1.0)
    return stage


def _city_skeleton(stage: Usd.Stage, meta: CityMeta, city_origin: np.ndarray) -> None:
    """``/City`` (default prim, CRS and origin) and its empty ``Buildings`` scope."""
    city = UsdGeom.Xform.Define(stage, "/City")
    stage.SetDefaultPrim(city.GetPrim())
    UsdGeom.Scope.Define(stage, "/City/Buildings")
    layer_data = {"arcpro:title": meta.title, "arcpro:origin": Gf.Vec3d(*map(float, city_origin))}
    if meta.crs:
        layer_data["arcpro:crs"] = meta.crs
        city.GetPrim().CreateAttribute("arcpro:crs", Sdf.ValueTypeNames.String, custom=True).Set(meta.crs)
    if meta.model_id:
        layer_data["arcpro:modelId"] = meta.model_id
    stage.GetRootLayer().customLayerData = layer_data
    city.GetPrim().CreateAttribute("arcpro:origin", Sdf.ValueTypeNames.Double3, custom=True).Set(
        Gf.Vec3d(*map(float, city_origin)))


class _TileLayers:
    """The per-tile payload layers (``tiles/<tile>.usdc``), each saved and let go as soon as the
    last building of its tile is written (``CitySummary.last_modelled_in_tile``)."""

    def __init__(self, folder: Path, summary: CitySummary):
        self.folder = folder
        self.last = summary.last_modelled_in_tile
        self.names: dict[str, str] = {}
        self.open: dict[str, Usd.Stage] = {}

    def author(self, k: int, rec: BuildingRecord, name: str, origin: np.ndarray) -> str:
        tname = tile_file_name(rec.tile or "untiled", self.names)
        if tname not in self.open:
            self.folder.mkdir(exist_ok=True)
            self.open[tname] = _new_stage(self.folder / f"{tname}.usdc")
        ts = self.open[tname]
        holder = Sdf.Path("/").AppendChild(name)
        UsdGeom.Xform.Define(ts, holder)
        _author_mesh(ts, holder.AppendChild(name), rec, origin)
        if self.last.get(rec.tile) == k:
            self.open.pop(tname).GetRootLayer().Save()
        return tname

    def close(self) -> None:
        for ts in self.open.values():
            ts.GetRootLayer().Save()
        self.open.clear()


def _author_building(stage: Usd.Stage, rec: BuildingRecord, name: str, origin: np.ndarray,
                     tile_layers: _TileLayers | None, k: int) -> Sdf.Path:
    bpath = Sdf.Path("/City/Buildings").AppendChild(name)
    xf = UsdGeom.Xform.Define(stage, bpath)
    xf.AddTranslateOp(UsdGeom.XformOp.PrecisionDouble).Set(Gf.Vec3d(*map(float, origin)))
    _author_program(xf.GetPrim(), rec)
    if rec.has_geometry:
        if tile_layers is None:
            _author_mesh(stage, bpath.AppendChild(name), rec, origin)
        else:
            tname = tile_layers.author(k, rec, name, origin)
            xf.GetPrim().GetPayloads().AddPayload(Sdf.Payload(f"./tiles/{tname}.usdc", Sdf.Path("/").AppendChild(name)))
    return bpath


_SCOPE_OPEN = '    def Scope "Buildings"\n    {\n'
_SCOPE_CLOSE = "    }\n}\n\n"


def _scope_body(text: str) -> str:
    """What an exported ``.usda`` root layer holds inside ``/City/Buildings``."""
    i = text.index(_SCOPE_OPEN) + len(_SCOPE_OPEN)
    if not text.endswith(_SCOPE_CLOSE):
        raise RuntimeError("unexpected .usda layout: the Buildings scope is not the city's last prim")
    return text[i:len(text) - len(_SCOPE_CLOSE)]


def _usda_chunks(records, meta: CityMeta, path: Path, summary: CitySummary, tiles: bool, city_origin):
    """The root ``.usda`` text, one building at a time: each building prim is authored alone in a
    scratch in-memory stage (payloads not loaded), exported, cut out of its ``Buildings`` scope
    and appended; the text equals the whole stage's export (prims are written in authoring order,
    one blank line apart, each independent of its siblings)."""
    head_stage = Usd.Stage.CreateInMemory(load=Usd.Stage.LoadNone)
    UsdGeom.SetStageUpAxis(head_stage, UsdGeom.Tokens.z)
    UsdGeom.SetStageMetersPerUnit(head_stage, 1.0)
    _city_skeleton(head_stage, meta, city_origin)
    text = head_stage.GetRootLayer().ExportToString()
    empty = '    def Scope "Buildings"\n    {\n    }\n}\n\n'
    if not text.endswith(empty):
        raise RuntimeError("unexpected .usda layout of the empty city")
    yield text[:len(text) - len(empty)] + _SCOPE_OPEN
    scratch = Usd.Stage.CreateInMemory(load=Usd.Stage.LoadNone)
    UsdGeom.Scope.Define(scratch, "/City/Buildings")
    tile_layers = _TileLayers(path.parent / "tiles", summary) if tiles else None
    taken: set[str] = set()
    try:
        for k, rec in enumerate(records):
            name = prim_name(rec.id, taken)
            bpath = _author_building(scratch, rec, name, building_origin(rec), tile_layers, k)
            yield ("\n" if k else "") + _scope_body(scratch.GetRootLayer().ExportToString())
            scratch.RemovePrim(bpath)
    finally:
        if tile_layers is not None:
            tile_layers.close()
    yield _SCOPE_CLOSE


def write_usd(records: list[BuildingRecord], meta: CityMeta, path, tiles: bool | None = None, *,
              summary: CitySummary | None = None) -> Path:
    """Write the city stage ``path`` (``.usda`` or ``.usdc``). ``tiles``: put meshes in per-tile
    payload layers under ``<path's folder>/tiles/`` (default: when any record names a tile).

    A ``.usda`` root is written one building at a time (:func:`_usda_chunks`), each tile layer
    saved when its last building is in; a ``.usdc`` root (one binary file written whole) is
    authored as one stage, its buildings' prims in memory until it is saved."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    records, summary, spool = prepared(records, summary, path.parent)
    try:
        if tiles is None:
            tiles = summary.any_tile
        city_origin = summary.usd_origin if summary.usd_origin is not None else np.zeros(3)
        if path.suffix.lower() == ".usda":
            if path.exists():
                path.unlink()
            tmp = path.with_name(path.name + ".part")
            with open(tmp, "w", encoding="utf-8") as f:
                for chunk in _usda_chunks(records, meta, path, summary, tiles, city_origin):
                    f.write(chunk)
            tmp.replace(path)
            return path
        stage = _new_stage(path)
        _city_skeleton(stage, meta, city_origin)
        tile_layers = _TileLayers(path.parent / "tiles", summary) if tiles else None
        taken: set[str] = set()
        for k, rec in enumerate(records):
            _author_building(stage, rec, prim_name(rec.id, taken), building_origin(rec), tile_layers, k)
        if tile_layers is not None:
            tile_layers.close()
        stage.GetRootLayer().Save()
        return path
    finally:
        if spool is not None:
            spool.close()


def validate_stage(stage_or_path) -> list:
    """Run every registered ``pxr.UsdValidation`` validator on the stage (payloads loaded) and
    return the errors (an empty list for a valid stage)."""
    from pxr import UsdValidation

    stage = stage_or_path if isinstance(stage_or_path, Usd.Stage) else Usd.Stage.Open(str(stage_or_path), Usd.Stage.LoadAll)
    reg = UsdValidation.ValidationRegistry()
    ctx = UsdValidation.ValidationContext(reg.GetOrLoadAllValidators())
    return list(ctx.Validate(stage))
