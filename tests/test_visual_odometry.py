import numpy as np
import pytest
from pydrake.math import RigidTransform
from pydrake.systems.analysis import Simulator
from pydrake.systems.sensors import ImageDepth32F, ImageRgba8U

from hdlr.diagrams.calibration_diagram import make_calibration_diagram
from hdlr.diagrams.crane_station import set_crane_configuration
from hdlr.scenario import load_scenario
from hdlr.systems.visual_odometry import VisualOdometry

PERIOD = 1.0 / 30.0


def _images(color: np.ndarray, depth: np.ndarray):
    height, width = depth.shape
    color_image, depth_image = ImageRgba8U(width, height), ImageDepth32F(width, height)
    color_image.mutable_data[:] = color
    depth_image.mutable_data[:, :, 0] = depth
    return color_image, depth_image


@pytest.fixture(scope="module")
def rendered():
    """Odometry-camera frames of the calibration scene while the slew turns in 1.5 mm steps,
    the true camera motion X_C0C of each, and the diagram's tool mask. Ideal sensing: this tests the
    system's tracking; what realistic sensing does to the calibration is measured by hdlr calibrate."""
    scenario = load_scenario(data="sensing: {preset: ideal}")
    diagram, station = make_calibration_diagram(scenario)
    context = diagram.CreateDefaultContext()
    crane = station.vision.control.station
    stream = station.vision.odometry_stream  # the sensor-modelled, rectified images the loop's odometry reads
    rectifier_context = stream.rectifier.GetMyContextFromRoot(context)
    probe = crane.tcp_probe
    q0 = np.radians(scenario.crane.initial_joint_angles_deg)
    frames, poses = [], []
    for k in range(5):
        q = q0.copy()
        q[0] += 0.00033 * k
        set_crane_configuration(crane, context, q)
        context.SetTime(k * PERIOD)  # each frame its own sensor noise
        frames.append(_images(stream.color_output.Eval(rectifier_context).data,
                              stream.depth_output.Eval(rectifier_context).data[:, :, 0]))
        X_BT = RigidTransform(probe.X_AF_output.Eval(probe.GetMyContextFromRoot(context)))
        poses.append(X_BT @ station.vision.X_TC_true)  # the true camera, mounting error included
    truth = [poses[0].inverse() @ X for X in poses]
    return stream.K, station.valid_mask, frames, truth


def _advance(simulator, dut, k, frame=None, enabled=True):
    """Fixes the inputs for the update at k·PERIOD and runs it."""
    context = simulator.get_mutable_context()
    dut.enabled_input.FixValue(context, [1.0 if enabled else 0.0])
    if frame is not None:
        dut.color_image_input.FixValue(context, frame[0])
        dut.depth_image_32f_input.FixValue(context, frame[1])
    simulator.AdvanceTo(k * PERIOD + 1e-4)


def test_tracks_the_camera(rendered):
    K, mask, frames, truth = rendered
    dut = VisualOdometry(K, valid_mask=mask, period=PERIOD)
    simulator = Simulator(dut)
    context = simulator.get_mutable_context()
    for k, frame in enumerate(frames):
        _advance(simulator, dut, k, frame)
    status = dut.status_output.Eval(context)
    assert status.enabled and status.num_frames == len(frames) and status.num_failures == 0
    assert status.frame_time == pytest.approx((len(frames) - 1) * PERIOD)
    X_C0C = dut.X_C0C_output.Eval(context)
    assert status.X_C0C.IsExactlyEqualTo(X_C0C)
    motion = np.linalg.norm(truth[-1].translation())
    assert motion > 0.005
    assert np.linalg.norm(X_C0C.translation() - truth[-1].translation()) < 0.1 * motion


def test_disabled_reads_no_image(rendered):
    K, mask, _, _ = rendered
    dut = VisualOdometry(K, valid_mask=mask, period=PERIOD)
    simulator = Simulator(dut)
    for k in range(3):  # the image inputs are left unconnected: reading them would throw
        _advance(simulator, dut, k, enabled=False)
    status = dut.status_output.Eval(simulator.get_context())
    assert not status.enabled and status.num_frames == 0


