"""``RunOptions``: the one declaration of what ``arcpro run`` accepts.

Every option is a field of one frozen dataclass with its default, a help text and its validation;
the CLI flags (:func:`add_run_arguments`), the TOML/JSON config keys (:func:`load_config_file`),
the resolved configuration written into ``report.json`` and the options table of docs/run.md
(:func:`options_markdown`) are all derived from it, so they cannot drift apart. Precedence:
defaults < config file < command-line flags.
"""
from __future__ import annotations

import argparse
import dataclasses
import hashlib
import json
import math
import os
import tempfile
from dataclasses import dataclass, field, fields
from pathlib import Path
from typing import Any, Mapping

DECODINGS = ("greedy", "beam", "sample")
DEFAULT_FORMATS = ("cityjson", "usd", "gpkg")
AUTO_FOOTPRINTS = "auto"  # --footprints auto: derived from the cloud (tiling/autofoot.py)
AUTO_FOOTPRINTS_FILE = "footprints_auto.gpkg"
MAX_ROOF_FIT_PARTS = 16  # the parts search stops where a cut gains too little; this bounds its time


class RunConfigError(ValueError):
    """A bad option value or config file: raised before any data is read (exit code 2)."""


def _opt(default, help: str, *, kind: str = "scalar", group: str = "run", hashed: bool = True, metavar=None):
    """A declared option. ``kind``: scalar | paths | csv | classes | flag; ``hashed``: whether it
    changes the per-building results (and so must match when a run is resumed)."""
    meta = {"help": help, "kind": kind, "group": group, "hashed": hashed, "metavar": metavar}
    if isinstance(default, (list, dict)):
        return field(default_factory=lambda: default, metadata=meta)
    return field(default=default, metadata=meta)


