"""The simulate() harness: seeding, initial state, stepping (events, end time, stop condition,
per-step callback), progress that stays readable in a log file, and the framed replay view."""

import base64
import io
import math
import re

import numpy as np
import pytest
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.primitives import LogVectorOutput

from hdlr.diagrams.crane_control import add_crane_control, export_control_ports
from hdlr.experiments.simulate import (
    MESHCAT_FIELD_OF_VIEW_DEG,
    Progress,
    replay_camera_pose,
    scene_points_W,
    simulate,
)
from hdlr.scenario import load_scenario

# Encoder noise well above the quantization step, so that two noise streams differ at once.
NOISY = "encoder: {noise_std_rad: 1.0e-4}"


def control_diagram(scenario, meshcat=None):
    builder = DiagramBuilder()
    control = add_crane_control(builder, scenario, meshcat)
    export_control_ports(builder, control)
    logger = LogVectorOutput(control.station.encoders.q_output, builder, scenario.crane.time_step)
    return builder.Build(), control, logger


def encoder_log(seed: int, duration: float = 0.05) -> np.ndarray:
    scenario = load_scenario(data=[NOISY, f"random_seed: {seed}"])
    diagram, control, logger = control_diagram(scenario)
    X_BT_start = control.station.kinematics.X_BT(np.radians(scenario.crane.initial_joint_angles_deg))
    run = simulate(diagram, scenario, control.station, end_time=duration,
                   prepare=lambda context: diagram.GetInputPort("X_BT_ref").FixValue(
                       context, X_BT_start))
    return logger.FindLog(run.context).data()


def test_the_seed_draws_the_encoder_noise():
    a, b, again = encoder_log(1), encoder_log(2), encoder_log(1)
    assert a.shape == b.shape and a.shape[1] >= 50
    assert not np.array_equal(a, b)  # another seed, other noise
    np.testing.assert_array_equal(a, again)  # the same seed, the same run


def test_the_positioning_pipeline_is_seeded_too():
    # `hdlr run` and every campaign case: the encoder noise follows scenario.random_seed.
    from hdlr.diagrams.pipeline import make_pipeline

    def q_after(seed):
        scenario = load_scenario(data=["perception: {estimator: oracle, odometry: oracle}", NOISY,
                                       f"random_seed: {seed}"])
        diagram, pipeline = make_pipeline(scenario)
        station = pipeline.vision.control.station
        run = simulate(diagram, scenario, station, end_time=0.02)
        return station.encoders.q_output.Eval(station.encoders.GetMyContextFromRoot(run.context))

    q1, q2, q1_again = q_after(1), q_after(2), q_after(1)
    assert not np.array_equal(q1, q2)
    np.testing.assert_array_equal(q1, q1_again)


def test_starts_at_rest_at_the_initial_angles_and_refuses_angles_outside_the_limits():
    scenario = load_scenario(data="encoder: {noise_std_rad: 0.0}")
    diagram, control, _ = control_diagram(scenario)
    X_BT_start = control.station.kinematics.X_BT(np.radians(scenario.crane.initial_joint_angles_deg))
    hold = lambda context: diagram.GetInputPort("X_BT_ref").FixValue(context, X_BT_start)  # noqa: E731
    run = simulate(diagram, scenario, control.station, end_time=0.0, prepare=hold)
    q = control.station.encoders.q_output.Eval(control.station.encoders.GetMyContextFromRoot(run.context))
    np.testing.assert_allclose(q, np.radians(scenario.crane.initial_joint_angles_deg),
                               atol=scenario.encoder.resolution_rad)
    scenario.crane.initial_joint_angles_deg[1] = 170.0
    with pytest.raises(ValueError, match="outside the joint limits"):
        simulate(diagram, scenario, control.station, end_time=0.1, prepare=hold)


def test_events_end_time_stop_and_per_step_callback():
    scenario = load_scenario()
    diagram, control, _ = control_diagram(scenario)
    X_BT_start = control.station.kinematics.X_BT(np.radians(scenario.crane.initial_joint_angles_deg))
    hold = lambda context: diagram.GetInputPort("X_BT_ref").FixValue(context, X_BT_start)  # noqa: E731
    steps, fired = [], []
    run = simulate(diagram, scenario, control.station, end_time=0.25, step_s=0.1,
                   events=[(0.123, lambda context: fired.append(context.get_time()))],
                   on_step=lambda context: steps.append(context.get_time()), prepare=hold)
    # Steps of 0.1 s, cut short at the event and at the end time; the event runs once, on time.
    np.testing.assert_allclose(steps, [0.0, 0.1, 0.123, 0.223, 0.25], atol=1e-12)
    assert fired == [pytest.approx(0.123, abs=1e-12)]
    assert run.sim_time_s == pytest.approx(0.25) and run.replay is None and run.wall_time_s > 0

    # An end time that moves: infinite until something happens, then that time plus a hold.
    steps.clear()
    end = [math.inf]

    def end_time(context):
        if end[0] == math.inf and context.get_time() >= 0.2 - 1e-9:
            end[0] = context.get_time() + 0.05
        return end[0]

    run = simulate(diagram, scenario, control.station, end_time=end_time, step_s=0.1, prepare=hold,
                   on_step=lambda context: steps.append(context.get_time()))
    assert run.sim_time_s == pytest.approx(0.25)
    run = simulate(diagram, scenario, control.station, end_time=10.0, step_s=0.1, prepare=hold,
                   stop=lambda context: context.get_time() >= 0.3 - 1e-9)
    assert run.sim_time_s == pytest.approx(0.3)


