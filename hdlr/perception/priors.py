"""A prior pose for the networks' estimator that carries its own gate.

The estimator's fixed gates (EstimatorConfig.prior_gate_mm/deg, the target's) fit the priors they
were made for: the peg's nominal mount, as far off as its mounting and the camera's allow, and the
slab's last pose carried by the kinematics of a bending boom. A prior known much better (the held
peg's own filtered pose: the peg rides with the camera, so its pose in C does not change) says so
with a `GatedPrior`, and refined poses outside its tighter gate are dropped.
"""

from __future__ import annotations

import dataclasses

from hdlr.kinematics import axis_offset


@dataclasses.dataclass(frozen=True)
class GatedPrior:
    """X_CO (a RigidTransform, m) with its gate: mm, and deg between the z axes (the peg's symmetry
    axis). Reads like the RigidTransform it wraps where the estimator needs a pose."""

    X_CO: object
    gate_mm: float
    gate_deg: float

    def rotation(self):
        return self.X_CO.rotation()

    def translation(self):
        return self.X_CO.translation()


def within_gate(R_CM, t_CM_mm, prior, gate_mm: float, gate_deg: float) -> bool:
    """The pose (R, t mm) lies within the prior's gate: its own for a GatedPrior, else the one given."""
    if isinstance(prior, GatedPrior):
        gate_mm, gate_deg = prior.gate_mm, prior.gate_deg
    dt, angle = axis_offset(t_CM_mm, R_CM, 1000.0 * prior.translation(), prior.rotation().matrix())
    return dt <= gate_mm and angle <= gate_deg
