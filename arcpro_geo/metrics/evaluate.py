"""One row of the paper's Table 2 for one building and one method, and the table's aggregation.

``score_building`` measures a candidate mesh (or None for a failure) against a reference with
every metric of this package, so the benchmark and the tests compute a row the same way;
``summarise`` averages rows the paper's way: R_s over all buildings, every other column over the
successful ones only.
"""
from __future__ import annotations

from dataclasses import asdict, dataclass
from typing import Any, Sequence

import numpy as np

from arcpro_geo.metrics.fit import point_fit
from arcpro_geo.metrics.lfd import LightFieldDescriptor, descriptor_distance, light_field_descriptor
from arcpro_geo.metrics.mesh import DEFAULT_SAMPLES, mesh_counts, mesh_distances


@dataclass(frozen=True)
class BuildingScore:
    """All Table 2 columns for one successful reconstruction (units in the names)."""

    n_vertices: int
    n_faces: int
    n_planes: int
    hd_m: float
    hd_unit: float
    hd_sq_unit: float
    chamfer_l1_unit: float
    lfd: float
    fit_rmse_m: float
    fit_p90_m: float


def score_building(candidate: Any, reference: Any, points: np.ndarray, scale: float,
                   reference_lfd: LightFieldDescriptor | None = None, samples: int = DEFAULT_SAMPLES,
                   seed: int = 0, with_lfd: bool = True, neighbours=None) -> BuildingScore | None:
    """Scores of ``candidate`` against ``reference``; None when the candidate is None (failure).
    ``scale`` is the input points' unit-cube scale (``Normalization.from_points(points).scale``);
    pass ``reference_lfd`` to reuse one reference descriptor across methods. With ``neighbours``
    (the footprints around, in the meshes' frame) the HD and Chamfer leave party walls out
    (:func:`arcpro_geo.metrics.mesh.mesh_distances`)."""
    if candidate is None:
        return None
    d = mesh_distances(candidate, reference, scale=scale, samples=samples, seed=seed, neighbours=neighbours)
    c = mesh_counts(candidate)
    fit = point_fit(points, candidate)
    lfd = float("nan")
    if with_lfd:
        ref = reference_lfd if reference_lfd is not None else light_field_descriptor(reference)
        lfd = descriptor_distance(light_field_descriptor(candidate), ref)
    return BuildingScore(c.n_vertices, c.n_faces, c.n_planes, d.hd_m, d.hd_unit, d.hd_sq_unit,
                         d.chamfer_l1_unit, lfd, fit.rmse_m, fit.p90_m)


def summarise(scores: Sequence[BuildingScore | None]) -> dict[str, float]:
    """Means of every column over the successful buildings, plus ``n`` and ``success_rate``
    over all. Columns are NaN when nothing succeeded."""
    if not scores:
        raise ValueError("cannot summarise an empty list of scores")
    ok = [asdict(s) for s in scores if s is not None]
    fields = list(BuildingScore.__dataclass_fields__)
    out = {"n": float(len(scores)), "success_rate": len(ok) / len(scores)}
    for f in fields:
        out[f] = float(np.mean([r[f] for r in ok])) if ok else float("nan")
    return out
