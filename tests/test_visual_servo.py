"""The servo mode in the closed loop: the trained networks initialise the PoseTracker, the
VisualServo turns the peg onto the hole's normal; a 1 s camera blackout in the middle makes the
tracker lose both objects, the servo hold its reference, and the networks re-initialise the tracker
so that the orientation servo converges afterwards — without a reference jump."""

import math

import numpy as np
import pytest

from hdlr.diagrams.pipeline import make_pipeline
from hdlr.experiments.simulate import simulate
from hdlr.kinematics import rotation_angle
from hdlr.scenario import load_scenario
from hdlr.systems.pose_estimator import NetworkEstimator

BLACKOUT = (1.6, 1.0)  # start, duration (s): mid-servo, the case's orientation not yet converged
SERVO = ("{sequencer: {mode: servo}, sensing: {preset: ideal}, faults: {camera_blackout: "
         f"{{phase: '', start_s: {BLACKOUT[0]}, duration_s: {BLACKOUT[1]}}}}}}}")

pytestmark = pytest.mark.skipif(not NetworkEstimator.available(), reason="network weights not in this checkout")


@pytest.fixture(scope="module")
def servo_run():
    scenario = load_scenario(data=[SERVO])
    diagram, pipeline = make_pipeline(scenario)
    sequencer, tracker = pipeline.sequencer, pipeline.tracker
    rows = []

    def record(context):
        status = sequencer.status_output.Eval(sequencer.GetMyContextFromRoot(context))
        ref = sequencer.X_BT_ref_output.Eval(sequencer.GetMyContextFromRoot(context))
        tracked = tracker.estimates_output.Eval(tracker.GetMyContextFromRoot(context))
        rows.append((context.get_time(), status, ref, tracked))

    simulate(diagram, scenario, pipeline.vision.control.station, end_time=9.0,
             step_s=scenario.sequencer.servo.period_s, on_step=record,
             stop=lambda context: rows[-1][1].phase != "orientation")
    return scenario, rows


def test_the_orientation_servo_converges_after_a_blackout_and_starts_the_calibration(servo_run):
    scenario, rows = servo_run
    t_end, status, _, _ = rows[-1]
    assert status.phase == "calibration", (status.phase, status.reason, status.note)
    assert status.orientation_error_deg < scenario.sequencer.orientation_tolerance_deg
    assert t_end > sum(BLACKOUT)  # not before the blackout was over
    # The servo ran (one servo phase = one command), and every reference was finite.
    assert status.count("orientation") == 1
    assert all(np.isfinite(ref.GetAsMatrix4()).all() for _, _, ref, _ in rows)


def test_the_blackout_holds_the_reference_and_the_networks_reinitialise_the_tracker(servo_run):
    scenario, rows = servo_run
    start, duration = BLACKOUT
    during = [r for r in rows if start + 0.2 < r[0] < start + duration]
    assert during, "the blackout fell outside the orientation servo"
    # The tracker loses the objects (coasting, then lost) and the servo says it holds.
    assert any(e.status in ("coasting", "lost") for _, _, _, tracked in during for e in tracked.estimates)
    assert all(status.note.startswith("holding") for _, status, _, _ in during[1:])
    held = [ref for _, _, ref, _ in during[1:]]
    assert all(ref.IsExactlyEqualTo(held[0]) for ref in held)
    # After it, the tracker is re-initialised from the networks and tracks again.
    before = max(e.reinitializations for e in during[0][3].estimates)
    after = rows[-1][3]
    assert all(e.status == "tracking" for e in after.estimates)
    assert min(e.reinitializations for e in after.estimates) > before


def test_no_reference_jump(servo_run):
    scenario, rows = servo_run
    servo = scenario.sequencer.servo
    refs = [ref for _, _, ref, _ in rows]
    for a, b in zip(refs, refs[1:]):
        assert np.linalg.norm(b.translation() - a.translation()) <= servo.max_step_m + 1e-9
        assert math.degrees(rotation_angle(a.rotation(), b.rotation())) <= servo.max_step_deg + 1e-9
