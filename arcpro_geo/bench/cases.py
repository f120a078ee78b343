"""Benchmark inputs: every dataset of ``arcpro bench`` as one list of :class:`BenchCase`.

A case is what every method receives (the same points, the same ground height) plus what the
scoring needs (a reference mesh, the true program for synthetic data, a group label for the
table's separate rows). Loaders:

- ``denhaag`` / ``rotterdam``: real LOD2 references, input points by the sparse-sampling protocol
  (:class:`SparseSampling`), groups ``flat`` / ``pitched`` (the DSL has flat layers only, so the
  two are reported apart as well as together); ground height = the reference's lowest ground;
  footprint = the union of the reference's ground surfaces (for ``footprint-lod1`` only).
- ``ahn3``: the real single-building AHN3 clouds; no reference mesh (fit RMSE, #F, R_s only);
  ground = lowest point.
- ``synthetic``: held-out synthetic buildings with the paper's augmentation. Training draws its
  seeds from ``[0, 2**31)`` and validation uses ``2**31 + k``; the benchmark uses
  ``HELD_OUT_SEED_BASE + k`` with ``HELD_OUT_SEED_BASE = 2**31 + 2**30``, a range neither reaches.
  Ground is not given (the model predicts SetGround itself, baselines use the lowest point).
- ``synthetic-4gon`` / ``synthetic-6gon``: single-layer buildings whose footprint has exactly 4 /
  6 vertices (the supplement's Table 3), same seed range, the other seeds of the range skipped.

Synthetic variants for the Figure 6 sweeps pass ``synth_overrides`` (e.g. a fixed point count).
"""
from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from arcpro_geo.dsl import Normalization, Program

HELD_OUT_SEED_BASE = 2 ** 31 + 2 ** 30
DATASETS = ("denhaag", "rotterdam", "ahn3", "synthetic", "synthetic-4gon", "synthetic-6gon")
#: Footprint kinds that can give exactly n vertices, for the n-gon test sets.
NGON_FOOTPRINTS = {4: (("rect", 0.5), ("convex", 0.5)), 6: (("L", 0.5), ("convex", 0.25), ("concave", 0.25))}
MAX_SEED_TRIES_PER_CASE = 200


@dataclass(frozen=True, eq=False)
class BenchCase:
    """One building as every method sees it (points in a local metric frame) and as it is scored."""

    id: str
    points_m: np.ndarray                      # (N, 3) float64 input points, local frame
    group: str                                # table sub-row: flat / pitched / a tree mode / all
    reference: Any = None                     # mesh to compare with (trimesh-like) or None
    ground_z: float | None = None             # ground prior handed to every method, None = none
    truth: Program | None = None              # true program (synthetic data only)
    info: dict = field(default_factory=dict)
    footprint: Any = None                     # shapely polygon in the local frame, or None
    #: the footprints of the buildings around (local frame; empty where none is close), or None where
    #: they are not known: the HD and Chamfer are then also given with the party walls left out
    #: (arcpro_geo.metrics.mesh.mesh_distances)
    neighbours: Any = None

    @property
    def reference_scale(self) -> float:
        """The reference's unit-cube scale (its extent), independent of how the input was
        corrupted: what the sweeps normalise by. The input scale where there is no reference."""
        if self.reference is None:
            return self.scale
        return float(Normalization.from_points(np.asarray(self.reference.vertices)).scale)

    @property
    def scale(self) -> float:
        """The input points' unit-cube scale (what the model's normalisation divides by)."""
        return float(Normalization.from_points(self.points_m).scale)


@dataclass(frozen=True)
class DatasetSpec:
    """How a dataset was built, recorded in every result file."""

    name: str
    limit: int | None
    seed: int
    protocol: dict


def load_cases(name: str, limit: int | None = None, seed: int = 0, data_root=None,
               synth_overrides: dict | None = None) -> tuple[list[BenchCase], DatasetSpec]:
    """The cases of dataset ``name`` (see the module doc) and a description of the protocol."""
    if name not in DATASETS:
        raise ValueError(f"unknown benchmark dataset {name!r}; known: {', '.join(DATASETS)}")
    if limit is not None and limit < 1:
        raise ValueError(f"limit must be >= 1, got {limit}")
    if name in ("denhaag", "rotterdam"):
        return _reference_cases(name, limit, seed, data_root)
    if name == "ahn3":
        return _ahn3_cases(limit, data_root)
    n = limit if limit is not None else 500
    if name == "synthetic":
        return _synthetic_cases(n, seed, synth_overrides or {}, None)
    return _synthetic_cases(n, seed, synth_overrides or {}, int(name.rsplit("-", 1)[1][0]))


