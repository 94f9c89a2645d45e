import dataclasses
import math
from pathlib import Path

import numpy as np
import pytest
from pydrake.common.yaml import yaml_load_typed
from pydrake.math import RigidTransform, RotationMatrix

from hdlr.calibration.config import CalibrationConfig
from hdlr.calibration.hybrid_mixture import register_hybrid_mixture
from hdlr.calibration.matching import METHODS, calibrate, kinematic_camera_pose
from hdlr.calibration.synthetic import SyntheticCalibrationConfig, make_synthetic_case
from hdlr.calibration.trajectory import DegenerateCalibrationError, PoseTrajectory
from hdlr.kinematics import rotation_angle

CONFIG = CalibrationConfig()
SEEDS = range(5)


def _errors(result, case):
    rotation = math.degrees(rotation_angle(result.R_BC, case.X_BC0_kinematic.rotation()))
    position = np.linalg.norm(result.X_BC0.translation() - case.X_BC0_kinematic.translation())
    return rotation, position


def test_hybrid_mixture_recovers_camera_with_realistic_vo_noise():
    # Default synthetic case: 2° camera mounting error, 0.5° boom bending, 0.3 mm / 0.05° VO noise.
    for seed in SEEDS:
        case = make_synthetic_case(np.random.default_rng(seed))
        result = calibrate(case.vo, case.tcp, CONFIG, "hybrid_mixture")
        assert result.success, result.failure_reason
        rotation, position = _errors(result, case)
        assert rotation <= 0.2, (seed, rotation)
        assert position <= 0.001, (seed, position)
        assert np.all(result.residual_mean_abs <= 0.001), (seed, result.residual_mean_abs)
        # Mapping the VO frames with X_BC0 lands on the kinematic TCP path to within 1 mm mean.
        X_BC0 = result.X_BC0
        p_BC = case.vo.p @ X_BC0.rotation().matrix().T + X_BC0.translation()
        p_expected = (case.p_BC_true - case.p_BC_true[0]) @ np.linalg.inv(
            case.X_BC0_true.rotation().matrix()).T @ case.X_BC0_kinematic.rotation().matrix().T \
            + case.X_BC0_kinematic.translation()
        assert np.all(np.mean(np.abs(p_BC - p_expected), axis=0) <= 0.001)


def test_composition_follows_eq_camTcalib():
    case = make_synthetic_case(np.random.default_rng(11))
    result = calibrate(case.vo, case.tcp, CONFIG, "hybrid_mixture")
    np.testing.assert_allclose(result.X_BC0.GetAsMatrix4(),
                               result.X_fm.multiply(result.X_cfa).GetAsMatrix4(), atol=1e-12)
    # eq:Rcfa: the coarse rotation is the first TCP orientation; eq:psm5 uses R_fm R_cfa.
    np.testing.assert_allclose(result.X_cfa.rotation().matrix(), case.tcp.R[0], atol=1e-12)
    np.testing.assert_allclose(
        result.R_BC.matrix(),
        result.X_fm.rotation().matrix() @ result.X_cfa.rotation().matrix(), atol=1e-12)


def test_coarse_alone_keeps_the_mounting_error_and_fine_removes_it():
    case = make_synthetic_case(np.random.default_rng(3))
    coarse = calibrate(case.vo, case.tcp, CONFIG, "coarse")
    fine = calibrate(case.vo, case.tcp, CONFIG, "hybrid_mixture")
    assert _errors(coarse, case)[0] == pytest.approx(2.0, abs=0.05)
    assert _errors(fine, case)[0] < 0.2


def test_noise_free_rigid_case_is_exact():
    config = SyntheticCalibrationConfig(vo_position_noise=0.0, vo_rotation_noise=0.0,
                                        bending_angle=0.0, bending_rate=0.0,
                                        mount_rotation=math.radians(5.0))
    case = make_synthetic_case(np.random.default_rng(5), config)
    for method in ("hybrid_mixture", "kabsch", "icp"):
        result = calibrate(case.vo, case.tcp, CONFIG, method)
        rotation, position = _errors(result, case)
        assert rotation < 0.01, (method, rotation)
        assert position < 1e-4, (method, position)


def test_robust_to_time_offset_dropped_frames_and_outliers():
    config = SyntheticCalibrationConfig(time_offset=0.03, dropped_fraction=0.05,
                                        outlier_fraction=0.02)
    for seed in SEEDS:
        case = make_synthetic_case(np.random.default_rng(100 + seed), config)
        assert len(case.vo) < 0.97 * 901
        result = calibrate(case.vo, case.tcp, CONFIG, "hybrid_mixture")
        assert result.success, result.failure_reason
        rotation, _ = _errors(result, case)
        assert rotation <= 0.5, (seed, rotation)
        assert np.all(result.residual_mean_abs <= 0.001)


