"""The compiler refuses surfaces that stop being a valid solid once a city file rounds them to
millimetres (arcpro_geo.compiler.surfacecheck), so the run takes its next candidate instead of
writing a solid val3dity refuses. Each case is a real program that val3dity refused before; the
same program compiled without the check is written and validated, so the check is shown to agree
with the validator, not only with itself."""
from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from arcpro_geo.compiler import CompileError, compile_program
from arcpro_geo.compiler.surfacecheck import pinched, surface_problems
from arcpro_geo.dsl import program_from_json

from validators import invalid_features, run_val3dity

FIXTURES = Path(__file__).parent / "fixtures"

CASES = {
    # a gable whose ridge runs exactly along an inner corner of its T-shaped contour: the roof face
    # carried a spike of no area along the ridge (val3dity 104)
    "demo_gable_ridge_on_inner_corner.json": "runs back along itself",
    # four parts whose stitch failed; the boolean union kept two walls folded onto each other (303)
    "demo_boolean_fold.json": "fold onto each other",
    # a shed rising to 0.42 mm below its neighbour's eave, before the parts fit levelled such
    # heights: the wall strip between them rounds away (204)
    "demo_box_t_junction.json": "passes a corner twice",
}


def _unchecked(monkeypatch, program):
    return compile_program(program, "b")  # not exportable: the surfaces are not checked


@pytest.mark.parametrize("name", sorted(CASES))
def test_surfaces_val3dity_refuses_are_refused(name, monkeypatch, val3dity, tmp_path):
    from arcpro_geo.export.cityjson import write_cityjson
    from arcpro_geo.export.records import BuildingRecord, CityMeta

    program = program_from_json(json.loads((FIXTURES / name).read_text()))
    with pytest.raises(CompileError) as err:
        compile_program(program, "b", exportable=True)
    assert err.value.reason == "invalid_surfaces" and CASES[name] in str(err.value)
    model = _unchecked(monkeypatch, program)
    path = tmp_path / "b.city.json"
    write_cityjson([BuildingRecord(id="b", program=program, model=model)], CityMeta(crs="EPSG:28992"), path)
    assert invalid_features(run_val3dity(val3dity, path, tmp_path)), "val3dity accepted what the check refuses"


def test_valid_solids_pass_and_the_levelled_program_compiles():
    from arcpro_geo.refine.parts_fit import level_layers
    from arcpro_geo.dsl import Program

    program = program_from_json(json.loads((FIXTURES / "demo_box_t_junction.json").read_text()))
    levelled = Program(program.ground_z, level_layers(program.layers, [1] * len(program.layers)))
    model = compile_program(levelled, "b", exportable=True)
    assert surface_problems(model.vertices, model.surfaces) == []
    for name in ("delft_five_parts_flat_triangle.json", "delft_shared_wall_off_by_rounding.json"):
        model = compile_program(program_from_json(json.loads((FIXTURES / name).read_text())), "b")
        assert surface_problems(model.vertices, model.surfaces) == []


def test_each_rule_on_a_box():
    """A unit cube passes; each kind of damage is named."""
    from arcpro_geo.compiler.types import Surface

    v = np.array([[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0], [0, 0, 1], [1, 0, 1], [1, 1, 1], [0, 1, 1]], dtype=float)
    faces = [(0, 3, 2, 1), (4, 5, 6, 7), (0, 1, 5, 4), (1, 2, 6, 5), (2, 3, 7, 6), (3, 0, 4, 7)]
    cube = [Surface(1, 0, f) for f in faces]
    assert surface_problems(v, cube) == []
    assert any("used" in p for p in surface_problems(v, cube[:-1]))  # a face missing: open
    near = v.copy()
    near[6] = near[5] + [0.0, 0.0005, 0.0]  # two corners 0.5 mm apart become one
    assert surface_problems(near, cube)
    bent = v.copy()
    bent[6, 2] += 0.05  # 5 cm out of the top's plane
    assert any("off its plane" in p for p in surface_problems(bent, cube))
    assert pinched([(0, 0), (2, 0), (2, 2), (1, 0.0005), (0, 2)], 1e-3)
    assert not pinched([(0, 0), (2, 0), (2, 2), (1, 0.5), (0, 2)], 1e-3)