def test_counts_failures_and_restarts_on_enable(rendered):
    K, mask, frames, _ = rendered
    dut = VisualOdometry(K, valid_mask=mask, period=PERIOD)
    simulator = Simulator(dut)
    context = simulator.get_mutable_context()
    _advance(simulator, dut, 0, frames[0])
    blank = _images(frames[0][0].data, np.full(frames[0][1].data.shape[:2], np.nan, np.float32))
    _advance(simulator, dut, 1, blank)
    status = dut.status_output.Eval(context)
    assert status.num_frames == 2 and status.num_failures == 1 and not status.last_success
    assert "valid depth pixels" in status.last_reason
    _advance(simulator, dut, 2, frames[3])
    assert dut.status_output.Eval(context).num_failures == 1  # tracked against frame 0
    assert np.linalg.norm(dut.X_C0C_output.Eval(context).translation()) > 0.003
    _advance(simulator, dut, 3, enabled=False)
    assert not dut.status_output.Eval(context).enabled
    _advance(simulator, dut, 4, frames[3])  # rising edge: a new trajectory with C0 = now
    status = dut.status_output.Eval(context)
    assert status.num_frames == 1 and status.num_failures == 0
    assert dut.X_C0C_output.Eval(context).IsExactlyEqualTo(RigidTransform())


def test_keyframes_keep_realistic_sensor_noise_from_accumulating():
    """Under realistic sensing each frame pair is off by about a millimetre whatever its baseline:
    frame to frame that sums up, against 12 mm keyframes it does not (docs/sensing.md)."""
    from hdlr.perception.odometry import RgbdOdometryAccumulator, VisualOdometryConfig

    scenario = load_scenario(data="sensing: {preset: realistic}")
    diagram, station = make_calibration_diagram(scenario)
    context = diagram.CreateDefaultContext()
    crane, stream = station.vision.control.station, station.vision.odometry_stream
    rectifier_context = stream.rectifier.GetMyContextFromRoot(context)
    q0 = np.radians(scenario.crane.initial_joint_angles_deg)
    frames, poses = [], []
    for k in range(46):  # a 150 mm sweep at the calibration path's 3.3 mm per frame
        q = q0.copy()
        q[0] += 0.0006 * k
        q[1] += 0.0004 * k
        q[4] += 0.0002 * k
        set_crane_configuration(crane, context, q)
        context.SetTime(k * PERIOD)
        frames.append((stream.color_output.Eval(rectifier_context).data[:, :, :3].copy(),
                       stream.depth_output.Eval(rectifier_context).data[:, :, 0].copy()))
        poses.append(RigidTransform(crane.tcp_probe.X_AF_output.Eval(crane.tcp_probe.GetMyContextFromRoot(context)))
                     @ station.vision.X_TC_true)
    truth = (poses[0].inverse() @ poses[-1]).translation()
    errors = {}
    dense = dict(backend="opencv", depth_filter="none")  # the dense odometry these figures are of
    for name, config in (("keyframes", VisualOdometryConfig(keyframe_translation=0.012, keyframe_rotation_deg=1.2,
                                                            **dense)),
                         ("frame_to_frame", VisualOdometryConfig(keyframe_translation=0.0, keyframe_rotation_deg=0.0,
                                                                 **dense))):
        accumulator = RgbdOdometryAccumulator(stream.K, config, static_mask=station.valid_mask)
        for color, depth in frames:
            accumulator.add_frame(color, depth)
        assert accumulator.num_failures == 0
        errors[name] = np.linalg.norm(accumulator.X_C0C.translation() - truth) / np.linalg.norm(truth)
    # measured: 1.1 % against keyframes, 28 % frame to frame
    assert errors["keyframes"] < 0.05 < 0.15 < errors["frame_to_frame"], errors
