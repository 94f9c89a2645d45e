"""Poses that a repeated pattern makes look alike, and the choice between them on the image's edges.

The slab's holes form a grid (two columns 180 mm apart, two rows 140 mm apart). Where the peg hides
the middle of the plate and textured clutter stands behind its sides, a pose one grid pitch
sideways puts most of the model's contour on real edges: the holes fall on the neighbouring holes
and the plate's outline on the clutter's. Measured on 30 first looks of development cases under
realistic sensing (campaign seed 3): 2 slab estimates 180 mm off with edge support 0.61 and 0.71,
and the same failure is what locked the target check onto a wrong slab in the seed-100 campaign.
`resolve_aliases` refines the edge pose also from the estimate shifted by each pitch and keeps the
start whose refined contour the image confirms best; the network's own mask is not used for the
comparison (it may be the thing that slid), the other objects' masks are.
"""

from __future__ import annotations

import numpy as np

from hdlr.kinematics import rotation_angle


def grid_pitches_mm(centres_xy_m) -> list[tuple[float, float, float]]:
    """The shifts (mm, in the object frame) between neighbouring grid positions of a set of hole
    centres: ± each distinct non-zero spacing along x and along y."""
    xy = np.asarray(centres_xy_m, dtype=np.float64).reshape(-1, 2) * 1000.0
    shifts = []
    for axis in (0, 1):
        values = np.unique(np.round(xy[:, axis], 3))
        for spacing in np.unique(np.round(np.diff(values), 3)):
            if spacing > 0:
                for sign in (1.0, -1.0):
                    shift = [0.0, 0.0, 0.0]
                    shift[axis] = sign * float(spacing)
                    shifts.append(tuple(shift))
    return shifts


def alias_miss_mm(p_mm, p_track_mm, R_track, shifts_mm) -> float:
    """How far (mm) a position lies from the nearest grid alias of a pose (its position `p_track_mm`
    shifted by one of `shifts_mm` along its own axes `R_track`); inf without shifts."""
    d = np.asarray(R_track, dtype=np.float64).T @ (np.asarray(p_mm, float) - np.asarray(p_track_mm, float))
    return min((float(np.linalg.norm(d - np.asarray(s, float))) for s in shifts_mm), default=float("inf"))


def confirmed(edge) -> float:
    """Contour samples of a refined pose confirmed on image edges (the pipeline's comparison:
    support times matches, so that a tiny partly matching contour never beats a whole outline);
    -1 where the refinement gave no pose it measured (EdgeRefinementResult.usable)."""
    return float(edge.support * edge.matches) if edge.usable else -1.0


def resolve_aliases(edge, refine, shifts_mm, margin: float = 1.2, max_turn_deg: float = 3.0):
    """(edge result, shift) of the best among the refined pose `edge` and refinements started
    from it shifted by each of `shifts_mm` (object frame). `refine(R0, t0)` runs the edge
    refinement from a start. A shifted start wins only with `margin` times the confirmed contour
    of the pose, so that noise never swaps a correct pose for its alias, and only turned less than
    `max_turn_deg` from it (an alias is the same orientation one pitch away)."""
    R = np.asarray(edge.R_CM, dtype=np.float64)
    t = np.asarray(edge.t_CM_mm, dtype=np.float64).reshape(3)
    best, best_shift, best_score = edge, (0.0, 0.0, 0.0), margin * max(confirmed(edge), 0.0)
    for shift in shifts_mm:
        alias = refine(R, t + R @ np.asarray(shift, dtype=np.float64))
        score = confirmed(alias)
        if score > best_score and rotation_angle(R, alias.R_CM) > np.radians(max_turn_deg):
            continue
        if score > best_score:
            best, best_shift, best_score = alias, tuple(shift), score
    return best, best_shift