def _reference_cases(name, limit, seed, data_root):
    import shapely

    from arcpro_geo.bench.datasets import load_reference_dataset, neighbour_footprints
    from arcpro_geo.metrics.sampling import SparseSampling

    ds = load_reference_dataset(name, data_root=data_root, limit=limit)
    # the neighbours of the first ``limit`` buildings may be any of the dataset's
    around = neighbour_footprints(ds.buildings if limit is None else
                                  load_reference_dataset(name, data_root=data_root).buildings)
    proto = SparseSampling()
    cases = []
    for b in ds.buildings:
        if b.roof_class == "none":
            continue  # nothing an airborne sensor could see from above
        pts = proto.sample_building(b, seed=seed)
        cases.append(BenchCase(b.id, pts, b.roof_class, b.to_trimesh(), b.ground_z,
                               info={"n_points": len(pts)}, footprint=b.footprint(),
                               neighbours=shapely.GeometryCollection() if around.get(b.id) is None else around[b.id]))
    skipped = [(b.id, "no roof surface") for b in ds.buildings if b.roof_class == "none"]
    protocol = {"source": str(ds.path), "sampling": _asdict(proto), "sampling_seed": seed,
                "ground_z": "reference's lowest ground surface",
                "party_walls": "hd_open_unit, chamfer_open_unit: walls facing another building's footprint within 0.3 m "
                               "left out of both surfaces",
                "footprint": "union of the reference's ground surfaces (footprint-lod1 only)", "skipped": list(ds.skipped) + skipped}
    return cases, DatasetSpec(name, limit, seed, protocol)


def _ahn3_cases(limit, data_root):
    from arcpro_geo.bench.datasets import AHN_BUILDINGS, load_building_clouds, shared_data_root

    folder = (Path(data_root) if data_root is not None else shared_data_root()) / AHN_BUILDINGS
    clouds = load_building_clouds(folder, limit=limit)
    cases = [BenchCase(c.name, np.asarray(c.points_m, dtype=np.float64), "all", None, None,
                       info={"n_points": len(c.points_m)}) for c in clouds]
    return cases, DatasetSpec("ahn3", limit, 0, {"source": str(folder), "ground_z": "lowest point",
                                                   "reference": "none (fit to the points only)"})


def synth_config(ngon: int | None = None, **overrides):
    """The held-out synthetic configuration: the paper preset (its augmentation), restricted to
    single-layer buildings with n-gon footprints for the Table 3 sets."""
    from arcpro_geo.synth import preset

    changes = dict(overrides)
    if ngon is not None:
        changes.update(mode_weights=(("single", 1.0),), footprint_weights=NGON_FOOTPRINTS[ngon])
    return preset("paper", **changes)


def _synthetic_cases(n: int, seed: int, overrides: dict, ngon: int | None):
    from arcpro_geo.compiler import compile_program
    from arcpro_geo.synth import make_sample

    cfg = synth_config(ngon, **overrides)
    base = HELD_OUT_SEED_BASE + int(seed) * 10 ** 7
    cases, k, tried = [], 0, 0
    while len(cases) < n:
        if tried > MAX_SEED_TRIES_PER_CASE * (len(cases) + 1):
            raise RuntimeError(f"synthetic {ngon}-gon: too few seeds give {ngon}-vertex footprints")
        s = make_sample(base + k, cfg)
        k += 1
        tried += 1
        if ngon is not None and (len(s.program.layers) != 1 or len(s.program.layers[0].contour) != ngon):
            continue
        model = compile_program(s.program, id=f"synth_{s.seed}")
        cases.append(BenchCase(f"synth_{s.seed}", np.asarray(s.points, dtype=np.float64), "all",
                               model.to_trimesh(), None, s.program, {"n_points": len(s.points), "mode": s.mode}))
    name = "synthetic" if ngon is None else f"synthetic-{ngon}gon"
    protocol = {"seeds": f"{base} .. {base + k - 1} ({k} drawn, {len(cases)} kept)",
                "seed_range": "held out: training uses [0, 2^31), validation 2^31 + k",
                "synth_config": {key: _jsonable(v) for key, v in _asdict(cfg).items()},
                "ground_z": "not given (predicted / lowest point)"}
    return cases, DatasetSpec(name, n, seed, protocol)


def _asdict(obj) -> dict:
    from dataclasses import fields

    return {f.name: getattr(obj, f.name) for f in fields(obj)}


def _jsonable(v):
    if isinstance(v, (tuple, list)):
        return [_jsonable(x) for x in v]
    return v
