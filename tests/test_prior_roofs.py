"""The footprint and ground priors keep a predicted roof, its edge naming the same wall."""
from shapely.geometry import Polygon

from arcpro_geo.dsl import Layer, Program, Roof, check_program
from arcpro_geo.processing.prior import apply_footprint_prior, apply_ground_prior


def test_footprint_prior_keeps_the_roof_on_the_replaced_outline():
    predicted = ((0.3, -0.2), (20.2, 0.1), (19.8, 10.3), (-0.1, 9.8))         # edge 1 runs along +y
    p = Program(0.0, (Layer("L1", None, 8.0, predicted, Roof("gable", 4.0, 1)),))
    footprint = Polygon([(20, 10), (0, 10), (0, 0), (20, 0)])                  # another start, exact
    out = apply_footprint_prior(p, footprint, iou_min=0.8, snap_m=0.0)
    assert out.action == "replaced"
    layer = out.program.layers[0]
    check_program(out.program)
    assert layer.roof.type == "gable" and layer.roof.rise == 4.0
    (ax, ay), (bx, by) = layer.contour[layer.roof.edge], layer.contour[(layer.roof.edge + 1) % 4]
    assert abs(ax - bx) < 1e-9 and abs(by - ay) == 10.0                        # still a wall along y
    assert (ax, bx) == (20.0, 20.0)                                            # the east wall, as predicted
    lowered = apply_ground_prior(out.program, -1.0)
    assert lowered.layers[0].roof == layer.roof and lowered.layers[0].h == 9.0