@dataclass(frozen=True)
class RunOptions:
    # --- inputs and outputs ---------------------------------------------------------------------
    points: tuple[str, ...] = _opt((), "point cloud files (LAS/LAZ, PLY, PCD, XYZ); several files form one cloud",
                                   kind="paths", group="input", metavar="FILE")
    footprints: str | None = _opt(None, "footprint file (GeoPackage, GeoJSON, Shapefile, GeoParquet, SQLite, "
                                  "OpenStreetMap .osm.pbf/.osm), or 'auto': derive them from the cloud (written to "
                                  "DIR/footprints_auto.gpkg)", group="input", metavar="FILE")
    out: str | None = _opt(None, "run directory (created; rerunning the same command resumes it)",
                           group="input", hashed=False, metavar="DIR")
    points_crs: str | None = _opt(None, "CRS of the points when the files have none, e.g. EPSG:28992",
                                  group="input", metavar="CRS")
    footprints_crs: str | None = _opt(None, "CRS of the footprints when the file has none", group="input",
                                      metavar="CRS")
    id_field: str | None = _opt(None, "footprint id attribute (default: auto-detected)", group="input",
                                metavar="NAME")
    footprint_layer: str | None = _opt(None, "layer of a multi-layer footprint file", group="input",
                                       metavar="NAME")
    formats: tuple[str, ...] = _opt(DEFAULT_FORMATS, "output formats, comma-separated: cityjson, cityjsonseq, "
                                    "citygml, usd, gpkg, parquet, glb, obj, 3dtiles, or all", kind="csv", group="input",
                                    hashed=False, metavar="LIST")
    # --- model ----------------------------------------------------------------------------------
    model: str | None = _opt(None, "model checkpoint (.safetensors); default: the shipped model", group="model",
                             metavar="PATH")
    device: str = _opt("cpu", "torch device for the model, e.g. cpu or cuda", group="model", hashed=False)
    decoding: str = _opt("greedy", "decoding strategy: greedy, beam or sample", group="model")
    beam_size: int = _opt(4, "beams for --decoding beam", group="model")
    refine: bool = _opt(False, "continuous refinement: fit heights and vertices to the points by gradient descent "
                        "after decoding (kept only when the fit improves; about 8x slower per building)", kind="flag",
                        group="model")
    candidates: int = _opt(1, "best-of-K: decode K candidates (beams or samples; needs --decoding beam or sample) "
                           "and keep the one that fits the building's points best", group="model")
    seed: int = _opt(0, "random seed (sampling decoder; recorded in the report)", group="model")
    batch_points: int = _opt(200_000, "points per model batch: buildings are gathered into batches of about "
                             "this many points (part of the configuration: batching changes floating-point sums)",
                             group="model")
    batch_buildings: int = _opt(16, "most buildings per model batch: a batch is also a worker's unit of work, so "
                                "small batches keep every worker busy to the end of a small job (part of the "
                                "configuration, as batch_points is)", group="model")
    # --- the per-building pass ------------------------------------------------------------------
    min_points: int = _opt(1, "buildings with fewer selected points are skipped (too_few_points); the footprint "
                           "carries the outline, so one point gives a height (the LOD1 extrusion) and three a "
                           "fitted roof",
                           group="building")
    footprint_prior: bool = _opt(True, "use the footprint: snap or replace the predicted root outline by the "
                                 "simplified footprint where they agree (see docs/run.md)", kind="flag",
                                 group="building")
    prior_iou: float = _opt(0.6, "footprint prior: replace the root contour when its IoU with the footprint is "
                            "at least this", group="building")
    prior_snap_m: float = _opt(1.0, "footprint prior: snap root vertices to the footprint within this distance",
                               group="building")
    height_refit: bool = _opt(True, "refit the heights of the model's program to the building's points: each "
                              "layer's eave height and roof rise fitted to the points over the part of it no child "
                              "covers (arcpro_geo/refine/heights.py), also with the part of the footprint the "
                              "program's roots leave uncovered added as roots (where that is 10 percent or more of "
                              "it); the refitted or the decoded program is kept, whichever fits the points better",
                              kind="flag", group="building")
    fit_vs_lod1: bool = _opt(True, "a building is ok only where its program fits its points at least as well as "
                             "the footprint LOD1 extrusion; elsewhere the extrusion is kept (degraded, "
                             "lod1_fits_better). Off: only the fixed fallback_rmse_m rule", kind="flag",
                             group="building")
    fallback_rmse_m: float = _opt(1.5, "with --no-fit-vs-lod1: a prediction whose fit RMSE exceeds this and is "
                                  "worse than the footprint LOD1 extrusion is replaced by it (degraded, poor_fit)",
                                  group="building")
    lod1_percentile: float = _opt(70.0, "roof-height percentile of the LOD1 extrusion (3dfier's default)",
                                  group="building")
    roof_fit: bool = _opt(True, "also fit a learning-free candidate to each building: its footprint split into "
                          "up to roof_fit_parts parts, each with the roof primitive that fits its points best; "
                          "the better-fitting of it and the model's program is kept", kind="flag",
                          group="building")
    roof_fit_parts: int = _opt(6, "most parts of the fitted candidate: 1 = one roof on the whole footprint; more "
                               "splits the footprint by straight cuts where the roof changes (terraces, annexes, "
                               "eave steps; a cut must lower the robust height cost by at least 8 percent and leave each part 3 points, 2 m2 and 1 m of width)", group="building")
    model_skip_rmse_m: float = _opt(0.3, "the model is not asked for a building whose fitted roof already fits its "
                                    "points to this RMSE (m) or better: on Delft (dense and thinned) and the demo "
                                    "city it never beat such a fit. 0 asks it for every building", group="building")
    footprint_tags: bool = _opt(True, "buildings the cloud does not show (no or too few points) are modelled from "
                                "their footprint's OpenStreetMap tags where these give a height (height, "
                                "building:levels, roof:shape/height/levels/angle/orientation/direction): degraded, "
                                "source osm_tags", kind="flag", group="building")
    neighbour_heights: bool = _opt(True, "buildings the cloud does not show (no or too few points) and their OSM "
                                   "tags do not model are extruded to the median roof height of the modelled "
                                   "buildings within neighbour_m of their footprint: degraded, source neighbours",
                                   kind="flag", group="building")
    neighbour_m: float = _opt(2.0, "how far (m) from a footprint the buildings that lend it their height may lie",
                              group="building")
    # --- tiling ---------------------------------------------------------------------------------
    buffer_m: float = _opt(0.0, "points this far outside a footprint still belong to it", group="tiling")
    classes: tuple[int, ...] | None = _opt(None, "LAS building classes, e.g. 6 (default auto: class 6 if "
                                           "present, else a height rule; 'none' = always the height rule)",
                                           kind="classes", group="tiling", metavar="LIST")
    ground_classes: tuple[int, ...] = _opt((2,), "LAS ground classes", kind="classes", group="tiling",
                                           metavar="LIST")
    ground_model: str = _opt("auto", "ground: auto (the ground classes around each footprint where the cloud has "
                             "them, else a terrain model by the cloth simulation filter), ring, csf or classes",
                             group="tiling")
    vegetation: bool = _opt(True, "without building classes: leave out points over cells the terrain model calls "
                            "vegetation", kind="flag", group="tiling")
    tile_size_m: float = _opt(250.0, "tile grid cell size: the unit of locality", group="tiling")
    chunk_size: int = _opt(1_000_000, "points read per chunk (bounds the reader's memory)", group="tiling",
                           hashed=False)
    group_points: int = _opt(2_000_000, "points the tiling holds at once (estimated): the footprints go in groups "
                             "of whole tiles, each group one more pass over the files; 0 = one group, one pass "
                             "(fastest, memory grows with the city)", group="tiling", hashed=False)
    # --- engine ---------------------------------------------------------------------------------
    workers: int = _opt(1, "worker processes: 1 = in-process, N > 1 = a local process pool", group="engine",
                        hashed=False)
    scheduler: str | None = _opt(None, "Dask scheduler address tcp://HOST:PORT: run on that cluster",
                                 group="engine", hashed=False, metavar="ADDR")
    quiet: bool = _opt(False, "no progress bars and no summary", kind="flag", group="engine", hashed=False)
    progress: str = _opt("bar", "progress on stderr: bar (bars with ETA), json (one JSON event a line, for programs "
                         "that drive arcpro such as the QGIS plugin; written even with --quiet) or none",
                         group="engine", hashed=False)

    def __post_init__(self) -> None:
        for f in fields(self):
            object.__setattr__(self, f.name, _coerce(f, getattr(self, f.name)))
        self._validate()

    def _validate(self) -> None:
        if not self.points:
            _fail("points", "at least one point file is required (--points FILE ...)")
        if not self.footprints:
            _fail("footprints", "a footprint file is required (--footprints FILE), or --footprints auto to derive "
                  "them from the cloud")
        if not self.out:
            _fail("out", "a run directory is required (--out DIR)")
        try:
            check_decoding(self.decoding, self.candidates, self.beam_size)
        except _DecodingError as e:
            _fail(e.option, str(e))
        for name in ("beam_size", "candidates", "batch_points", "batch_buildings", "workers", "chunk_size"):
            if getattr(self, name) < 1:
                _fail(name, f"must be >= 1, got {getattr(self, name)}")
        if self.group_points < 0:
            _fail("group_points", f"must be >= 0 (0 = one group), got {self.group_points}")
        if self.min_points < 1:
            _fail("min_points", f"must be >= 1, got {self.min_points}")
        for name in ("prior_snap_m", "buffer_m", "fallback_rmse_m"):
            if not (math.isfinite(getattr(self, name)) and getattr(self, name) >= 0):
                _fail(name, f"must be a finite number >= 0, got {getattr(self, name)}")
        if not 0.0 < self.prior_iou <= 1.0:
            _fail("prior_iou", f"must be in (0, 1], got {self.prior_iou}")
        if not (math.isfinite(self.model_skip_rmse_m) and self.model_skip_rmse_m >= 0):
            _fail("model_skip_rmse_m", f"must be a finite number >= 0, got {self.model_skip_rmse_m}")
        if not 1 <= self.roof_fit_parts <= MAX_ROOF_FIT_PARTS:
            _fail("roof_fit_parts", f"must be in 1..{MAX_ROOF_FIT_PARTS}, got {self.roof_fit_parts}")
        if not 0.0 <= self.lod1_percentile <= 100.0:
            _fail("lod1_percentile", f"must be in [0, 100], got {self.lod1_percentile}")
        from .progress import PROGRESS_MODES

        if self.progress not in PROGRESS_MODES:
            _fail("progress", f"must be one of {', '.join(PROGRESS_MODES)}, got {self.progress!r}")
        if self.scheduler is not None and not self.scheduler.startswith(("tcp://", "tls://", "inproc://")):
            _fail("scheduler", f"must be an address like tcp://HOST:PORT, got {self.scheduler!r}")
        from arcpro_geo.export.write import parse_formats

        try:
            object.__setattr__(self, "formats", tuple(parse_formats(list(self.formats))))
        except ValueError as e:
            _fail("formats", str(e))
        self.tiling_options()  # the tiling stage validates its own options (CRS spellings, ...)

    # --- derived views ----------------------------------------------------------------------------
    @property
    def auto_footprints(self) -> bool:
        return self.footprints == AUTO_FOOTPRINTS

    def tiling_options(self):
        from arcpro_geo.tiling import TilingConfigError, TilingOptions

        try:
            return TilingOptions(buffer_m=self.buffer_m, classes=self.classes, ground_classes=self.ground_classes,
                                 tile_size_m=self.tile_size_m, chunk_size=self.chunk_size, min_points=self.min_points,
                                 points_crs=self.points_crs, footprints_crs=self.footprints_crs,
                                 id_field=self.id_field, layer=self.footprint_layer,
                                 ground_model=self.ground_model, vegetation=self.vegetation,
                                 group_points=self.group_points)
        except TilingConfigError as e:
            raise RunConfigError(str(e)) from e

    def to_dict(self) -> dict[str, Any]:
        return {f.name: (list(v) if isinstance(v := getattr(self, f.name), tuple) else v) for f in fields(self)}

    def replace(self, **changes) -> "RunOptions":
        unknown = sorted(set(changes) - {f.name for f in fields(self)})
        if unknown:
            raise RunConfigError(f"unknown option(s) {unknown}")
        return dataclasses.replace(self, **changes)

    def config_hash(self, model_hash: str) -> str:
        """Hash of everything that changes a building's result (inputs, model, pass options);
        engine, output and display options are left out, so a run may resume with other ones."""
        d = {f.name: getattr(self, f.name) for f in fields(self) if f.metadata["hashed"]}
        d["points"] = [os.path.abspath(p) for p in self.points]
        d["footprints"] = self.footprints if self.auto_footprints else os.path.abspath(self.footprints)
        d["model"] = model_hash
        text = json.dumps(d, sort_keys=True, default=list)
        return hashlib.sha256(text.encode()).hexdigest()[:16]


