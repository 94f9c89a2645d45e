"""The fault systems (hdlr/systems/*_faults.py, fault_window, occluder_pose, slab_placement,
frozen_pose), each alone with FixValue."""

import math

import numpy as np
import pytest
from pydrake.geometry import GeometryFrame, SceneGraph
from pydrake.math import RigidTransform
from pydrake.systems.analysis import Simulator
from pydrake.systems.sensors import ImageDepth32F, ImageRgba8U

from hdlr.systems.camera_faults import CameraFaults
from hdlr.systems.encoder_faults import EncoderFaults
from hdlr.systems.estimate_faults import EstimateFaults
from hdlr.systems.fault_window import FaultWindow
from hdlr.systems.frozen_pose import FrozenPose
from hdlr.systems.messages import EstimateSet, ObjectEstimate, SequencerStatus
from hdlr.systems.occluder_pose import PARKED, OccluderPose
from hdlr.systems.slab_placement import SlabPlacement
from hdlr.systems.valve_faults import ValveFaults


def images(value: int, depth: float, width=8, height=6):
    rgba, d = ImageRgba8U(width, height), ImageDepth32F(width, height)
    rgba.mutable_data[:] = value
    d.mutable_data[:] = depth
    return rgba, d


def test_fault_window_from_the_sequencer_status():
    dut = FaultWindow("position", 1.0, 2.0)
    context = dut.CreateDefaultContext()
    status = SequencerStatus(phase="position", phase_start=(("orientation", 0.0), ("position", 10.0)))
    dut.status_input.FixValue(context, status)
    for t, active, elapsed in ((10.5, 0, -0.5), (11.0, 1, 0.0), (12.5, 1, 1.5), (13.0, 0, 2.0)):
        context.SetTime(t)
        assert dut.active_output.Eval(context)[0] == active
        assert dut.elapsed_s_output.Eval(context)[0] == pytest.approx(elapsed)
    dut.status_input.FixValue(context, SequencerStatus())  # the phase has not begun
    assert dut.active_output.Eval(context)[0] == 0
    assert dut.elapsed_s_output.Eval(context)[0] == -math.inf
    with pytest.raises(ValueError, match="phase"):
        FaultWindow("approach", 1.0, 2.0)


@pytest.mark.parametrize("mode", ["blackout", "depth_dropout", "lighting", "garbage"])
def test_camera_faults(mode):
    dut = CameraFaults(mode, 0.3, region=(0.0, 0.0, 0.5, 1.0), gain=0.5, seed=3)
    context = dut.CreateDefaultContext()
    rgba, depth = images(100, 2.0)
    dut.color_image_input.FixValue(context, rgba)
    dut.depth_image_input.FixValue(context, depth)
    dut.active_input.FixValue(context, [0.0])
    np.testing.assert_array_equal(dut.color_image_output.Eval(context).data, rgba.data)
    np.testing.assert_array_equal(dut.depth_image_output.Eval(context).data, depth.data)
    dut.active_input.FixValue(context, [1.0])
    color = dut.color_image_output.Eval(context).data
    d = dut.depth_image_output.Eval(context).data
    if mode == "blackout":
        assert color[..., :3].max() == 0 and d.max() == 0
    elif mode == "depth_dropout":
        assert (color == 100).all() and (d[:, :4] == 0).all() and (d[:, 4:] == 2).all()
    elif mode == "lighting":
        assert (color[..., :3] == 50).all() and (d == 2).all()
    else:
        assert color[..., :3].std() > 30 and d.std() > 0.5 and 0.3 <= d.min() <= d.max() <= 5.0


def advance(dut, context, t):
    """Runs the system's own periodic events up to `t` (its inputs fixed)."""
    simulator = Simulator(dut, context)
    simulator.AdvanceTo(t)
    return simulator.get_context()


def test_frozen_frame_repeats_the_last_frame_before_the_fault():
    dut = CameraFaults("frozen", 0.3)
    context = dut.CreateDefaultContext()
    first, later = images(10, 1.0), images(200, 3.0)
    dut.color_image_input.FixValue(context, later[0])
    dut.depth_image_input.FixValue(context, later[1])
    dut.active_input.FixValue(context, [0.0])
    dut.elapsed_s_input.FixValue(context, [-5.0])  # long before the fault: nothing latched
    context = advance(dut, context, 0.31)
    dut.active_input.FixValue(context, [1.0])
    assert dut.color_image_output.Eval(context).width() == 0  # no frame held yet
    dut.active_input.FixValue(context, [0.0])
    dut.color_image_input.FixValue(context, first[0])
    dut.depth_image_input.FixValue(context, first[1])
    dut.elapsed_s_input.FixValue(context, [-0.3])  # the fault begins in 0.3 s: latched at 0.6
    context = advance(dut, context, 0.61)
    dut.color_image_input.FixValue(context, later[0])
    dut.depth_image_input.FixValue(context, later[1])
    dut.active_input.FixValue(context, [1.0])
    dut.elapsed_s_input.FixValue(context, [0.0])
    context = advance(dut, context, 0.92)  # the fault is on: nothing more is latched
    assert (dut.color_image_output.Eval(context).data == 10).all()
    assert (dut.depth_image_output.Eval(context).data == 1.0).all()
    dut.active_input.FixValue(context, [0.0])
    assert (dut.color_image_output.Eval(context).data == 200).all()


def estimate_set(stamp):
    return EstimateSet(stamp, stamp + 0.306, "oracle",
                       (ObjectEstimate(1, RigidTransform([0, 0, 1.0]), 1.0, "", stamp),))


