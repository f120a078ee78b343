"""The built-in demo city: a small synthetic town written as real GIS files, with known answers.

``make_demo_city(out_dir)`` lays out a jittered street grid (with one oblique avenue when the town
is at least two blocks wide), places buildings from the synthesiser along the streets inside the
blocks (rotated to face the street, set back from it, never overlapping, with a gap), puts them on
a smooth NAP-like terrain (0-6 m) in EPSG:28992 near Delft, and scans the town like an airborne
LiDAR survey (flight strips along x with a forward- and a backward-looking channel):

- roofs get the nominal density (``roof_density_m2``); a wall gets ``rho * max(0, n.r) / r_z`` per
  channel, i.e. only walls that face the sensor, sparsely (tan of the scan angle), a sloped roof
  per horizontal m²; only the outer surface is sampled (layer solids, prisms with their pitched
  roofs, minus what lies inside another solid: the surface the compiler makes, checked against it
  in the tests, without paying for a boolean union per building), so a roof under a higher layer
  gets no points;
- ground (class 2) everywhere outside buildings, street and yard trees (class 5, multiple
  returns), parked cars (class 1), a few high and low outliers (class 7), building points class 6,
  a few cm of noise; points are stored in acquisition order (GPS time) as real files are.

Hard cases, so the batch job meets what real registers and scans hold (listed in ``city.json``):

- ``no_points``: 1-2 buildings whose construction started after the survey: the footprint is in
  the register (status "under construction"), but the scan saw a water-filled building pit, which
  gives no returns at all. ``truth.jsonl`` holds the planned building.
- ``tiny_shed``: a 2-3 m garden shed in a backyard under a tree, which got only a few points.
- ``tile_border``: a building that the boundary between the two LAZ tiles cuts in two.

Files written to ``out_dir``: ``points_1.laz`` and ``points_2.laz`` (LAS 1.4, point format 6,
mm scales, a WKT CRS record; one file with ``tiles=1``), ``footprints.gpkg`` (layer
``footprints``: ``id``, ``status``, ``year_built``, ``area_m2``), ``truth.jsonl`` (one line per
footprint: ``id``, ``case``, ``mode``, ``program`` in the core's JSON form, world coordinates) and
``city.json`` (the manifest). Everything is deterministic per seed; the LAZ files are
byte-identical for the same seed, options and synthesiser version. Every truth program passes
``check_program``; the building count includes the hard cases.

The layout (terrain, streets, plots, hard cases) is in :mod:`.city_layout`, the scan and the file
writers in :mod:`.city_scan`; this module holds the public API and ties the stages together.
"""
from __future__ import annotations

import json
import logging
import time
from dataclasses import dataclass, field, fields
from pathlib import Path

import numpy as np

from ..dsl import Program, program_from_json
from .config import SynthConfig
from .city_layout import _assign_cases, _layout, _Terrain
from .city_scan import CRS, FOOTPRINTS_LAYER, _scan, _scan_attributes, _write_footprints, _write_tiles, _write_truth

# internals the tests reach through this module (``city._Building`` and the like)
from .city_layout import _Building, _footprint  # noqa: F401
from .city_scan import _SURVEY_DATE, _building_points  # noqa: F401

CASES = ("normal", "no_points", "tiny_shed", "tile_border")
log = logging.getLogger(__name__)
_STREAMS = ("layout", "programs", "cases", "clutter", "scan", "noise")


def _city_synth() -> SynthConfig:
    return SynthConfig(footprint_size_m=(8.0, 40.0), total_height_m=(3.0, 20.0), max_layers=8)


