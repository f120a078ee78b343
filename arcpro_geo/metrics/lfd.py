"""Light Field Distance, headless: a numpy re-implementation of Chen et al. (2003).

The reference code (and the pip ``light-field-distance`` wrapper) renders with OpenGL in a window;
this one renders silhouettes itself, so it runs on any server and in CI. What it does:

1. Normalise the mesh: translate its area-weighted surface centroid to the origin and scale it so
   the farthest vertex is at distance 1 (both are rotation-invariant, unlike a bounding box).
2. Cameras: the 20 vertices of a regular dodecahedron. Orthographic silhouettes from antipodal
   vertices are mirror images with identical descriptors, so a *camera set* has 10 views. We use
   ``n_sets`` sets (default 10, as the original): the canonical dodecahedron and ``n_sets - 1``
   fixed pseudo-random rotations of it (seed 2003).
3. Each view: a binary silhouette at ``resolution`` x ``resolution`` (default 128), drawn by
   filling every projected triangle (Pillow), the unit disk inscribed in the image.
4. Descriptor per view: the magnitudes of the Zernike moments of orders 0..10 (36 coefficients,
   the original reports 35) and the first 10 Fourier magnitudes of the outer contour's centroid
   distance, divided by the DC term (10 coefficients). Both are invariant to in-plane rotation and
   to mirroring.
5. Distance of two meshes: for every pair of camera sets (a of A, b of B) and every one of the 60
   rotations of the icosahedral group (which permute the 10 views), the sum over the 10 views of
   the L1 distances between matched descriptors; the LFD is the minimum. This is the original's
   10 x 10 x 60 search. It is symmetric, 0 for identical meshes, and nearly invariant to rotations
   (exactly for those in the search, approximately for others).

Absolute values are NOT on the scale of the original (which quantises coefficients to 8 bits and
reports thousands); compare rankings, not numbers, with the paper. See docs/metrics.md.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from functools import lru_cache
from typing import Any

import numpy as np

from arcpro_geo.metrics.mesh import as_trimesh

ZERNIKE_ORDER = 10
FOURIER_COEFFS = 10
CONTOUR_SAMPLES = 128
CAMERA_SEED = 2003
_PHI = (1.0 + math.sqrt(5.0)) / 2.0


@lru_cache(maxsize=1)
def dodecahedron_vertices() -> np.ndarray:
    """The 20 unit vertices of a regular dodecahedron, (20, 3)."""
    v = [(x, y, z) for x in (-1, 1) for y in (-1, 1) for z in (-1, 1)]
    a, b = 1.0 / _PHI, _PHI
    for s1 in (-1, 1):
        for s2 in (-1, 1):
            v += [(0, s1 * a, s2 * b), (s1 * a, s2 * b, 0), (s1 * b, 0, s2 * a)]
    arr = np.asarray(v, dtype=np.float64)
    return arr / np.linalg.norm(arr, axis=1, keepdims=True)


@lru_cache(maxsize=1)
def view_directions() -> tuple[np.ndarray, np.ndarray]:
    """The 10 view directions (one per antipodal vertex pair) and, for each of the 20 vertices,
    the index of its view."""
    v = dodecahedron_vertices()
    view_of = np.full(20, -1)
    reps = []
    for i in range(20):
        if view_of[i] >= 0:
            continue
        j = int(np.argmin(np.linalg.norm(v + v[i], axis=1)))
        view_of[i] = view_of[j] = len(reps)
        reps.append(i)
    return v[reps], view_of


@lru_cache(maxsize=1)
def icosahedral_rotations() -> np.ndarray:
    """The 60 rotations mapping the dodecahedron onto itself, (60, 3, 3).

    A rotation is fixed by where it sends a vertex and one of its neighbours; trying every
    vertex and its three neighbours as images and keeping the proper rotations that map the vertex
    set onto itself gives the group directly (20 x 3 = 60)."""
    v = dodecahedron_vertices()
    dots = v @ v.T
    nearest = np.sort(dots[0])[-2]  # cosine between neighbouring vertices
    neighbours = [np.flatnonzero(np.isclose(dots[i], nearest)) for i in range(20)]
    a0, a1 = v[0], v[neighbours[0][0]]
    src = np.stack([a0, a1, np.cross(a0, a1)])
    rots = []
    for i in range(20):
        for j in neighbours[i]:
            dst = np.stack([v[i], v[j], np.cross(v[i], v[j])])
            r = np.linalg.solve(src, dst).T  # r @ src[k] = dst[k]
            moved = v @ r.T
            if np.linalg.det(r) > 0 and np.allclose((moved @ v.T).max(axis=1), 1.0):
                rots.append(r)
    out = np.stack(rots)
    if len(out) != 60:
        raise RuntimeError(f"found {len(out)} dodecahedral rotations, expected 60")
    return out


@lru_cache(maxsize=1)
def view_permutations() -> np.ndarray:
    """(60, 10) int: for each group rotation g, the view that view i is carried to."""
    dirs, view_of = view_directions()
    verts = dodecahedron_vertices()
    perms = []
    for r in icosahedral_rotations():
        moved = dirs @ r.T
        idx = np.argmax(moved @ verts.T, axis=1)  # the vertex each rotated direction lands on
        perms.append(view_of[idx])
    out = np.asarray(perms)
    assert all(len(set(p)) == 10 for p in out)
    return out


@lru_cache(maxsize=4)
def camera_sets(n_sets: int) -> np.ndarray:
    """(n_sets, 3, 3) rotations applied to the dodecahedron; set 0 is the identity."""
    from scipy.spatial.transform import Rotation

    rest = Rotation.random(max(n_sets - 1, 0), random_state=CAMERA_SEED).as_matrix() if n_sets > 1 else []
    return np.concatenate([np.eye(3)[None], np.asarray(rest).reshape(-1, 3, 3)])[:n_sets]


def normalise_mesh(mesh: Any) -> tuple[np.ndarray, np.ndarray]:
    """Vertices centred on the area-weighted surface centroid and scaled into the unit sphere."""
    m = as_trimesh(mesh)
    v = np.asarray(m.vertices, dtype=np.float64)
    f = np.asarray(m.faces, dtype=np.int64)
    tri = v[f]
    area = 0.5 * np.linalg.norm(np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]), axis=1)
    if len(f) == 0 or area.sum() <= 0:
        raise ValueError("mesh has no surface area: no silhouette to describe")
    centre = (tri.mean(axis=1) * area[:, None]).sum(axis=0) / area.sum()
    used = v[np.unique(f)] - centre
    radius = float(np.linalg.norm(used, axis=1).max())
    return (v - centre) / radius, f


def _basis(d: np.ndarray) -> np.ndarray:
    """Two unit vectors spanning the image plane of a camera looking along ``d``."""
    helper = np.array([0.0, 0.0, 1.0]) if abs(d[2]) < 0.9 else np.array([1.0, 0.0, 0.0])
    u = np.cross(helper, d)
    u /= np.linalg.norm(u)
    return np.stack([u, np.cross(d, u)])


def render_silhouette(vertices: np.ndarray, faces: np.ndarray, direction: np.ndarray, resolution: int) -> np.ndarray:
    """Binary (resolution, resolution) orthographic silhouette of a unit-sphere mesh."""
    from PIL import Image, ImageDraw

    uv = vertices @ _basis(direction / np.linalg.norm(direction)).T  # (V, 2) in [-1, 1]
    px = (uv + 1.0) * (resolution / 2.0)
    img = Image.new("1", (resolution, resolution), 0)
    draw = ImageDraw.Draw(img)
    for tri in px[faces].reshape(len(faces), 6).tolist():  # flat [x0, y0, x1, y1, x2, y2]
        draw.polygon(tri, fill=1, outline=1)
    return np.asarray(img, dtype=bool)


@lru_cache(maxsize=4)
def _zernike_basis(resolution: int, order: int) -> tuple[np.ndarray, tuple[tuple[int, int], ...]]:
    """Conjugate Zernike polynomials sampled at pixel centres inside the unit disk, already
    multiplied by (n + 1) / pi and the pixel area: moments are ``basis @ image.ravel()``."""
    c = (np.arange(resolution) + 0.5) * (2.0 / resolution) - 1.0
    x, y = np.meshgrid(c, -c)  # image rows run downwards
    rho, theta = np.hypot(x, y), np.arctan2(y, x)
    inside = rho <= 1.0
    nm = tuple((n, m) for n in range(order + 1) for m in range(n % 2, n + 1, 2))
    rows = []
    pixel_area = (2.0 / resolution) ** 2
    for n, m in nm:
        radial = np.zeros_like(rho)
        for s in range((n - m) // 2 + 1):
            coef = (-1) ** s * math.factorial(n - s) / (
                math.factorial(s) * math.factorial((n + m) // 2 - s) * math.factorial((n - m) // 2 - s)
            )
            radial += coef * rho ** (n - 2 * s)
        v = radial * np.exp(-1j * m * theta) * inside
        rows.append(v.ravel() * (n + 1) / math.pi * pixel_area)
    return np.asarray(rows), nm


def zernike_magnitudes(image: np.ndarray, order: int = ZERNIKE_ORDER) -> np.ndarray:
    """|Z_nm| for all n <= order, m >= 0, n - m even (36 values for order 10)."""
    basis, _ = _zernike_basis(image.shape[0], order)
    return np.abs(basis @ image.ravel().astype(np.float64))


def fourier_magnitudes(image: np.ndarray, n_coeffs: int = FOURIER_COEFFS) -> np.ndarray:
    """Centroid-distance Fourier descriptor of the longest outer contour: |F_k| / |F_0|,
    k = 1..n_coeffs. Zeros for an empty image."""
    import contourpy

    if not image.any():
        return np.zeros(n_coeffs)
    padded = np.pad(image.astype(np.float64), 1)
    lines = contourpy.contour_generator(z=padded).lines(0.5)
    if not lines:
        return np.zeros(n_coeffs)
    line = max(lines, key=len)
    seg = np.linalg.norm(np.diff(line, axis=0), axis=1)
    arc = np.concatenate([[0.0], np.cumsum(seg)])
    if arc[-1] <= 0:
        return np.zeros(n_coeffs)
    t = np.linspace(0.0, arc[-1], CONTOUR_SAMPLES, endpoint=False)
    pts = np.column_stack([np.interp(t, arc, line[:, 0]), np.interp(t, arc, line[:, 1])])
    r = np.linalg.norm(pts - pts.mean(axis=0), axis=1)
    spectrum = np.abs(np.fft.rfft(r))
    return spectrum[1 : n_coeffs + 1] / max(spectrum[0], 1e-12)


@dataclass(frozen=True, eq=False)
class LightFieldDescriptor:
    """Per camera set and view, the concatenated Zernike and Fourier magnitudes:
    ``features`` (n_sets, 10, 36 + 10)."""

    features: np.ndarray
    resolution: int


def light_field_descriptor(mesh: Any, n_sets: int = 10, resolution: int = 128) -> LightFieldDescriptor:
    """Render ``n_sets`` x 10 silhouettes of ``mesh`` and describe each (see module docstring)."""
    if n_sets < 1 or resolution < 16:
        raise ValueError(f"need n_sets >= 1 and resolution >= 16, got {n_sets}, {resolution}")
    v, f = normalise_mesh(mesh)
    dirs, _ = view_directions()
    feats = np.empty((n_sets, 10, len(_zernike_basis(resolution, ZERNIKE_ORDER)[1]) + FOURIER_COEFFS))
    for s, rot in enumerate(camera_sets(n_sets)):
        for i, d in enumerate(dirs @ rot.T):
            img = render_silhouette(v, f, d, resolution)
            feats[s, i] = np.concatenate([zernike_magnitudes(img), fourier_magnitudes(img)])
    return LightFieldDescriptor(feats, resolution)


def descriptor_distance(a: LightFieldDescriptor, b: LightFieldDescriptor) -> float:
    """min over camera-set pairs and the 60 view permutations of the summed per-view L1 distance."""
    if a.features.shape[2] != b.features.shape[2] or a.resolution != b.resolution:
        raise ValueError("light field descriptors were made with different settings")
    fa, fb = a.features, b.features
    d = np.abs(fa[:, None, :, None, :] - fb[None, :, None, :, :]).sum(-1)  # (Sa, Sb, 10, 10)
    perms = view_permutations()  # (60, 10)
    cost = d[:, :, np.arange(10)[None, :], perms].sum(-1)  # (Sa, Sb, 60)
    return float(cost.min())


def light_field_distance(a: Any, b: Any, n_sets: int = 10, resolution: int = 128) -> float:
    """LFD between two meshes (any form ``as_trimesh`` accepts). For many comparisons against
    one reference, compute ``light_field_descriptor`` once and use ``descriptor_distance``."""
    return descriptor_distance(
        light_field_descriptor(a, n_sets, resolution), light_field_descriptor(b, n_sets, resolution)
    )
