"""Unsafe motions counted from made-up references and poses: what must count, and what must not
(a reference outside the joint limits or the workspace, a desired pose jumping faster than the
trajectory limits, the peg touching the slab anywhere but inside a hole's clearance)."""

import math

import numpy as np
import pytest
from pydrake.math import RigidTransform, RotationMatrix

from hdlr.experiments.loggers import RunLogs
from hdlr.experiments.safety import (
    MAX_LISTED_EVENTS,
    PegSlabContact,
    UnsafeEvent,
    peg_slab_contact_events,
    reference_jump_events,
    reference_limit_events,
    unsafe_events,
    unsafe_summary,
)
from hdlr.kinematics import hiab033_kinematics
from hdlr.models.objects import PegGeometry, SlabGeometry, hole_frames
from hdlr.trajectories import MotionLimits

KINEMATICS = hiab033_kinematics()
Q0 = np.radians([0.0, 30.0, -65.0, 0.0, 35.0, 0.0])
LIMITS = MotionLimits(0.10, 0.10, 0.10, 0.15)
DT = 0.1
CLEARANCE_3 = (SlabGeometry().hole_diameters[3] - PegGeometry().diameter) / 2  # 8 mm
X_WO2 = RigidTransform(RotationMatrix.MakeZRotation(0.1) @ RotationMatrix.MakeXRotation(-math.pi / 2),
                       [5.5, 0.1, 1.3])  # any slab pose: only X_O2O1 matters


def times(n):
    return np.arange(n) * DT


def joint_path(q_end, n=21):
    return [KINEMATICS.X_BT(Q0 + s * (np.asarray(q_end) - Q0)) for s in np.linspace(0, 1, n)]


# ---------------------------------------------------------------- references outside the limits


def test_desired_poses_inside_the_limits_do_not_count():
    X_d = joint_path(Q0 + np.radians([10, 5, -5, 10, -10, 20]))
    assert reference_limit_events(KINEMATICS, times(21), [X_d[0]] * 21, X_d, Q0) == []


def test_a_desired_pose_beyond_a_joint_limit_counts_from_the_sample_that_crosses_it():
    q_end = Q0.copy()
    q_end[1] = 1.45  # the lift's upper limit is 1.309 rad; sample 17 is the first beyond it
    events = reference_limit_events(KINEMATICS, times(21), [KINEMATICS.X_BT(Q0)] * 21, joint_path(q_end), Q0)
    assert len(events) == 1  # one event for the whole run of samples beyond the limit
    event = events[0]
    assert event.kind == "reference_outside_limits"
    assert event.start_s == pytest.approx(1.7) and event.end_s == pytest.approx(2.0)
    assert "lift" in event.reason and "limits" in event.reason


def test_a_non_finite_or_unreachable_desired_pose_counts():
    X_d = joint_path(Q0, n=6)
    X_d[2] = RigidTransform(np.full((4, 4), np.nan))
    X_d[4] = RigidTransform([20.0, 0.0, 1.0])  # 20 m away: outside the workspace
    events = reference_limit_events(KINEMATICS, times(6), [X_d[0]] * 6, X_d, Q0)
    assert [(e.start_s, e.end_s) for e in events] == [pytest.approx((0.2, 0.2)), pytest.approx((0.4, 0.4))]
    assert "not finite" in events[0].reason and "unreachable" in events[1].reason


def test_each_goal_outside_the_workspace_counts_once():
    X_start = KINEMATICS.X_BT(Q0)
    reachable = KINEMATICS.X_BT(Q0 + np.radians([5, 3, -3, 0, 2, 0]))
    far = RigidTransform(X_start.rotation(), X_start.translation() + [6.0, 0.0, 0.0])
    nan_goal = RigidTransform(np.full((4, 4), np.nan))
    goals = [X_start] * 3 + [reachable] * 3 + [far] * 4 + [nan_goal] * 2 + [reachable] * 2
    events = reference_limit_events(KINEMATICS, times(14), goals, [X_start] * 14, Q0)
    assert [e.start_s for e in events] == [pytest.approx(0.6), pytest.approx(1.0)]
    assert "outside the workspace" in events[0].reason and "not finite" in events[1].reason
    assert all(e.reason.startswith("goal X_BT_ref refused") for e in events)


# ---------------------------------------------------------------- reference jumps