def test_nan_estimate():
    dut = EstimateFaults("nan")
    context = dut.CreateDefaultContext()
    dut.estimates_input.FixValue(context, estimate_set(0.3))
    dut.active_input.FixValue(context, [0.0])
    assert dut.estimates_output.Eval(context).get(1).X_CO.translation()[2] == 1.0
    dut.active_input.FixValue(context, [1.0])
    out = dut.estimates_output.Eval(context)
    assert np.isnan(out.get(1).X_CO.translation()).all() and out.stamp == 0.3


def test_latency_spike_holds_publications_back():
    dut = EstimateFaults("delay", period_s=0.3, offset_s=0.007, extra_latency_s=0.6)
    context = dut.CreateDefaultContext()
    dut.active_input.FixValue(context, [0.0])
    for k in range(6):  # an estimate set published every period, recorded at 0.007 + 0.3 k
        dut.estimates_input.FixValue(context, estimate_set(0.3 * k))
        context = advance(dut, context, 0.3 * k + 0.1)
    assert dut.estimates_output.Eval(context).stamp == pytest.approx(1.5)  # off: passes through
    dut.active_input.FixValue(context, [1.0])
    # At 1.6 s what arrived at least 0.6 s ago is the set recorded at 0.907 (stamp 0.9).
    assert dut.estimates_output.Eval(context).stamp == pytest.approx(0.9)


def test_encoder_spike():
    dut = EncoderFaults(6, 2, math.radians(3.0))
    context = dut.CreateDefaultContext()
    dut.q_input.FixValue(context, np.arange(6.0))
    dut.active_input.FixValue(context, [0.0])
    np.testing.assert_array_equal(dut.q_output.Eval(context), np.arange(6.0))
    dut.active_input.FixValue(context, [1.0])
    np.testing.assert_allclose(dut.q_output.Eval(context) - np.arange(6.0),
                               [0, 0, math.radians(3.0), 0, 0, 0])
    with pytest.raises(ValueError, match="joint 6"):
        EncoderFaults(6, 6, 0.1)


def test_valve_stuck_and_saturated():
    dut = ValveFaults(6, 1, "stuck", 1.0, 0.001)
    context = dut.CreateDefaultContext()
    dut.u_input.FixValue(context, np.full(6, 0.2))
    dut.active_input.FixValue(context, [0.0])
    context = advance(dut, context, 0.0105)
    dut.u_input.FixValue(context, np.full(6, -0.5))
    dut.active_input.FixValue(context, [1.0])
    context = advance(dut, context, 0.0205)
    np.testing.assert_allclose(dut.u_output.Eval(context), [-0.5, 0.2, -0.5, -0.5, -0.5, -0.5])
    dut.active_input.FixValue(context, [0.0])
    np.testing.assert_allclose(dut.u_output.Eval(context), np.full(6, -0.5))
    saturated = ValveFaults(6, 0, "saturated", -1.0, 0.001)
    context = saturated.CreateDefaultContext()
    saturated.u_input.FixValue(context, np.zeros(6))
    saturated.active_input.FixValue(context, [1.0])
    np.testing.assert_allclose(saturated.u_output.Eval(context), [-1, 0, 0, 0, 0, 0])


def test_frozen_pose():
    dut = FrozenPose(1 / 30)
    context = dut.CreateDefaultContext()
    dut.X_input.FixValue(context, RigidTransform([1.0, 0, 0]))
    dut.active_input.FixValue(context, [0.0])
    context = advance(dut, context, 0.05)
    dut.X_input.FixValue(context, RigidTransform([2.0, 0, 0]))
    dut.active_input.FixValue(context, [1.0])
    context = advance(dut, context, 0.2)
    assert dut.X_output.Eval(context).translation()[0] == 1.0
    dut.active_input.FixValue(context, [0.0])
    assert dut.X_output.Eval(context).translation()[0] == 2.0


def test_occluder_crosses_in_front_of_the_camera():
    scene_graph = SceneGraph()
    source = scene_graph.RegisterSource("occluder")
    frame = scene_graph.RegisterFrame(source, GeometryFrame("occluder"))
    X_FC = RigidTransform([0.0, 0.0, 0.1])
    dut = OccluderPose(frame, 1, X_FC, distance_m=0.6, sweep_half_width_m=0.5, duration_s=2.0)
    context = dut.CreateDefaultContext()
    X_WF = RigidTransform([4.0, 0.0, 1.5])
    dut.body_poses_input.FixValue(context, [RigidTransform(), X_WF])
    dut.active_input.FixValue(context, [0.0])
    dut.elapsed_s_input.FixValue(context, [0.0])
    poses = dut.geometry_pose_output.Eval(context)
    assert poses.value(frame).IsExactlyEqualTo(PARKED)
    dut.active_input.FixValue(context, [1.0])
    for elapsed, x in ((0.0, -0.5), (1.0, 0.0), (2.0, 0.5)):
        dut.elapsed_s_input.FixValue(context, [elapsed])
        p = dut.geometry_pose_output.Eval(context).value(frame).translation()
        np.testing.assert_allclose(p, (X_WF @ X_FC).translation() + [x, 0, 0.6], atol=1e-12)


def test_slab_placement():
    dut = SlabPlacement(0.02)
    context = dut.CreateDefaultContext()
    dut.active_input.FixValue(context, [0.0])
    np.testing.assert_array_equal(dut.x_desired_output.Eval(context), [0, 0])
    dut.active_input.FixValue(context, [1.0])
    np.testing.assert_array_equal(dut.x_desired_output.Eval(context), [0.02, 0])
