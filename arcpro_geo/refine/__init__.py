"""Geometry refinement of decoded programs (snapping, continuous fitting)."""
from .snap import snap_point, snap_program

__all__ = ["snap_point", "snap_program"]