@dataclass(frozen=True)
class CityConfig:
    """Layout and survey parameters (metres, points per m², degrees)."""

    origin_xy_m: tuple[float, float] = (85000.0, 447000.0)  # south-west corner, RD New
    block_pitch_m: tuple[float, float] = (85.0, 120.0)  # street axis to street axis
    street_width_m: tuple[float, float] = (12.0, 20.0)
    node_jitter_m: float = 5.0  # street crossings moved by up to this much: kinked streets
    avenue_width_m: float = 22.0
    setback_m: tuple[float, float] = (0.5, 4.0)  # footprint to street edge of the block
    gap_m: tuple[float, float] = (1.5, 5.0)  # between neighbouring footprints
    max_depth_frac: float = 0.4  # footprint depth / block's shorter side (leaves a backyard)
    terrain_m: tuple[float, float] = (0.0, 6.0)
    roof_density_m2: float = 12.0
    ground_density_m2: float = 5.0
    flight_height_m: float = 450.0
    strip_spacing_m: float = 320.0
    look_angle_deg: float = 8.0  # forward/backward tilt of the two scanner channels
    z_noise_m: float = 0.04
    xy_noise_m: float = 0.03
    street_trees_per_100m: float = 3.0
    cars_per_100m: float = 2.5
    outlier_fraction: float = 2e-4
    shed_density_fraction: float = 0.12  # the shed is mostly hidden under its tree
    tiles: int = 2
    hard_cases: bool = True
    synth: SynthConfig = field(default_factory=_city_synth)

    def __post_init__(self) -> None:
        if self.tiles not in (1, 2):
            raise ValueError(f"tiles must be 1 or 2, got {self.tiles}")
        for name in ("roof_density_m2", "ground_density_m2", "flight_height_m", "strip_spacing_m"):
            if not getattr(self, name) > 0:
                raise ValueError(f"{name} must be > 0, got {getattr(self, name)}")
        if not 0 < self.max_depth_frac <= 0.5:
            raise ValueError(f"max_depth_frac must be in (0, 0.5], got {self.max_depth_frac}")


@dataclass(frozen=True)
class DemoCity:
    """What :func:`make_demo_city` wrote (paths are absolute)."""

    out_dir: Path
    laz_paths: tuple[Path, ...]
    footprints_path: Path
    footprints_layer: str
    truth_path: Path
    manifest_path: Path
    crs: str
    seed: int
    n_buildings: int
    n_points: int
    points_by_class: tuple[tuple[int, int], ...]  # (LAS class, count), ascending class
    bounds_xy: tuple[float, float, float, float]  # of the point cloud
    tile_split_x: float | None  # x of the boundary between the two tiles
    hard_cases: tuple[tuple[str, tuple[str, ...]], ...]  # (case, building ids)
    ids: tuple[str, ...]

    def case_ids(self, case: str) -> tuple[str, ...]:
        return dict(self.hard_cases).get(case, ())


@dataclass(frozen=True)
class TruthBuilding:
    id: str
    case: str
    mode: str
    program: Program


def read_truth(path) -> tuple[TruthBuilding, ...]:
    """The true programs of a demo city (``truth.jsonl``), in file order."""
    out = []
    with open(path, encoding="utf-8") as f:
        for i, line in enumerate(f, start=1):
            if line.strip():
                d = json.loads(line)
                try:
                    out.append(TruthBuilding(d["id"], d["case"], d["mode"], program_from_json(d["program"])))
                except (KeyError, ValueError) as e:
                    raise ValueError(f"{path}, line {i}: not a truth record: {e}") from e
    return tuple(out)


