"""The footprint a cadastre would register for a synthetic building.

A registered footprint (BGT, BAG, OSM) outlines the walls at ground level: the union of the
program's root contours, not the overhanging roof. It is never exact: surveyed corners carry a
few centimetres to decimetres of error, small jogs are generalised away, and the ring is stored
with as few vertices as the register allows. :func:`cadastral_footprint` draws that from the
sample's generator, so the model learns to read a footprint as a strong but imperfect hint.
"""
from __future__ import annotations

import numpy as np
import shapely
from shapely.geometry import Polygon

from arcpro_geo.dsl import GRAMMAR
from arcpro_geo.dsl.program import Program
from arcpro_geo.refine.outline import simplify_outline

CORNER_SIGMA_M = (0.0, 0.15)  # per-building range of the corner error (Gaussian sigma)
GENERALISE_PROB = 0.3  # probability of a Douglas-Peucker generalisation of 0.2-0.8 m


def cadastral_footprint(program: Program, rng: np.random.Generator,
                        max_vertices: int = GRAMMAR.max_vertices) -> tuple[tuple[float, float], ...] | None:
    """A CCW ring (world metres, at most ``max_vertices`` vertices) or None if none can be made."""
    roots = [Polygon(l.contour) for l in program.roots()]
    if not roots:
        return None
    shape = shapely.union_all(roots)
    if rng.random() < GENERALISE_PROB:
        shape = shape.simplify(rng.uniform(0.2, 0.8), preserve_topology=True)
    ring = simplify_outline(shape, max_vertices)
    if ring is None:
        return None
    xy = np.asarray(ring) + rng.normal(0.0, rng.uniform(*CORNER_SIGMA_M), (len(ring), 2))
    poly = Polygon(xy)
    if not poly.is_valid or poly.area <= 0:
        return ring
    return simplify_outline(poly, max_vertices)