class _DecodingError(ValueError):
    def __init__(self, option: str, message: str):
        super().__init__(message)
        self.option = option


def check_decoding(decoding: str, candidates: int, beam_size: int | None) -> None:
    """The decoding rules every command shares (``run``, ``predict``): raises ValueError."""
    if decoding not in DECODINGS:
        raise _DecodingError("decoding", f"must be one of {', '.join(DECODINGS)}, got {decoding!r}")
    if candidates < 1:
        raise _DecodingError("candidates", f"must be >= 1, got {candidates}")
    if candidates > 1 and decoding == "greedy":
        raise _DecodingError("candidates", "best-of-K needs --decoding beam or sample (greedy gives one candidate)")
    if beam_size is not None and decoding == "beam" and beam_size < candidates:
        raise _DecodingError("beam_size", f"must be at least --candidates ({candidates})")


def _fail(name: str, message: str):
    raise RunConfigError(f"option {name!r} ({_flag(name)}): {message}")


def _flag(name: str) -> str:
    return "--" + name.replace("_", "-")


def _coerce(f: dataclasses.Field, v: Any) -> Any:
    """Values from TOML/JSON/argparse -> the declared type (lists -> tuples, ints -> floats)."""
    kind, name = f.metadata["kind"], f.name
    if v is None:
        return None
    try:
        if kind == "paths":
            v = [v] if isinstance(v, (str, os.PathLike)) else list(v)
            return tuple(os.fspath(p) for p in v)
        if kind == "csv":
            items = v.split(",") if isinstance(v, str) else list(v)
            return tuple(s.strip() for s in items if str(s).strip())
        if kind == "classes":
            if isinstance(v, str):
                if v.strip().lower() in ("auto", ""):
                    return None
                if v.strip().lower() == "none":
                    return ()
                v = [int(s) for s in v.split(",") if s.strip()]
            v = [v] if isinstance(v, int) else v
            out = tuple(int(c) for c in v)
            if any(not 0 <= c <= 255 for c in out):
                raise ValueError("LAS classes are 0-255")
            return out
        if kind == "flag":
            if not isinstance(v, bool):
                raise ValueError("must be true or false")
            return v
        default = f.default
        if isinstance(default, bool):
            raise ValueError("must be true or false")
        if isinstance(default, int):
            if isinstance(v, bool) or (isinstance(v, float) and not v.is_integer()):
                raise ValueError("must be an integer")
            return int(v)
        if isinstance(default, float):
            if isinstance(v, bool):
                raise ValueError("must be a number")
            return float(v)
        if isinstance(v, os.PathLike):
            return os.fspath(v)
        if not isinstance(v, str):
            raise ValueError("must be a string")
        return v
    except (TypeError, ValueError) as e:
        raise RunConfigError(f"option {name!r} ({_flag(name)}): {e} (got {v!r})") from e