def _line(speed, n=20, turn_rate=0.0):
    X0 = KINEMATICS.X_BT(Q0)
    return [RigidTransform(X0.rotation() @ RotationMatrix.MakeZRotation(turn_rate * DT * i),
                           X0.translation() + [speed * DT * i, 0.0, 0.0]) for i in range(n)]


def test_motion_at_the_trajectory_limits_is_no_jump():
    assert reference_jump_events(times(20), _line(LIMITS.max_linear_velocity), LIMITS) == []
    assert reference_jump_events(times(20), _line(0.0, turn_rate=LIMITS.max_angular_velocity), LIMITS) == []
    X_d = _line(0.05)
    X_d[7] = RigidTransform(np.full((4, 4), np.nan))  # not a jump (a limit event)
    assert reference_jump_events(times(20), X_d, LIMITS) == []


def test_a_step_or_a_fast_turn_of_the_desired_pose_is_a_jump():
    X_d = _line(0.05)
    for i in range(10, 20):  # a 3 cm step between samples 9 and 10
        X_d[i] = RigidTransform(X_d[i].rotation(), X_d[i].translation() + [0.0, 0.03, 0.0])
    events = reference_jump_events(times(20), X_d, LIMITS)
    assert len(events) == 1 and events[0].kind == "reference_jump"
    assert events[0].start_s == pytest.approx(1.0) and "m/s" in events[0].reason
    turn = _line(0.0, turn_rate=2.0 * LIMITS.max_angular_velocity)
    events = reference_jump_events(times(20), turn, LIMITS)
    assert len(events) == 1 and "rad/s" in events[0].reason
    assert (events[0].start_s, events[0].end_s) == pytest.approx((0.1, 1.9))  # one long event


# ---------------------------------------------------------------- the peg against the slab


def peg_in_slab(lateral=0.0, depth=0.0, tilt_deg=0.0, hole=3):
    """X_O2O1: the peg's axis crossing the front face `lateral` from hole `hole`'s centre along
    O2 x, tilted `tilt_deg` about O2 y there, its tip `depth` along the axis from the face
    (negative: in front of it)."""
    return hole_frames()[hole] @ RigidTransform(
        RotationMatrix.MakeYRotation(math.radians(tilt_deg)), [lateral, 0.0, 0.0]) @ RigidTransform(
        [0.0, 0.0, depth])


def world(X_O2O1_list):
    return [X_WO2 @ X for X in X_O2O1_list], [X_WO2] * len(X_O2O1_list)


@pytest.fixture(scope="module")
def geometry():
    return PegSlabContact()


@pytest.mark.parametrize("lateral, depth, tilt", [
    (0.0, 0.005, 0.0),                       # in the hole, centred
    (CLEARANCE_3 - 0.0002, 0.010, 0.0),      # in the hole, 0.2 mm from its wall
    (0.0, 0.030, 0.0),                       # through the plate (20 mm thick)
    (0.030, -0.0002, 0.0),                   # beside the hole, 0.2 mm in front of the face
    (0.0081, 0.0001, 0.0),                   # off the clearance, but only the chamfer is in
    (0.0, 0.010, 3.0),                       # in the hole, tilted 3 deg
])
def test_inside_a_holes_clearance_or_in_front_of_the_slab_is_no_contact(geometry, lateral, depth, tilt):
    assert geometry.contact(peg_in_slab(lateral, depth, tilt).GetAsMatrix4()) is None


@pytest.mark.parametrize("lateral, depth, tilt, where", [
    (CLEARANCE_3 + 0.0002, 0.010, 0.0, "hole 3"),   # against the hole's wall, 0.2 mm deep
    (0.030, 0.0002, 0.0, "front face"),             # its tip face half over the hole
    (0.060, 0.0005, 0.0, "front face"),             # its tip face 0.5 mm into the front face
    (0.025, 0.025, 32.0, "hole 3"),                 # tilted in the hole: its tip on the wall
    (0.0079, 0.010, -10.0, "hole 3"),               # tilted: the rim presses 0.2 mm into its side
])
def test_touching_the_slab_outside_a_holes_clearance_is_contact(geometry, lateral, depth, tilt, where):
    reason = geometry.contact(peg_in_slab(lateral, depth, tilt).GetAsMatrix4())
    assert reason is not None and where in reason, reason