# --- the entry point -------------------------------------------------------------------------------
def make_demo_city(out_dir, n_buildings: int = 60, seed: int = 0, *, config: CityConfig | None = None,
                   footprint_bank: tuple[str, ...] = ()) -> DemoCity:
    """Synthesise, scan and write a demo city of ``n_buildings`` footprints into ``out_dir``.

    ``footprint_bank`` (vector files of real outlines, e.g. ``../shared/data/footprints/*.gpkg``)
    makes half the root contours real ones. Raises ValueError for bad arguments.
    """
    cfg = config or CityConfig()
    if footprint_bank:
        cfg = CityConfig(**{**{f.name: getattr(cfg, f.name) for f in fields(cfg)},
                            "synth": cfg.synth.with_(footprint_paths=tuple(map(str, footprint_bank)))})
    if n_buildings < (6 if cfg.hard_cases else 1):
        raise ValueError(f"n_buildings must be >= {6 if cfg.hard_cases else 1} (hard cases need room), got {n_buildings}")
    out = Path(out_dir).absolute()
    out.mkdir(parents=True, exist_ok=True)
    rngs = {name: np.random.default_rng(s) for name, s in zip(_STREAMS, np.random.SeedSequence(seed).spawn(len(_STREAMS)))}
    t0 = time.perf_counter()
    terrain = _Terrain(rngs["layout"], cfg)
    blocks, area, segments, buildings = _layout(n_buildings, rngs, cfg, terrain)
    split = _assign_cases(buildings, cfg, rngs["cases"])
    t1 = time.perf_counter()
    xyz, cls, ret, nret, is_wall, y_first, nrng = _scan(blocks, area, segments, buildings, terrain, rngs, cfg)
    extra = _scan_attributes(xyz, cls, is_wall, y_first, nrng, cfg)
    t2 = time.perf_counter()
    laz_paths = _write_tiles(out, xyz, cls, ret, nret, extra, split, cfg.tiles)
    _write_footprints(out / "footprints.gpkg", buildings, rngs["cases"])
    _write_truth(out / "truth.jsonl", buildings)
    classes, counts = np.unique(cls, return_counts=True)
    bounds = tuple(round(float(v), 3) for v in (*xyz[:, :2].min(axis=0), *xyz[:, :2].max(axis=0)))
    hard = tuple((c, tuple(b.id for b in buildings if b.case == c)) for c in CASES[1:] if any(b.case == c for b in buildings))
    city = DemoCity(out, laz_paths, out / "footprints.gpkg", FOOTPRINTS_LAYER, out / "truth.jsonl",
                    out / "city.json", CRS, int(seed), len(buildings), int(len(xyz)),
                    tuple((int(c), int(n)) for c, n in zip(classes, counts)), bounds, split, hard,
                    tuple(b.id for b in buildings))
    _write_manifest(city, buildings, cfg)
    log.info("demo city: %d buildings, %d points; layout %.2f s, scan %.2f s, write %.2f s",
             len(buildings), len(xyz), t1 - t0, t2 - t1, time.perf_counter() - t2)
    return city


def _write_manifest(city: DemoCity, buildings, cfg: CityConfig) -> None:
    zs = [b.program.ground_z for b in buildings]
    doc = {
        "kind": "arcpro-geo demo city",
        "seed": city.seed,
        "crs": city.crs,
        "n_buildings": city.n_buildings,
        "n_points": city.n_points,
        "points_by_class": {str(c): n for c, n in city.points_by_class},
        "bounds_xy": list(city.bounds_xy),
        "ground_z_range": [min(zs), max(zs)],
        "files": {"points": [p.name for p in city.laz_paths], "footprints": city.footprints_path.name,
                  "footprints_layer": city.footprints_layer, "truth": city.truth_path.name},
        "tile_split_x": city.tile_split_x,
        "hard_cases": {c: list(ids) for c, ids in city.hard_cases},
        "hard_case_notes": {
            "no_points": "construction started after the survey: footprint registered, a water-filled pit, no returns",
            "tiny_shed": "2-3 m garden shed under a tree: only a few points",
            "tile_border": "cut by the boundary between the two LAZ tiles (x = tile_split_x)",
        },
        "modes": {m: sum(b.mode == m for b in buildings) for m in sorted({b.mode for b in buildings})},
        "survey": {k: getattr(cfg, k) for k in ("roof_density_m2", "ground_density_m2", "flight_height_m",
                                                 "strip_spacing_m", "look_angle_deg", "z_noise_m", "xy_noise_m")},
        "classes": {"1": "unclassified (cars)", "2": "ground", "5": "high vegetation", "6": "building", "7": "noise"},
    }
    city.manifest_path.write_text(json.dumps(doc, indent=2) + "\n", encoding="utf-8")


def load_demo_city(out_dir) -> DemoCity:
    """The :class:`DemoCity` of a folder written by :func:`make_demo_city` (from its ``city.json``)."""
    out = Path(out_dir).absolute()
    doc = json.loads((out / "city.json").read_text(encoding="utf-8"))
    files = doc["files"]
    ids = tuple(t.id for t in read_truth(out / files["truth"]))
    return DemoCity(out, tuple(out / p for p in files["points"]), out / files["footprints"], files["footprints_layer"],
                    out / files["truth"], out / "city.json", doc["crs"], int(doc["seed"]), int(doc["n_buildings"]),
                    int(doc["n_points"]), tuple(sorted((int(c), int(n)) for c, n in doc["points_by_class"].items())),
                    tuple(doc["bounds_xy"]), doc["tile_split_x"],
                    tuple((c, tuple(v)) for c, v in doc["hard_cases"].items()), ids)