# --- sources: config files and the command line ---------------------------------------------------
def load_config_file(path) -> dict[str, Any]:
    """A TOML or JSON job file -> option values. Keys are option names (``-`` or ``_``), at the top
    level or under a ``[run]`` table; relative paths are taken relative to the file."""
    path = Path(path)
    if not path.is_file():
        raise RunConfigError(f"config file not found: {path}")
    try:
        if path.suffix.lower() == ".json":
            doc = json.loads(path.read_text(encoding="utf-8"))
        else:
            import tomllib

            doc = tomllib.loads(path.read_text(encoding="utf-8"))
    except (ValueError, UnicodeDecodeError) as e:  # tomllib.TOMLDecodeError and JSONDecodeError are ValueErrors
        raise RunConfigError(f"{path}: not a valid {'JSON' if path.suffix.lower() == '.json' else 'TOML'} file: {e}") from e
    if not isinstance(doc, dict):
        raise RunConfigError(f"{path}: the top level must be a table/object of options")
    if isinstance(doc.get("run"), dict):
        doc = doc["run"]
    known = {f.name: f for f in fields(RunOptions)}
    out: dict[str, Any] = {}
    for key, value in doc.items():
        name = key.replace("-", "_")
        if name not in known:
            raise RunConfigError(f"{path}: unknown option {key!r}; known options: {', '.join(sorted(known))}")
        out[name] = _relative_to(path.parent, known[name], value, path)
    return out