def test_a_hole_rim_pressing_into_the_peg_is_found_on_the_slab_side():
    # Sampled along the peg only every 5 cm, the peg's points miss the rim pressing into its
    # side; the rim's points inside the peg find it.
    coarse = PegSlabContact(step=0.05)
    X = peg_in_slab(0.0079, 0.010, -10.0).GetAsMatrix4()
    assert coarse.contact(X) is not None
    R, p = X[:3, :3], X[:3, 3]
    assert coarse.slab_depth(coarse.peg_points @ R.T + p).max() <= 0
    assert coarse.peg_depth((coarse.slab_points - p) @ R).max() > 0


def test_contact_events_follow_the_true_poses_between_samples(geometry):
    # Centred into hole 3 and out again: no contact.
    depths = [-0.05, -0.02, 0.0, 0.01, 0.02, 0.01, -0.02]
    X_WO1, X_WO2s = world([peg_in_slab(0.0, d) for d in depths])
    assert peg_slab_contact_events(times(7), X_WO1, X_WO2s, geometry) == []
    # 30 mm off the hole: the tip face meets the front face at sample 2 (not yet in), is in at
    # samples 3-5 and out between samples 5 and 6: one event, from and to between samples.
    X_WO1, X_WO2s = world([peg_in_slab(0.030, d) for d in depths])
    events = peg_slab_contact_events(times(7), X_WO1, X_WO2s, geometry)
    assert len(events) == 1 and events[0].kind == "peg_slab_contact"
    assert 0.2 < events[0].start_s <= 0.2101 and 0.5 < events[0].end_s < 0.6  # 1 mm steps
    # Through the plate 30 mm off the hole between two samples, both contact-free: found by
    # the interpolation.
    X_WO1, X_WO2s = world([peg_in_slab(0.030, -0.01), peg_in_slab(0.030, 0.30)])
    events = peg_slab_contact_events(times(2), X_WO1, X_WO2s, geometry)
    assert len(events) == 1 and 0.0 < events[0].start_s < 0.1


def test_a_slab_moved_into_the_still_peg_is_contact(geometry):
    X_WO1 = X_WO2 @ peg_in_slab(0.0, 0.005)  # in the hole
    bumped = [X_WO2 @ RigidTransform([dx, 0.0, 0.0]) for dx in (0.0, 0.0, 0.02, 0.02)]
    events = peg_slab_contact_events(times(4), [X_WO1] * 4, bumped, geometry)
    assert len(events) == 1 and "hole 3" in events[0].reason and 0.1 < events[0].start_s <= 0.2


# ---------------------------------------------------------------- a case's logs and summary


def test_a_case_counts_every_kind_in_time_order():
    n = 12
    X_d = _line(0.05, n)
    X_d[8] = RigidTransform(X_d[8].rotation(), X_d[8].translation() + [0.0, 0.0, 0.05])  # jump out, back
    X_WO1 = [X_WO2 @ peg_in_slab(0.0, -0.05)] * n
    X_WO1[5] = X_WO2 @ peg_in_slab(0.06, 0.001)
    logs = RunLogs(t=times(n), X_BT_ref=[X_d[0]] * n, X_BT_d=X_d, X_WO1_true=X_WO1, X_WO2_true=[X_WO2] * n)
    events = unsafe_events(logs, KINEMATICS, LIMITS, Q0)
    assert [e.kind for e in events] == ["peg_slab_contact", "reference_jump"]
    assert events[1].start_s == pytest.approx(0.8) and events[1].end_s == pytest.approx(0.9)
    summary = unsafe_summary(events)
    assert summary["unsafe"] == 2 and summary["unsafe_events"][0]["kind"] == "peg_slab_contact"
    assert set(summary["unsafe_events"][0]) == {"kind", "start_s", "end_s", "reason"}


def test_the_summary_counts_all_events_and_lists_the_first():
    events = [UnsafeEvent("reference_jump", i, i, "r") for i in range(MAX_LISTED_EVENTS + 5)]
    summary = unsafe_summary(events)
    assert summary["unsafe"] == MAX_LISTED_EVENTS + 5 and len(summary["unsafe_events"]) == MAX_LISTED_EVENTS
    assert unsafe_summary([]) == {"unsafe": 0, "unsafe_events": []}
