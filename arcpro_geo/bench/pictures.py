"""Picture grids for the benchmark report: input points / our mesh / reference / best baseline.

One row per building, rendered headless with pyvista (off-screen EGL). The "best baseline" of a
row is the baseline with the smallest HD to the reference on that building, so the comparison is
with the strongest competitor, not a straw man. Every panel of a row shares the camera and the
building's frame, so positions and sizes are directly comparable.
"""
from __future__ import annotations

import os
from pathlib import Path
from typing import Sequence

import numpy as np

from arcpro_geo.bench.cases import BenchCase
from arcpro_geo.bench.methods import BASELINE_METHODS, run_method

PANEL_PX = 320
COLORS = {"points": (30, 90, 200), "ours": (215, 120, 60), "reference": (150, 150, 150), "baseline": (90, 160, 90)}


def picture_rows(cases: Sequence[BenchCase], predictor, method: str = "arcpro", samples: int = 3000) -> list[dict]:
    """Per case: points, our mesh, reference, best baseline (name and mesh), HD of each."""
    from arcpro_geo.metrics.mesh import mesh_distances

    ours = run_method(method, cases, predictor)
    base = {b: run_method(b, cases) for b in BASELINE_METHODS}
    rows = []
    for i, c in enumerate(cases):
        hd = lambda m: mesh_distances(m, c.reference, scale=c.scale, samples=samples).hd_unit
        best, best_hd = None, float("inf")
        for b in BASELINE_METHODS:
            m = base[b][i].mesh
            if m is not None and (h := hd(m)) < best_hd:
                best, best_hd = b, h
        rows.append({"case": c, "ours": ours[i].mesh, "ours_hd": hd(ours[i].mesh) if ours[i].mesh is not None else None,
                     "baseline": best, "baseline_mesh": base[best][i].mesh if best else None,
                     "baseline_hd": best_hd if best else None})
    return rows


def _polydata(mesh, centre):
    import pyvista as pv

    v = np.asarray(mesh.vertices, dtype=np.float64) - centre
    f = np.asarray(mesh.faces, dtype=np.int64)
    return pv.PolyData(v, np.hstack([np.full((len(f), 1), 3), f]).ravel())


def render_grid(rows: Sequence[dict], path: str | Path, title: str = "") -> Path:
    """PNG grid: rows of (points, ours, reference, best baseline)."""
    os.environ.setdefault("VTK_DEFAULT_OPENGL_WINDOW", "vtkEGLRenderWindow")
    import pyvista as pv

    pv.OFF_SCREEN = True
    n = len(rows)
    if n == 0:
        raise ValueError("no rows to render")
    pl = pv.Plotter(shape=(n, 4), off_screen=True, window_size=[4 * PANEL_PX, n * PANEL_PX], border=False)
    pl.set_background("white")
    for r, row in enumerate(rows):
        c = row["case"]
        ref = c.reference
        lo, hi = c.points_m.min(0), c.points_m.max(0)
        centre = 0.5 * (lo + hi)
        span = float(np.linalg.norm(hi - lo))
        panels = [("points", f"{c.id[:18]}: {len(c.points_m)} points", None),
                  ("ours", "ours" + (f" HD {row['ours_hd']:.3f}" if row["ours_hd"] is not None else ": failed"), row["ours"]),
                  ("reference", "reference", ref),
                  ("baseline", (f"{row['baseline']} HD {row['baseline_hd']:.3f}" if row["baseline"] else "no baseline"),
                   row["baseline_mesh"])]
        for col, (kind, label, mesh) in enumerate(panels):
            pl.subplot(r, col)
            if kind == "points":
                pl.add_mesh(pv.PolyData(c.points_m - centre), color=COLORS[kind], point_size=4,
                            render_points_as_spheres=True)
            elif mesh is not None:
                pl.add_mesh(_polydata(mesh, centre), color=COLORS[kind], show_edges=True, edge_color=(50, 50, 50),
                            lighting=True, ambient=0.3)
            pl.add_text(label, font_size=9, color="black", position="upper_left")
            view = np.array([-0.9, -1.4, 1.0])
            view = view / np.linalg.norm(view)
            pl.camera_position = [tuple(view * 2.0 * span), (0, 0, 0), (0, 0, 1)]
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    pl.screenshot(str(path))
    pl.close()
    return path