def _relative_to(base: Path, f: dataclasses.Field, value, path: Path):
    if f.name not in ("points", "footprints", "out", "model") or value is None or (
            f.name == "footprints" and value == AUTO_FOOTPRINTS):
        return value
    many = f.metadata["kind"] == "paths"
    items = value if isinstance(value, list) and many else [value]
    for v in items:
        if not isinstance(v, str):
            want = "a path (string) or a list of paths" if many else "a path (string)"
            raise RunConfigError(f"{path}: option {f.name!r} must be {want}, got {type(v).__name__} {v!r}")
    rel = lambda p: p if os.path.isabs(p) else os.fspath(base / p)
    return [rel(p) for p in items] if isinstance(value, list) else rel(value)


def check_out_dir(out) -> None:
    """The run directory must be a directory we can write (or creatable in one): checked before
    any data is read, by trying, since permission bits say nothing for root or on read-only mounts."""
    out = Path(out)
    if out.exists() and not out.is_dir():
        _fail("out", f"{out} exists and is not a directory")
    probe_in = out
    while not probe_in.exists():
        if probe_in.parent == probe_in:
            break
        probe_in = probe_in.parent
    if not probe_in.is_dir():
        _fail("out", f"{probe_in} is not a directory, so {out} cannot be created")
    try:
        tempfile.TemporaryDirectory(prefix=".arcpro-write-test-", dir=probe_in).cleanup()
    except OSError as e:
        what = "is not writable" if probe_in == out else f"cannot be created: {probe_in} is not writable"
        _fail("out", f"{out} {what} ({e.strerror or e})")


