"""The geometry compiler: architectural program -> watertight LOD2 mesh with semantic surfaces."""
from .compile import compile_program, program_tolerance, weld_program
from .errors import REASONS, CompileError
from .io import KIND_RGBA, export_mesh, face_colors
from .render import render_model, render_models
from .postcheck import expected_volume, footprint_area, sum_of_layer_volumes
from .types import CITY_SURFACE, GROUND, KIND_NAMES, ROOF, WALL, BuildingModel, Surface

__all__ = [
    "BuildingModel", "CITY_SURFACE", "CompileError", "GROUND", "KIND_NAMES", "KIND_RGBA", "REASONS", "ROOF",
    "Surface", "WALL", "compile_program", "expected_volume", "export_mesh", "face_colors", "footprint_area",
    "program_tolerance", "render_model", "render_models", "sum_of_layer_volumes", "weld_program",
]
