"""Headless pictures of compiled buildings (pyvista, off-screen).

Surfaces are coloured by kind (ground / wall / roof, :data:`KIND_RGBA`) and outlined along their
polygon rings, not along the triangulation, so the picture shows the model's real faces. The
camera looks from the south-west and above, the usual oblique view of city models.
"""
from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from .io import face_colors
from .types import BuildingModel


def _surface_lines(model: BuildingModel, centre: np.ndarray):
    """Polyline cells (pyvista ``lines`` layout) of every ring of every surface."""
    cells = []
    for s in model.surfaces:
        for ring in (s.exterior, *s.holes):
            cells.append([len(ring) + 1, *ring, ring[0]])
    return np.concatenate(cells) if cells else np.zeros(0, dtype=np.int64)


def render_models(models: list[BuildingModel], path, window_size=(1200, 900), background="white") -> Path:
    """Write a PNG of ``models`` (in one scene, world positions kept relative to each other)."""
    os.environ.setdefault("VTK_DEFAULT_OPENGL_WINDOW", "vtkEGLRenderWindow")
    import pyvista as pv

    pv.OFF_SCREEN = True
    allv = np.concatenate([m.vertices for m in models])
    lo, hi = allv.min(axis=0), allv.max(axis=0)
    centre = 0.5 * (lo + hi)
    plotter = pv.Plotter(off_screen=True, window_size=list(window_size))
    plotter.set_background(background)
    for model in models:
        pts = model.vertices - centre  # float32 inside VTK: keep numbers small
        faces = np.hstack([np.full((model.n_faces, 1), 3), model.faces]).ravel()
        mesh = pv.PolyData(pts, faces)
        mesh.cell_data["rgb"] = face_colors(model)[:, :3]
        plotter.add_mesh(mesh, scalars="rgb", rgb=True, lighting=True, smooth_shading=False, ambient=0.35, diffuse=0.7)
        outline = pv.PolyData(pts, lines=_surface_lines(model, centre))
        plotter.add_mesh(outline, color=(40, 40, 40), line_width=2)
    span = float(np.linalg.norm(hi - lo))
    ground = pv.Plane(center=(0, 0, lo[2] - centre[2] - 1e-3 * span), direction=(0, 0, 1),
                      i_size=2.2 * span, j_size=2.2 * span)
    plotter.add_mesh(ground, color=(235, 235, 230), lighting=False)
    view = np.array([-0.9, -1.4, 1.0])
    view /= np.linalg.norm(view)
    focus = np.array([0.0, 0.0, 0.35 * (hi[2] - lo[2]) + lo[2] - centre[2]])
    plotter.camera_position = [tuple(focus + 2.1 * span * view), tuple(focus), (0.0, 0.0, 1.0)]
    plotter.camera.view_angle = 30.0
    plotter.enable_anti_aliasing("ssaa")
    path = Path(path)
    plotter.screenshot(str(path))
    plotter.close()
    return path


def render_model(model: BuildingModel, path, window_size=(1200, 900)) -> Path:
    """Write a PNG of one building."""
    return render_models([model], path, window_size)
