"""Pictures of a finished run for the docs: the city USD stage rendered headless, and a
QGIS-style map of the GeoPackage index coloured by a program attribute.

    python benchmarks/render_city.py demo-run/run -o docs/images --attribute max_height

The stage is read back with pxr exactly as a viewer would (building Xforms with their
double-precision translate, meshes, per-face displayColor), so the picture shows what the file
holds, not what the writer meant to write.
"""
from __future__ import annotations

import argparse
import os
from pathlib import Path

import numpy as np


def stage_meshes(path: Path):
    """(points (N,3) float64 world, faces (F,3), colours (F,3)) of every building mesh."""
    from pxr import Usd, UsdGeom

    stage = Usd.Stage.Open(str(path), Usd.Stage.LoadAll)
    out = []
    cache = UsdGeom.XformCache()
    for prim in stage.Traverse():
        if not prim.IsA(UsdGeom.Mesh):
            continue
        mesh = UsdGeom.Mesh(prim)
        pts = np.asarray(mesh.GetPointsAttr().Get(), dtype=np.float64)
        counts = np.asarray(mesh.GetFaceVertexCountsAttr().Get())
        idx = np.asarray(mesh.GetFaceVertexIndicesAttr().Get())
        if len(pts) == 0 or not (counts == 3).all():
            continue
        m = np.asarray(cache.GetLocalToWorldTransform(prim), dtype=np.float64)  # row-vector convention
        world = pts @ m[:3, :3] + m[3, :3]
        colours = mesh.GetDisplayColorPrimvar().Get()
        col = np.asarray(colours, dtype=np.float64) if colours is not None else np.full((len(counts), 3), 0.8)
        if len(col) != len(counts):
            col = np.repeat(col[:1], len(counts), axis=0)
        out.append((world, idx.reshape(-1, 3), col))
    return stage, out


def render_stage(usd_path: Path, png: Path, size=(1600, 1000)) -> Path:
    os.environ.setdefault("VTK_DEFAULT_OPENGL_WINDOW", "vtkEGLRenderWindow")
    import pyvista as pv

    pv.OFF_SCREEN = True
    _, meshes = stage_meshes(usd_path)
    if not meshes:
        raise SystemExit(f"{usd_path}: no triangle meshes found")
    origin = np.min([m[0].min(axis=0) for m in meshes], axis=0)
    plotter = pv.Plotter(off_screen=True, window_size=size)
    plotter.set_background("white")
    for world, faces, col in meshes:
        cells = np.column_stack([np.full(len(faces), 3), faces]).ravel()
        poly = pv.PolyData(world - origin, cells)
        poly.cell_data["rgb"] = (np.clip(col, 0, 1) * 255).astype(np.uint8)
        plotter.add_mesh(poly, scalars="rgb", rgb=True, show_edges=True, edge_color="#555555", line_width=0.5)
    plotter.camera_position = "iso"
    plotter.camera.elevation = -10
    plotter.camera.zoom(1.5)
    png.parent.mkdir(parents=True, exist_ok=True)
    plotter.screenshot(str(png))
    plotter.close()
    return png


def render_index_map(gpkg: Path, png: Path, attribute: str = "max_height") -> Path:
    import geopandas as gpd
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    frame = gpd.read_file(gpkg)
    if attribute not in frame.columns:
        raise SystemExit(f"{gpkg}: no column {attribute!r}; columns: {', '.join(map(str, frame.columns))}")
    fig, ax = plt.subplots(figsize=(9, 8))
    frame.plot(column=attribute, ax=ax, legend=True, cmap="viridis", edgecolor="black", linewidth=0.3,
               missing_kwds={"color": "lightgrey", "label": "no program"},
               legend_kwds={"label": attribute.replace("_", " "), "shrink": 0.6})
    ax.set_title(f"{gpkg.name}: buildings coloured by {attribute} ({frame.crs.to_string() if frame.crs else 'no CRS'})")
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ax.ticklabel_format(useOffset=False, style="plain")
    fig.tight_layout()
    png.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(png, dpi=110)
    plt.close(fig)
    return png


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("run_dir", type=Path)
    ap.add_argument("-o", "--out", type=Path, default=Path("docs/images"))
    ap.add_argument("--attribute", default="max_height")
    args = ap.parse_args()
    usd = next(iter(sorted(args.run_dir.glob("*.usd*"))), None)
    gpkg = next(iter(sorted(args.run_dir.glob("*.gpkg"))), None)
    if usd is None or gpkg is None:
        raise SystemExit(f"{args.run_dir}: needs a USD stage and a GeoPackage index (run with --formats all)")
    print(render_stage(usd, args.out / "city_usd_stage.png"))
    print(render_index_map(gpkg, args.out / f"city_index_{args.attribute}.png", args.attribute))


if __name__ == "__main__":
    main()
