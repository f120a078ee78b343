"""Shared fixtures for the exporter and filter tests: programs (multi-root and multi-child trees
included) compiled by ``arcpro_geo.compiler.compile_program``, and records built from them."""
from __future__ import annotations

import numpy as np
import pytest

from arcpro_geo.compiler.types import GROUND, ROOF, BuildingModel
from arcpro_geo.dsl import Layer, Program, check_program

from arcpro_geo.compiler import compile_program

X0, Y0 = 85_000.0, 446_000.0  # Dutch RD-like coordinates: large, so float32 would lose detail


def rect(x0, y0, x1, y1):
    return ((X0 + x0, Y0 + y0), (X0 + x1, Y0 + y0), (X0 + x1, Y0 + y1), (X0 + x0, Y0 + y1))


def fixture_programs() -> dict[str, Program]:
    """A box, a podium with a tower, a podium with two towers (multi-child), two disjoint roots
    (multi-root), an L-shaped three-level tree, a setback flush with its parent's wall and a
    two-layer building whose second layer is lower than the first."""
    progs = {
        "box": Program(1.25, (Layer("L1", None, 9.0, rect(0, 0, 20, 10)),)),
        "tower": Program(1.5, (
            Layer("L1", None, 10.0, rect(30, 0, 50, 10)),
            Layer("L2", "L1", 12.5, rect(35, 2, 45, 8)),
        )),
        "twin": Program(0.75, (
            Layer("L1", None, 6.0, rect(60, 0, 90, 12)),
            Layer("L2", "L1", 3.0, rect(62, 2, 70, 10)),
            Layer("L3", "L1", 15.0, rect(75, 3, 88, 9)),
        )),
        "pair": Program(1.0, (
            Layer("L1", None, 4.0, rect(0, 30, 10, 40)),
            Layer("L2", None, 7.0, rect(15, 30, 25, 42)),
        )),
        "ell": Program(2.0, (
            Layer("L1", None, 5.0, (
                (X0 + 40, Y0 + 30), (X0 + 60, Y0 + 30), (X0 + 60, Y0 + 38), (X0 + 48, Y0 + 38),
                (X0 + 48, Y0 + 50), (X0 + 40, Y0 + 50))),
            Layer("L2", "L1", 3.5, rect(41, 31, 58, 37)),
            Layer("L3", "L2", 2.0, rect(43, 32, 50, 36)),
        )),
        "flush": Program(0.0, (  # a setback flush with the parent's front wall
            Layer("L1", None, 6.0, rect(0, 60, 16, 72)),
            Layer("L2", "L1", 9.0, rect(0, 60, 8, 66)),
        )),
        "low2": Program(0.5, (
            Layer("L1", None, 8.0, rect(70, 30, 90, 45)),
            Layer("L2", "L1", 2.5, rect(72, 32, 80, 40)),
        )),
    }
    for p in progs.values():
        check_program(p)
    return progs


def compile_model(program: Program, building_id: str) -> BuildingModel:
    return compile_program(program, building_id)


def fixture_records(with_failures: bool = True):
    """Records for every fixture program, plus a skipped and a failed building without geometry."""
    from shapely.geometry import Polygon

    from arcpro_geo.export.records import BuildingRecord

    records = []
    for i, (name, prog) in enumerate(fixture_programs().items()):
        roots = [Polygon(l.contour) for l in prog.roots()]
        foot = roots[0] if len(roots) == 1 else roots[0].union(roots[1]).convex_hull
        records.append(BuildingRecord(
            id=f"NL.IMBAG.{i:04d}-{name}", footprint=foot, verdict="ok", model=compile_model(prog, name),
            fit_rmse=0.1 + 0.05 * i, fit_p90=0.2 + 0.1 * i, model_id="test-model", tile="t_0_0" if i % 2 else "t_1_0",
        ))
    if with_failures:
        records.append(BuildingRecord(id="skip me", footprint=Polygon(rect(100, 0, 110, 10)), verdict="skipped",
                                      reason="too_few_points", tile="t_1_0"))
        records.append(BuildingRecord(id="failed/1", footprint=Polygon(rect(100, 20, 110, 30)), verdict="failed",
                                      reason="compile_error: degenerate contour", tile="t_0_0"))
    return records


def test_fixture_models_are_closed_and_have_the_program_volume():
    for name, prog in fixture_programs().items():
        m = compile_model(prog, name)
        edges = np.concatenate([m.faces[:, [0, 1]], m.faces[:, [1, 2]], m.faces[:, [2, 0]]])
        fwd = {tuple(e) for e in edges.tolist()}
        assert all((b, a) in fwd for a, b in fwd), f"{name}: mesh not closed"
        expected = sum(abs(l.area) * l.h for l in prog.layers)
        assert m.volume == pytest.approx(expected, rel=1e-9), name


def test_fixture_surfaces_face_outwards():
    for name, prog in fixture_programs().items():
        m = compile_model(prog, name)
        for s in m.surfaces:
            p = m.vertices[list(s.exterior)]
            n = np.cross(p - p.mean(0), np.roll(p, -1, 0) - p.mean(0)).sum(0)  # Newell-like normal
            if s.kind == ROOF:
                assert n[2] > 0, name
            elif s.kind == GROUND:
                assert n[2] < 0, name