def test_hybrid_mixture_recovers_a_known_transform_with_outliers():
    rng = np.random.default_rng(7)
    s = np.linspace(0.0, 1.0, 120)
    x = np.stack([0.1 * s, 0.05 * np.sin(3 * s), 0.02 * s**2], axis=1)
    n = np.gradient(x, axis=0)
    n /= np.linalg.norm(n, axis=1, keepdims=True)
    R = RotationMatrix.MakeZRotation(0.05).multiply(RotationMatrix.MakeXRotation(-0.03)).matrix()
    t = np.array([0.004, -0.002, 0.003])
    y = x @ R.T + t + rng.normal(scale=1e-4, size=x.shape)
    y[::20] += rng.uniform(-0.05, 0.05, size=(6, 3))  # 5 % gross outliers
    m = n @ R.T
    solution = register_hybrid_mixture(x, n, y, m)
    assert solution.converged
    angle = math.degrees(math.acos(np.clip((np.trace(solution.R.T @ R) - 1) / 2, -1, 1)))
    assert angle < 0.05
    assert np.linalg.norm(solution.t - t) < 2e-4


def test_matching_of_a_paper_length_path_reports_its_time():
    """The paper's 30 s path (VO 30 Hz, TCP 100 Hz) is matched and its matching time recorded. The
    50 ms floor is a benchmark's (benchmarks/bench_calibration.py, `ms median`), not a timed assert:
    beside a campaign on the same two cores the best of five took 103 ms."""
    case = make_synthetic_case(np.random.default_rng(0))
    assert len(case.vo) >= 900
    result = calibrate(case.vo, case.tcp, CONFIG, "hybrid_mixture")
    assert result.success and math.isfinite(result.matching_time_ms) and result.matching_time_ms > 0.0


def test_baselines_run_on_the_same_data():
    case = make_synthetic_case(np.random.default_rng(2))
    for method in ("kabsch", "icp"):
        result = calibrate(case.vo, case.tcp, CONFIG, method)
        assert result.success and _errors(result, case)[0] < 0.3, method
    # With the orientation held there is no rotation for AX = XB: OpenCV gives up, and says so.
    hand_eye = calibrate(case.vo, case.tcp, CONFIG, "hand_eye")
    assert not hand_eye.success and hand_eye.failure_reason


def test_unknown_method_raises():
    case = make_synthetic_case(np.random.default_rng(0))
    with pytest.raises(ValueError, match="unknown calibration method"):
        calibrate(case.vo, case.tcp, CONFIG, "nope")
    assert set(METHODS) == {"hybrid_mixture", "coarse", "kabsch", "icp", "hand_eye"}


@pytest.mark.parametrize("method", sorted(METHODS))
def test_degenerate_inputs_raise(method):
    case = make_synthetic_case(np.random.default_rng(0))
    vo, tcp = case.vo, case.tcp
    # Too few VO frames.
    with pytest.raises(DegenerateCalibrationError, match="too few frames"):
        calibrate(vo.subset(np.arange(10)), tcp, CONFIG, method)
    # Less than 1 cm of motion: the first 2 s of the quintic move only ~0.3 mm.
    early = vo.times < 2.0
    with pytest.raises(DegenerateCalibrationError, match="motion"):
        calibrate(vo.subset(early), tcp.subset(tcp.times < 2.0), CONFIG, method)
    # Collinear: the first segment alone (5 cm along n).
    first = vo.times < 10.0
    with pytest.raises(DegenerateCalibrationError, match="collinear"):
        calibrate(vo.subset(first), tcp.subset(tcp.times < 10.0), CONFIG, method)
    # NaN poses (failed odometry passed on).
    p = vo.p.copy()
    p[100] = np.nan
    with pytest.raises(DegenerateCalibrationError, match="non-finite"):
        calibrate(PoseTrajectory(vo.times, vo.R, p), tcp, CONFIG, method)
    # Time stamps out of order.
    times = vo.times.copy()
    times[[5, 6]] = times[[6, 5]]
    with pytest.raises(DegenerateCalibrationError, match="increasing"):
        calibrate(PoseTrajectory(times, vo.R, vo.p), tcp, CONFIG, method)
    assert issubclass(DegenerateCalibrationError, ValueError)


