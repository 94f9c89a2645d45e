"""The contour tracker follows a rendered sweep from a slightly wrong start, coasts without a jump on a
blank frame, is lost after coasting too long and recovers from a re-initialisation at the step limit;
the PoseTracker system does the same from its ports in a Simulator."""

import math

import numpy as np
import pytest
from flat_render import K, render, rotation, sweep

from hdlr.kinematics import rotation_angle
from hdlr.perception.pose_tracker import (
    ContourTracker,
    PoseTrackerConfig,
    RegionOfInterest,
    step_towards,
    track_objects,
)

R_SLAB, T_SLAB = rotation([0.1, -0.15, 0.02]), np.array([-60.0, 30.0, 900.0])
R_PEG, T_PEG = rotation([0.22, -0.16, 1.72]), np.array([10.0, 60.0, 460.0])
WRONG = rotation([0.02, 0.01, -0.015]), np.array([3.0, -2.0, 8.0])  # 1.4 deg, 9 mm
_FRAMES = {}


def _sequence(frames=16):
    """A camera sweeping sideways (2 mm and 0.05 deg yaw per frame) before the slab, holding the peg."""
    if frames not in _FRAMES:
        poses = sweep(frames, [0, 0, 0], [2.0, 0.3, 0.0], R_SLAB, T_SLAB, R_PEG, T_PEG, yaw_deg_per_frame=0.05)
        _FRAMES[frames] = poses, [render(p)[0] for p in poses]
    return _FRAMES[frames]


def _errors(obj_id, track, truth):
    R, t = truth
    if obj_id == 1:  # symmetric about its axis: the axes' angle
        angle = math.degrees(math.acos(np.clip(track.R_published[:, 2] @ R[:, 2], -1, 1)))
    else:
        angle = math.degrees(rotation_angle(R, track.R_published))
    return float(np.linalg.norm(track.t_published_mm - t)), angle


def _start(poses):
    trackers = {i: ContourTracker(i) for i in (1, 2)}
    tracks = {i: trackers[i].reinitialize(trackers[i].initial(), WRONG[0] @ poses[0][i][0], poses[0][i][1] + WRONG[1])
              for i in (1, 2)}
    return trackers, tracks


def test_tracks_a_sweep_from_a_wrong_start():
    poses, images = _sequence()
    trackers, tracks = _start(poses)
    errors = {1: [], 2: []}
    for truth, image in zip(poses, images):
        tracks = track_objects(trackers, tracks, image, K)
        for i in (1, 2):
            assert tracks[i].status == "tracking" and tracks[i].confidence > 0.8, tracks[i].reason
            errors[i].append(_errors(i, tracks[i], truth[i]))
    for i in (1, 2):
        e = np.array(errors[i][3:])  # after three frames from 9 mm / 1.4 deg off
        # Measured on these 16 ideal frames (median, max): peg 0.33 / 0.49 mm, 0.07 / 0.07 deg; slab
        # 0.42 / 0.72 mm, 0.28 / 0.45 deg.
        assert np.median(e[:, 0]) < 1.0 and np.median(e[:, 1]) < 0.4, (i, np.median(e, axis=0))
        assert e[:, 0].max() < 5.0 and e[:, 1].max() < 0.8, (i, e.max(axis=0))


def test_blank_frames_coast_without_a_jump_then_lose_and_reinit_recovers():
    poses, images = _sequence()
    trackers, tracks = _start(poses)
    config = trackers[2].config
    for image in images[:4]:
        tracks = track_objects(trackers, tracks, image, K)
    held = tracks[2]
    blank = np.full_like(images[0], 50)
    tracks = track_objects(trackers, tracks, blank, K)
    coasting = tracks[2]
    assert coasting.status == "coasting" and coasting.coasting and coasting.reason
    assert np.array_equal(coasting.t_published_mm, held.t_published_mm)  # held, not moved
    # The next real frame confirms the pose again.
    tracks = track_objects(trackers, tracks, images[4], K)
    assert tracks[2].status == "tracking" and _errors(2, tracks[2], poses[4][2])[0] < 2.0
    for _ in range(config.max_coast_frames + 1):
        tracks = track_objects(trackers, tracks, blank, K)
    assert tracks[2].status == "lost" and not tracks[2].has_pose
    assert trackers[2].step(tracks[2], images[5], K).status == "lost"  # stays lost until re-initialised
    # Re-initialised 1.4 deg / 9 mm off the truth of frame 5: the tracked pose jumps, the published one
    # moves at most max_step_mm per frame and converges.
    truth = poses[5][2]
    tracks[2] = trackers[2].reinitialize(tracks[2], WRONG[0] @ truth[0], truth[1] + WRONG[1])
    previous = tracks[2].t_published_mm
    for _ in range(4):
        tracks = track_objects(trackers, tracks, images[5], K)
        assert np.linalg.norm(tracks[2].t_published_mm - previous) <= config.max_step_mm + 1e-9
        previous = tracks[2].t_published_mm
    assert tracks[2].status == "tracking"
    error_mm, error_deg = _errors(2, tracks[2], truth)
    assert error_mm < 1.5 and error_deg < 0.5, (error_mm, error_deg)


