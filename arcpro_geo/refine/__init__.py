"""Geometry refinement of decoded programs (snapping, continuous fitting)."""
