"""The plausibility checks and the ConsistencyChecker's step, without a simulator."""

import numpy as np
from pydrake.math import RigidTransform, RollPitchYaw, RotationMatrix

from hdlr import consistency
from hdlr.consistency import ConsistencyConfig
from hdlr.systems.messages import EstimateSet, ObjectEstimate


def _R(rpy_deg):
    return RotationMatrix(RollPitchYaw(np.radians(rpy_deg)))


def test_consistency_checks_name_the_failure():
    c = ConsistencyConfig()
    R_look = _R([-90, 0, -90])  # a camera looking along base +x, level
    upright = RigidTransform(RotationMatrix(), [0, 0, 1.0])  # slab frame = camera frame
    assert consistency.check_slab(upright, R_look, c) == ""
    upside_down = RigidTransform(_R([0, 0, 180]), [0, 0, 1.0])
    assert "upright" in consistency.check_slab(upside_down, R_look, c)
    turned_away = RigidTransform(_R([0, 80, 0]), [0, 0, 1.0])
    assert "facing" in consistency.check_slab(turned_away, R_look, c)
    assert "distance" in consistency.check_slab(RigidTransform([0, 0, 5.0]), R_look, c)
    nominal = RigidTransform([0, 0.1, 0.4])
    assert consistency.check_peg(nominal, nominal, c) == ""
    assert "mount" in consistency.check_peg(RigidTransform([0, 0.2, 0.4]), nominal, c)
    assert "jumped" in consistency.check_jump(RigidTransform([0.2, 0, 1]), RigidTransform([0, 0, 1]), c)
    assert consistency.check_jump(RigidTransform([0.01, 0, 1]), RigidTransform([0, 0, 1]), c) == ""
    assert "apart" in consistency.check_pair(RigidTransform([0, 0, 0.4]), RigidTransform([0, 0, 3.5]), c)
    nan = RigidTransform(RotationMatrix(), [np.nan, 0, 1])
    assert "non-finite" in consistency.check_slab(nan, R_look, c)


X_BT = RigidTransform(_R([-90, 0, -90]), [4.5, 0, 1.5])  # the camera looks along base +x
X_CO1_NOMINAL = RigidTransform([0.0, 0.15, 0.45])
SLAB = RigidTransform([0.0, 0.1, 1.0])


def _set(stamp, peg, slab):
    return EstimateSet(stamp, stamp + 0.3, "network", (
        ObjectEstimate(1, peg, 0.9, "", stamp), ObjectEstimate(2, slab, 0.7, "", stamp)))


def _check(estimates, previous=None, X_BT_measured=X_BT, config=None):
    return consistency.check_estimates(estimates, previous or {}, X_BT_measured, X_CO1_NOMINAL,
                                       1, 2, config or ConsistencyConfig(max_target_shift=0.0, peg_track_tolerance=0.0))


def test_check_estimates_accepts_remembers_and_labels():
    checked, previous, rejected = _check(_set(0.3, X_CO1_NOMINAL, SLAB))
    assert rejected == 0 and checked.get(1).valid and checked.get(2).valid
    assert (checked.stamp, checked.published, checked.source) == (0.3, 0.6, "network+checked")
    assert previous[2][0].IsExactlyEqualTo(SLAB) and previous[2][1] == 0.3
    # A jump against the last accepted look is rejected and not remembered.
    jump = RigidTransform([0.3, 0.1, 1.0])
    checked, after, rejected = _check(_set(0.6, X_CO1_NOMINAL, jump), previous)
    assert rejected == 1 and checked.get(2).reason.startswith("rejected: jump: jumped 300 mm")
    assert checked.get(2).X_CO is not None and after[2] == previous[2]
    # ... but not against a look older than jump_max_age_s.
    checked, _, rejected = _check(_set(2.0, X_CO1_NOMINAL, jump), previous)
    assert rejected == 0 and checked.get(2).valid
    # The pair check names the slab; the peg stays accepted.
    far = RigidTransform([0.0, 0.1, 2.99])
    far_peg = RigidTransform([0.0, 0.15, 0.45 - 0.02])
    config = ConsistencyConfig(object_distance_range=[0.0, 1.0], max_target_shift=0.0, peg_track_tolerance=0.0)
    checked, _, rejected = consistency.check_estimates(
        _set(0.3, far_peg, far), {}, X_BT, X_CO1_NOMINAL, 1, 2, config)
    assert rejected == 1 and checked.get(1).valid
    assert checked.get(2).reason.startswith("rejected: pair: objects")


def test_the_first_slab_position_needs_agreeing_looks_before_it_is_remembered():
    config = ConsistencyConfig(peg_track_tolerance=0.0)
    near = RigidTransform([0.01, 0.1, 1.0])
    # an outlier first look, then the slab twice: the outlier is never remembered
    outlier = RigidTransform([-0.7, 0.2, 2.4])
    checked, previous, rejected = _check(_set(0.3, X_CO1_NOMINAL, outlier), config=config)
    assert rejected == 1 and checked.get(1).valid
    assert checked.get(2).reason == "rejected: target: awaiting confirmation (1 of 2 looks agree)"
    assert consistency.TARGET_IN_BASE not in previous and 2 not in previous
    checked, previous, rejected = _check(_set(0.6, X_CO1_NOMINAL, SLAB), previous, config=config)
    assert rejected == 1 and checked.get(2).reason.endswith("(1 of 2 looks agree)")
    checked, previous, rejected = _check(_set(0.9, X_CO1_NOMINAL, near), previous, config=config)
    assert rejected == 0 and checked.get(2).valid
    assert previous[consistency.TARGET_IN_BASE][0].IsNearlyEqualTo(X_BT @ near, 1e-12)
    assert previous[consistency.TARGET_CANDIDATES] == ()
    # one look is enough with target_confirmations 1
    checked, _, rejected = _check(_set(0.3, X_CO1_NOMINAL, SLAB),
                                  config=ConsistencyConfig(target_confirmations=1, peg_track_tolerance=0.0))
    assert rejected == 0 and checked.get(2).valid