def test_kinematic_camera_pose_removes_the_bending():
    X_BT_encoder = RigidTransform(RotationMatrix.MakeYRotation(0.4), [3.0, 0.0, 1.0])
    X_bend = RigidTransform(RotationMatrix.MakeYRotation(0.01), [0.0, 0.0, -0.02])
    X_BT_true = X_bend.multiply(X_BT_encoder)
    X_TC = RigidTransform(RotationMatrix.MakeXRotation(0.03), [0.01, 0.0, 0.0])
    X = kinematic_camera_pose(X_BT_encoder, X_BT_true, X_BT_true.multiply(X_TC))
    np.testing.assert_allclose(
        X.rotation().matrix(),
        X_BT_encoder.rotation().matrix() @ X_TC.rotation().matrix(), atol=1e-12)
    np.testing.assert_allclose(X.translation(), X_BT_encoder.translation())


def test_calibration_config_loads_from_yaml():
    config = yaml_load_typed(schema=CalibrationConfig, data="""
method: icp
path: {segment_lengths: [0.05, 0.25]}
hybrid_mixture: {max_iterations: 80}
""")
    assert config.method == "icp"
    assert config.path.segment_lengths == [0.05, 0.25]
    assert config.hybrid_mixture.max_iterations == 80
    assert dataclasses.asdict(config)["keyframe_spacing"] == 0.002


def test_hybrid_mixture_converges_on_a_recorded_slow_path():
    # The VO and rigid-kinematics trajectories recorded on the calibration path of case 20 of the
    # realistic test campaign at seed 600: with κ uncapped (5000, the old default) EM crawled to
    # its optimum there (145 iterations) and the old iteration cap of 100 failed a good
    # calibration; with κ capped at 100 (the default) it converges in about 40.
    data = np.load(Path(__file__).parent / "data" / "calibration_slow_em_seed600_case20.npz")
    vo = PoseTrajectory(data["vo_times"], data["vo_R"], data["vo_p"])
    tcp = PoseTrajectory(data["tcp_times"], data["tcp_R"], data["tcp_p"])
    result = calibrate(vo, tcp, CONFIG, "hybrid_mixture")
    assert result.success, result.failure_reason
    assert result.iterations < 100
    uncapped = dataclasses.replace(CONFIG, hybrid_mixture=dataclasses.replace(CONFIG.hybrid_mixture, max_kappa=5000.0))
    crawling = calibrate(vo, tcp, uncapped, "hybrid_mixture")
    assert crawling.success, crawling.failure_reason
    assert 100 < crawling.iterations < CONFIG.hybrid_mixture.max_iterations
    capped = dataclasses.replace(
        uncapped, hybrid_mixture=dataclasses.replace(uncapped.hybrid_mixture, max_iterations=100))
    slow = calibrate(vo, tcp, capped, "hybrid_mixture")
    assert not slow.success and "did not converge" in slow.failure_reason
    assert math.degrees(rotation_angle(slow.R_BC, crawling.R_BC)) < 0.05


def test_hybrid_mixture_is_not_dragged_by_biased_directions_of_motion():
    # The VO (the default ICP odometry replayed on the loop's own recording) and rigid-kinematics
    # trajectories of the calibration path of case 16 of the realistic test campaign at seed 709,
    # and the kinematic camera rotation with the true mount (the truth, from the evaluation side).
    # The VO's few-tenths-of-a-millimetre errors along the moving stretches tilt the directions
    # of motion together; with κ uncapped they outweighed the positions (0.62 deg off).
    data = np.load(Path(__file__).parent / "data" / "calibration_loop_seed709_case16.npz")
    vo = PoseTrajectory(data["vo_times"], data["vo_R"], data["vo_p"])
    tcp = PoseTrajectory(data["tcp_times"], data["tcp_R"], data["tcp_p"])
    R_kinematic = RotationMatrix(data["R_BC_kinematic"])

    def error_deg(config):
        result = calibrate(vo, tcp, config, "hybrid_mixture")
        assert result.success, result.failure_reason
        return math.degrees(rotation_angle(result.R_BC, R_kinematic))

    assert error_deg(CONFIG) < 0.2
    kabsch = math.degrees(rotation_angle(calibrate(vo, tcp, CONFIG, "kabsch").R_BC, R_kinematic))
    assert error_deg(CONFIG) < kabsch + 0.05
    uncapped = dataclasses.replace(CONFIG, hybrid_mixture=dataclasses.replace(CONFIG.hybrid_mixture, max_kappa=5000.0))
    assert error_deg(uncapped) > 0.45
