"""What the compiler produces: a building's mesh with semantic polygonal surfaces."""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from arcpro_geo.dsl import Program

GROUND, WALL, ROOF = 0, 1, 2
KIND_NAMES = {GROUND: "ground", WALL: "wall", ROOF: "roof"}
#: CityJSON / CityGML semantic surface type of each kind.
CITY_SURFACE = {GROUND: "GroundSurface", WALL: "WallSurface", ROOF: "RoofSurface"}


@dataclass(frozen=True, eq=False)
class Surface:
    """One planar polygonal face, possibly with holes, as indices into ``BuildingModel.vertices``.

    Rings are ordered counter-clockwise seen from outside the solid (outward normal, the
    CityJSON/CityGML convention); holes run the other way. Rings are open (first vertex not
    repeated).
    """

    kind: int  # GROUND / WALL / ROOF
    layer: int  # index into program.layers of the layer the face belongs to
    exterior: tuple[int, ...]
    holes: tuple[tuple[int, ...], ...] = ()
    slope: float | None = None  # roof faces: degrees from horizontal (0 for a flat roof)
    azimuth: float | None = None  # sloped roof faces: downhill direction, degrees clockwise from north (+y)


@dataclass(frozen=True, eq=False)
class BuildingModel:
    """A compiled building: one watertight, manifold triangle mesh in world coordinates (float64),
    every triangle labelled with its kind, layer and polygonal surface."""

    id: str
    program: Program
    vertices: np.ndarray  # (V, 3) float64, world units
    faces: np.ndarray  # (F, 3) int64, counter-clockwise seen from outside
    face_kind: np.ndarray  # (F,) uint8: GROUND / WALL / ROOF
    face_layer: np.ndarray  # (F,) int32: index into program.layers
    face_surface: np.ndarray  # (F,) int32: index into surfaces
    surfaces: tuple[Surface, ...]
    lod: str = "2.2"

    @property
    def n_vertices(self) -> int:
        return int(len(self.vertices))

    @property
    def n_faces(self) -> int:
        return int(len(self.faces))

    @property
    def n_planes(self) -> int:
        return len(self.surfaces)

    def to_trimesh(self):
        import trimesh

        return trimesh.Trimesh(self.vertices, self.faces, process=False)

    @property
    def volume(self) -> float:
        return mesh_volume(self.vertices, self.faces)


def mesh_volume(vertices: np.ndarray, faces: np.ndarray) -> float:
    """Signed volume of a closed triangle mesh (positive when wound outward).

    Computed about the bounding-box centre: with world coordinates of 1e5 m (projected CRSs) the
    triple products about the origin would cancel catastrophically in float64.
    """
    if len(faces) == 0:
        return 0.0
    centre = 0.5 * (vertices.min(axis=0) + vertices.max(axis=0))
    v = (vertices - centre)[faces]
    return float(np.einsum("ij,ij->i", v[:, 0], np.cross(v[:, 1], v[:, 2])).sum() / 6.0)
