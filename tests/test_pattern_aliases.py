import dataclasses

import numpy as np
from pydrake.math import RollPitchYaw

from hdlr.models.objects import SlabGeometry
from hdlr.perception.edge_refinement import EdgeRefinementResult
from hdlr.perception.pattern_aliases import confirmed, grid_pitches_mm, resolve_aliases


def test_the_slab_grid_pitches_are_its_hole_spacings():
    shifts = grid_pitches_mm(SlabGeometry().hole_centres_xy)
    assert sorted(shifts) == sorted([(180.0, 0.0, 0.0), (-180.0, 0.0, 0.0), (0.0, 140.0, 0.0), (0.0, -140.0, 0.0)])
    assert grid_pitches_mm([(0.0, 0.0)]) == []


def _edge(t, support, matches=100, applied=True, R=np.eye(3)):
    return EdgeRefinementResult(np.asarray(R, float), np.asarray(t, float), applied, matches, 0.0, support)


def test_an_alias_wins_only_when_the_image_confirms_it_clearly():
    R = RollPitchYaw(0.1, -0.2, 0.3).ToRotationMatrix().matrix()
    truth = np.array([180.0, 0.0, 0.0])  # the true pose is one pitch along the object's x

    def refine(R0, t0, support_at_truth=0.9):
        # the image's edges: full support at the true pose, 0.5 where one pitch away
        off = np.linalg.norm(R0.T @ (t0 - R @ truth - [0, 0, 2000.0]))
        return _edge(t0, support_at_truth if off < 1e-6 else 0.5, R=R0)

    start = _edge([0.0, 0.0, 2000.0], 0.6, R=R)
    best, shift = resolve_aliases(start, refine, grid_pitches_mm(SlabGeometry().hole_centres_xy))
    assert shift == (180.0, 0.0, 0.0) and np.allclose(best.t_CM_mm, R @ truth + [0, 0, 2000.0])
    # a candidate not 1.2x better than the pose keeps the pose (noise never swaps it)
    best, shift = resolve_aliases(start, lambda R0, t0: refine(R0, t0, 0.7), [(180.0, 0.0, 0.0)])
    assert shift == (0.0, 0.0, 0.0) and best is start
    # an alias that turned the plate is no alias
    turned = RollPitchYaw(0.0, 0.0, 0.2).ToRotationMatrix().matrix() @ R
    best, shift = resolve_aliases(start, lambda R0, t0: dataclasses.replace(refine(R0, t0), R_CM=turned),
                                  [(180.0, 0.0, 0.0)])
    assert best is start
    assert confirmed(_edge([0, 0, 1], 0.5, applied=False)) == -1.0