def add_run_arguments(parser: argparse.ArgumentParser) -> None:
    """One flag per declared option; values default to SUPPRESS so only given flags override."""
    groups: dict[str, argparse._ArgumentGroup] = {}
    for f in fields(RunOptions):
        m = f.metadata
        g = groups.setdefault(m["group"], parser.add_argument_group(f"{m['group']} options"))
        default = f.default if f.default is not dataclasses.MISSING else f.default_factory()
        shown = ",".join(map(str, default)) if isinstance(default, tuple) else default
        help_text = m["help"] + ("" if default in (None, ()) else f" (default: {shown})")
        kw: dict[str, Any] = {"default": argparse.SUPPRESS, "help": help_text, "dest": f.name}
        if m["metavar"]:
            kw["metavar"] = m["metavar"]
        if m["kind"] == "paths":
            g.add_argument(_flag(f.name), nargs="+", **kw)
        elif m["kind"] == "flag":
            g.add_argument(_flag(f.name), action=argparse.BooleanOptionalAction, **kw)
        elif isinstance(default, bool):
            g.add_argument(_flag(f.name), action=argparse.BooleanOptionalAction, **kw)
        else:
            typ = type(default) if isinstance(default, (int, float)) and not isinstance(default, bool) else str
            g.add_argument(_flag(f.name), type=typ, **kw)


def resolve_options(cli: Mapping[str, Any], config_path=None, **overrides) -> RunOptions:
    """Defaults < config file < ``cli`` values (only the flags given) < ``overrides``."""
    values: dict[str, Any] = {}
    if config_path is not None:
        values.update(load_config_file(config_path))
    known = {f.name for f in fields(RunOptions)}
    values.update({k: v for k, v in cli.items() if k in known})
    values.update(overrides)
    return RunOptions(**values)


def options_markdown() -> str:
    """The options table of docs/run.md, generated from the declaration."""
    rows = ["| option (CLI flag / config key) | default | changes results | meaning |", "|---|---|---|---|"]
    for f in fields(RunOptions):
        default = f.default if f.default is not dataclasses.MISSING else f.default_factory()
        shown = ",".join(map(str, default)) if isinstance(default, tuple) else default
        rows.append(f"| `{_flag(f.name)}` / `{f.name}` | `{shown}` | {'yes' if f.metadata['hashed'] else 'no'} | "
                    f"{f.metadata['help']} |")
    return "\n".join(rows)