def test_offer_replaces_only_a_worse_track():
    poses, images = _sequence()
    tracker = ContourTracker(2)
    truth = poses[0][2]
    good = tracker.step(tracker.reinitialize(tracker.initial(), *truth), images[0], K)
    far_R, far_t = rotation([0.0, 0.0, 0.04]) @ truth[0], truth[1] + [25.0, 0.0, 0.0]
    kept, taken = tracker.offer(good, far_R, far_t, images[0], K)
    assert not taken and kept is good
    lost = tracker.initial()
    fresh, taken = tracker.offer(lost, *truth, images[0], K)
    assert taken and fresh.status == "tracking"


def test_step_towards_is_bounded():
    R0, t0 = np.eye(3), np.zeros(3)
    R1, t1 = rotation([0.0, 0.0, math.radians(10.0)]), np.array([30.0, 40.0, 0.0])
    R, t = step_towards(R0, t0, R1, t1, 10.0, 2.0)
    assert np.linalg.norm(t) == pytest.approx(10.0) and np.allclose(t / 10.0, [0.6, 0.8, 0.0])
    assert math.degrees(rotation_angle(R0, R)) == pytest.approx(2.0)
    assert math.degrees(rotation_angle(R, R1)) == pytest.approx(8.0)
    R, t = step_towards(R0, t0, R1, t1, 100.0, 20.0)
    assert np.allclose(R, R1) and np.allclose(t, t1)


def test_region_of_interest_moves_and_scales_the_camera():
    roi = RegionOfInterest(100, 50, 400, 300, 0.5)
    K_roi = roi.K(K)
    p = np.array([0.1, -0.05, 1.0])
    uv = (K @ p)[:2]
    uv_roi = (K_roi @ p)[:2]
    assert np.allclose(uv_roi, (uv - [100, 50] + 0.5) * 0.5 - 0.5)
    image = np.zeros((720, 1280, 3), np.uint8)
    assert roi.image(image).shape == (150, 200, 3)


def test_system_tracks_reinitialises_and_coasts_in_a_simulator():
    from pydrake.common.value import Value
    from pydrake.math import RigidTransform, RotationMatrix
    from pydrake.systems.analysis import Simulator
    from pydrake.systems.sensors import ImageRgba8U

    from hdlr.systems.messages import EstimateSet, ObjectEstimate
    from hdlr.systems.pose_tracker import PoseTracker

    poses, images = _sequence()
    period = 1.0 / 30.0
    dut = PoseTracker(K, obj_ids=(2,), config=PoseTrackerConfig(), period=period)
    simulator = Simulator(dut)
    context = simulator.get_mutable_context()

    def show(image):
        rgba = ImageRgba8U(image.shape[1], image.shape[0])
        rgba.mutable_data[:, :, :3] = image
        rgba.mutable_data[:, :, 3] = 255
        dut.color_image_input.FixValue(context, Value(rgba))

    show(images[0])
    simulator.AdvanceTo(0.5 * period)
    assert dut.estimates_output.Eval(context).get(2).reason == "not initialised"  # no network pose yet
    R, t = WRONG[0] @ poses[0][2][0], poses[0][2][1] + WRONG[1]
    network = ObjectEstimate(2, RigidTransform(RotationMatrix(R), t / 1000.0), score=0.9, stamp=0.0)
    dut.initial_estimates_input.FixValue(context, Value(EstimateSet(0.0, 0.3, "network", (network,))))
    for k in range(1, 4):
        show(images[k - 1])
        simulator.AdvanceTo((k + 0.5) * period)
    estimate = dut.estimates_output.Eval(context).get(2)
    assert estimate.valid and estimate.status == "tracking" and not estimate.coasting
    assert estimate.reinitializations == 1 and estimate.score > 0.8
    assert np.linalg.norm(estimate.X_CO.translation() * 1000.0 - poses[2][2][1]) < 1.5
    held = estimate.X_CO
    dut.color_image_input.FixValue(context, Value(ImageRgba8U(1280, 720)))  # an all-zero frame
    simulator.AdvanceTo(4.5 * period)
    estimate = dut.estimates_output.Eval(context).get(2)
    assert estimate.valid and estimate.coasting and estimate.note.startswith("coasting")
    assert np.allclose(estimate.X_CO.GetAsMatrix4(), held.GetAsMatrix4())
