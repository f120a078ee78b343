"""The learning-free core end to end: 1,000 synthesised programs compile to watertight meshes
whose volume equals the union of their prisms (computed independently, slab by slab, with shapely)."""
import numpy as np
import pytest
import shapely
from shapely.geometry import Polygon

from arcpro_geo.compiler import compile_program
from arcpro_geo.dsl import Normalization, canonicalize, check_program, encode, quantize_program
from arcpro_geo.synth import SynthConfig, synth_program


def union_volume(program) -> float:
    base, top = program.base_z(), program.top_z()
    levels = sorted({*base.values(), *top.values()})
    vol = 0.0
    for z0, z1 in zip(levels, levels[1:]):
        mid = (z0 + z1) / 2
        polys = [Polygon(l.contour) for l in program.layers if base[l.name] < mid < top[l.name]]
        if polys:
            vol += shapely.union_all(polys).area * (z1 - z0)
    return vol


@pytest.mark.parametrize("chunk", range(4))
def test_thousand_synthesised_programs_compile_watertight_with_correct_volume(chunk):
    cfg = SynthConfig()
    for seed in range(chunk * 250, (chunk + 1) * 250):
        program, mode = synth_program(np.random.default_rng(seed), cfg)
        check_program(program)
        model = compile_program(program, id=str(seed))
        mesh = model.to_trimesh()
        assert mesh.is_watertight and mesh.is_winding_consistent, (seed, mode)
        expected = union_volume(program)
        # vertices are welded within the 1 mm check tolerance, so volumes agree to ~1e-5 (worst 2e-4)
        assert model.volume == pytest.approx(expected, rel=5e-4), (seed, mode)
        assert set(np.unique(model.face_kind)) == {0, 1, 2}


def test_synthesised_programs_fit_the_token_grammar():
    cfg = SynthConfig()
    for seed in range(100):
        program, _ = synth_program(np.random.default_rng(seed), cfg)
        corners = np.array([(x, y, z) for l in program.layers for x, y in l.contour
                            for z in (program.ground_z, program.ground_z + program.max_height)])
        unit = Normalization.from_points(corners).program_to_unit(program)
        q = quantize_program(canonicalize(unit))
        assert len(encode(q)) <= 854