def test_progress_to_a_file_is_a_few_plain_lines():
    clock = iter(np.arange(0.0, 100.0, 0.01))
    stream = io.StringIO()
    progress = Progress("run", end_time=20.0, stream=stream, interval_s=5.0,
                        clock=lambda: float(next(clock)))
    for k in range(1, 2001):  # 2000 updates over 20 s of wall time
        progress.update(0.01 * k, note="orientation: look")
    progress.close(20.0, note="done")
    lines = stream.getvalue().splitlines()
    assert 3 <= len(lines) <= 5, lines  # one every 5 s and one at the end, not 2000
    assert "\r" not in stream.getvalue()
    assert lines[0].startswith("run: ") and "/20.0 sim s" in lines[0] and "orientation" in lines[0]
    assert "finished (done)" in lines[-1]


def test_simulate_progress_to_a_file_stays_short():
    scenario = load_scenario()
    diagram, control, _ = control_diagram(scenario)
    X_BT_start = control.station.kinematics.X_BT(np.radians(scenario.crane.initial_joint_angles_deg))
    stream = io.StringIO()
    simulate(diagram, scenario, control.station, end_time=0.2, step_s=0.001, progress=True,
             progress_stream=stream, label="move",
             prepare=lambda context: diagram.GetInputPort("X_BT_ref").FixValue(context, X_BT_start))
    lines = stream.getvalue().splitlines()
    assert 1 <= len(lines) <= 3 and lines[-1].startswith("move: 0.2/0.2 sim s"), lines  # 200 steps


def test_the_replay_view_holds_the_scene():
    rng = np.random.default_rng(3)
    points = np.vstack([[0.0, 0.0, 0.0], rng.uniform([1, -2, 0], [5, 2, 2], (20, 3))])
    camera, target = replay_camera_pose(points, margin=0.0)
    view = (target - camera) / np.linalg.norm(target - camera)
    for p in points:
        ray = (p - camera) / np.linalg.norm(p - camera)
        assert math.degrees(math.acos(np.clip(ray @ view, -1, 1))) < MESHCAT_FIELD_OF_VIEW_DEG / 2
    assert camera[2] > target[2]  # from above


def test_replay_opens_framed_on_the_pipeline_scene():
    from hdlr.diagrams.pipeline import make_pipeline
    from hdlr.experiments.simulate import loopback_meshcat

    scenario = load_scenario(data="perception: {estimator: oracle, odometry: oracle}")
    meshcat = loopback_meshcat()
    diagram, pipeline = make_pipeline(scenario, meshcat)
    station = pipeline.vision.control.station
    run = simulate(diagram, scenario, station, end_time=0.05, meshcat=meshcat)
    points = scene_points_W(station, run.context)
    # The crane base, the slab and the camera at the tcp are among the framed points.
    p_WO2 = np.asarray(scenario.scene.objects.p_WO2)
    assert np.min(np.linalg.norm(points - p_WO2, axis=1)) < 0.2
    assert np.linalg.norm(points[0]) < 0.5
    commands = [base64.b64decode(data) for data in re.findall(
        r"data:application/octet-binary;base64,([A-Za-z0-9+/=]+)", run.replay)]
    assert any(b"set_target" in command for command in commands)  # the page opens aimed


def test_the_replay_server_listens_on_loopback_only():
    import os
    import shutil
    import subprocess

    if shutil.which("ss") is None:
        pytest.skip("ss (iproute2) is not installed: cannot list listening sockets")
    from hdlr.experiments.simulate import loopback_meshcat

    meshcat = loopback_meshcat()
    port = meshcat.port()
    listening = [line.split()[3] for line in subprocess.run(
        ["ss", "-ltnH"], capture_output=True, text=True, check=True).stdout.splitlines()
        if line.split()[3].endswith(f":{port}")]
    assert listening, f"nothing listens on the meshcat port {port} (pid {os.getpid()})"
    assert all(address.rsplit(":", 1)[0] in ("127.0.0.1", "[::1]", "[::ffff:127.0.0.1]")
               for address in listening), listening