def test_the_slab_may_not_move_in_the_base_however_old_the_last_look():
    config = ConsistencyConfig()
    _, previous, _ = _check(_set(0.0, X_CO1_NOMINAL, SLAB), config=config)
    _, previous, _ = _check(_set(0.3, X_CO1_NOMINAL, SLAB), previous, config=config)
    assert previous[consistency.TARGET_IN_BASE][0].IsNearlyEqualTo(X_BT @ SLAB, 1e-12)
    # a box 2 m further away, long after: rejected, the remembered slab kept
    box = RigidTransform([-0.7, 0.2, 2.4])
    checked, after, rejected = _check(_set(30.0, X_CO1_NOMINAL, box), previous, config=config)
    assert rejected == 1 and checked.get(2).reason.startswith("rejected: target: ")
    assert after[consistency.TARGET_IN_BASE] == previous[consistency.TARGET_IN_BASE]
    # the camera moved 0.2 m sideways and sees the same slab from there: accepted
    moved = X_BT @ RigidTransform([0.2, 0.0, 0.0])
    seen = moved.inverse() @ X_BT @ SLAB
    checked, _, rejected = _check(_set(30.0, X_CO1_NOMINAL, seen), previous, moved, config)
    assert rejected == 0 and checked.get(2).valid


def test_check_estimates_without_kinematics_rejects_every_valid_estimate():
    estimates = EstimateSet(0.3, 0.6, "oracle", (
        ObjectEstimate(1, X_CO1_NOMINAL, 1.0, "", 0.3),
        ObjectEstimate(2, None, 0.0, "not detected: dropout", 0.3)))
    checked, previous, rejected = _check(estimates, X_BT_measured=RigidTransform([np.nan, 0, 0]))
    assert rejected == 1 and previous == {}
    assert checked.get(1).reason == "rejected: non-finite X_BT_measured"
    assert checked.get(2).reason == "not detected: dropout"


def test_the_peg_is_confirmed_then_held_to_its_track_in_the_camera():
    """The peg rides with the camera: two agreeing looks make its track; an estimate 43 mm short and
    3.8 deg tilted (a test-campaign case's RGB pose, inside the mount check) is then rejected, one a
    few mm and tenths of a degree off, or spun about its axis, is not."""
    # the mount check as the loop widens it for the camera's mounting tolerance (peg_check_for_mount)
    config = ConsistencyConfig(max_target_shift=0.0, peg_mount_tolerance=0.06, peg_mount_tolerance_deg=10.0)
    true = RigidTransform(RollPitchYaw(np.radians([1.0, -0.5, 0.0])), [0.01, 0.15, 0.45])
    checked, previous, rejected = _check(_set(0.3, true, SLAB), config=config)
    assert checked.get(1).reason == "rejected: peg track: awaiting confirmation (1 of 2 looks agree)"
    assert consistency.PEG_TRACK not in previous and 1 not in previous
    near = RigidTransform(true.rotation() @ RollPitchYaw(np.radians([0.4, 0.0, 0.0])).ToRotationMatrix(),
                          true.translation() + [0.002, 0.0, -0.006])
    checked, previous, rejected = _check(_set(0.6, near, SLAB), previous, config=config)
    assert checked.get(1).valid and previous[consistency.PEG_TRACK].IsExactlyEqualTo(near)
    tilt = RollPitchYaw(np.radians([3.8, 0.0, 0.0])).ToRotationMatrix()
    short = RigidTransform(true.rotation() @ tilt, true.translation() - [0.0, 0.0, 0.043])
    assert consistency.check_peg(short, X_CO1_NOMINAL, config) == ""
    checked, after, rejected = _check(_set(0.9, short, SLAB), previous, config=config)
    assert rejected == 1 and checked.get(1).reason == ("rejected: peg track: 37 mm, 3.4 deg from its confirmed "
                                                          "pose in the camera > 15 mm, 2.5 deg")  # from `near`
    assert after[consistency.PEG_TRACK].IsExactlyEqualTo(near) and after[1] == previous[1]
    spun = RigidTransform(true.rotation() @ RollPitchYaw(0.0, 0.0, np.radians(5.0)).ToRotationMatrix(),
                         true.translation())
    checked, _, rejected = _check(_set(1.2, spun, SLAB), after, config=config)
    assert rejected == 0 and checked.get(1).valid
    # a first look that disagrees with the next starts the run again
    checked, previous, _ = _check(_set(0.3, short, SLAB), config=config)
    checked, previous, _ = _check(_set(0.6, true, SLAB), previous, config=config)
    assert checked.get(1).reason.endswith("(1 of 2 looks agree)")
    checked, previous, _ = _check(_set(0.9, near, SLAB), previous, config=config)
    assert checked.get(1).valid and previous[consistency.PEG_TRACK].IsExactlyEqualTo(near)
