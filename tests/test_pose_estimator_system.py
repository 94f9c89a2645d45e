import numpy as np
import pytest
from pydrake.math import RigidTransform
from pydrake.systems.analysis import Simulator

from hdlr.scenario.task import OracleNoiseConfig
from hdlr.systems.pose_estimator import OracleEstimator, OracleTruth, PoseEstimator

K = np.array([[640.0, 0, 639.5], [0, 640.0, 359.5], [0, 0, 1]])
# Body 0 carries the camera, body 1 is the peg (O1), body 2 the slab (O2).
POSES = [RigidTransform(), RigidTransform([0.0, 0.1, 0.5]), RigidTransform([0.05, 0.0, 1.2])]


def _oracle(**noise):
    return OracleEstimator(OracleNoiseConfig(**noise), OracleTruth(0, RigidTransform(), {1: 1, 2: 2}),
                           K, 1280, 720, seed=3)


def _simulate(dut, poses, t):
    context = dut.CreateDefaultContext()
    dut.body_poses_input.FixValue(context, poses) if dut.body_poses_input else None
    simulator = Simulator(dut, context)
    simulator.AdvanceTo(t)
    return dut.estimates_output.Eval(context)


def test_oracle_publishes_after_latency_with_image_stamp():
    dut = PoseEstimator(_oracle(lateral_std=0.0, depth_std=0.0, angle_std_deg=0.0,
                                dropout_probability=0.0), [1, 2], 0.3, 0.306)
    assert dut.source == "oracle"
    before = _simulate(dut, POSES, 0.30)
    assert before.stamp != before.stamp  # nothing published before the latency has passed
    out = _simulate(dut, POSES, 0.62)  # images at 0 and 0.3 published at 0.306 and 0.606
    assert out.stamp == pytest.approx(0.3)
    assert out.published == pytest.approx(0.606)
    assert out.source == "oracle"
    peg = out.get(1)
    assert peg.valid and peg.reason == ""
    np.testing.assert_allclose(peg.X_CO.translation(), [0, 0.1, 0.5], atol=1e-12)


def test_oracle_noise_is_seeded_and_sized():
    dut = PoseEstimator(_oracle(lateral_std=0.001, depth_std=0.005, dropout_probability=0.0),
                        [1, 2], 0.1, 0.0)
    a = _simulate(dut, POSES, 0.0).get(2).X_CO.translation()
    b = _simulate(dut, POSES, 0.0).get(2).X_CO.translation()
    np.testing.assert_allclose(a, b)  # same seed, same image: same noise
    errors = []
    for t in np.arange(1, 60) * 0.1:
        errors.append(_simulate(dut, POSES, t).get(2).X_CO.translation() - [0.05, 0, 1.2])
    std = np.std(errors, axis=0)
    assert 0.0003 < std[0] < 0.002 and 0.002 < std[2] < 0.009


def test_not_in_view_and_dropout_are_reported():
    behind = [RigidTransform(), RigidTransform([0, 0, -1.0]), RigidTransform([5.0, 0, 1.0])]
    out = _simulate(PoseEstimator(_oracle(dropout_probability=0.0), [1, 2], 0.3, 0.0), behind, 0.0)
    assert out.get(1).X_CO is None and "behind" in out.get(1).reason
    assert "outside the image" in out.get(2).reason
    out = _simulate(PoseEstimator(_oracle(dropout_probability=1.0), [1, 2], 0.3, 0.0), POSES, 0.0)
    assert not out.get(1).valid and "dropout" in out.get(1).reason


class _Broken:
    label = "network"
    needs_image = False
    needs_truth = True

    def __init__(self, mode):
        self.mode = mode

    def estimate_from_truth(self, poses, k):
        if self.mode == "raise":
            raise RuntimeError("CUDA out of memory")
        if self.mode == "nan":
            return {1: (RigidTransform([np.nan, 0, 1]), 0.9, ""), 2: (RigidTransform([0, 0, 1]), 0.1, "")}
        return {}


def test_faulty_estimator_gives_no_estimate_with_reason():
    out = _simulate(PoseEstimator(_Broken("raise"), [1, 2], 0.3, 0.0, min_score=0.3), POSES, 0.0)
    assert "estimator failed: CUDA out of memory" in out.get(1).reason
    out = _simulate(PoseEstimator(_Broken("nan"), [1, 2], 0.3, 0.0, min_score=0.3), POSES, 0.0)
    assert out.get(1).X_CO is None and "non-finite" in out.get(1).reason
    assert "score 0.10 below 0.30" in out.get(2).reason
    out = _simulate(PoseEstimator(_Broken("empty"), [1, 2], 0.3, 0.0), POSES, 0.0)
    assert out.get(2).reason == "not detected"


@pytest.mark.parametrize("latency, offset", [(0.0, 0.0), (0.306, 0.006), (0.1, 0.1), (0.6, 0.0)])
def test_publication_offset_is_the_latency_within_a_period(latency, offset):
    dut = PoseEstimator(_oracle(), [1, 2], 0.3, latency)
    assert dut.publication_offset_s == pytest.approx(offset, abs=1e-12)


class _Recording:
    """An estimator that takes priors, records them and returns a fixed result."""

    label, needs_truth, supports_priors = "recording", False, True

    def __init__(self, result):
        self.priors, self.result = [], result

    def estimate(self, rgb, depth, priors=None):
        self.priors.append(priors)
        return dict(self.result)


def test_a_still_target_gets_its_last_accepted_pose_carried_by_the_kinematics_as_a_prior():
    """The last accepted image is the filtered estimate's stamp; its pose is the system's own raw
    estimate of that image, not the filtered pose (a GMA of a moving camera's camera-frame poses is
    the pose of no image: seed 712 case 8, 90 mm off after the calibration path)."""
    from pydrake.systems.sensors import ImageDepth32F, ImageRgba8U

    from hdlr.systems.messages import EstimateSet, ObjectEstimate
    from hdlr.systems.pose_estimator import PoseEstimator

    X_raw = RigidTransform([0, 0, 1.0])
    estimator = _Recording({2: (X_raw, 1.0, "")})
    system = PoseEstimator(estimator, [2], 0.3, 0.0, predicted_ids=(2,))
    context = system.CreateDefaultContext()
    system.color_image_input.FixValue(context, ImageRgba8U(4, 4))
    system.depth_image_input.FixValue(context, ImageDepth32F(4, 4))
    X_BT_then = RigidTransform([4.5, 0.0, 1.5])
    system.X_BT_measured_input.FixValue(context, X_BT_then)
    system.filtered_estimates_input.FixValue(context, EstimateSet())
    simulator = Simulator(system, context)
    simulator.AdvanceTo(0.01)  # image 0 at t = 0, nothing filtered yet: no prior
    assert estimator.priors == [None]
    X_filtered = RigidTransform([0.1, 0.2, 1.0])  # the average of older looks from elsewhere
    filtered = EstimateSet(0.0, 0.0, "gma", (ObjectEstimate(2, X_filtered, 1.0, "", 0.0),))
    system.filtered_estimates_input.FixValue(context, filtered)
    X_BT_now = RigidTransform([4.5, 0.1, 1.5])  # the crane moved 0.1 m
    system.X_BT_measured_input.FixValue(context, X_BT_now)
    simulator.AdvanceTo(0.31)
    prior = estimator.priors[-1][2]
    assert prior.IsNearlyEqualTo(X_BT_now.inverse() @ X_BT_then @ X_raw, 1e-12)
    # The image's raw estimate was refused (no pose kept for it): the filtered pose stands in.
    estimator.result = {2: (None, 0.0, "not detected")}
    simulator.AdvanceTo(0.61)  # image 2 at 0.6 s; its raw estimate of image 1 (0.3 s) had a pose
    filtered = EstimateSet(0.6, 0.6, "gma", (ObjectEstimate(2, X_filtered, 1.0, "", 0.6),))
    system.filtered_estimates_input.FixValue(context, filtered)
    simulator.AdvanceTo(0.91)
    assert estimator.priors[-1][2].IsNearlyEqualTo(X_filtered, 1e-12)


def test_an_object_riding_with_the_camera_gets_its_filtered_pose_as_it_is():
    from pydrake.systems.sensors import ImageDepth32F, ImageRgba8U

    from hdlr.systems.messages import EstimateSet, ObjectEstimate
    from hdlr.systems.pose_estimator import PoseEstimator

    estimator = _Recording({1: (None, 0.0, "not detected")})
    system = PoseEstimator(estimator, [1], 0.3, 0.0, held_ids=(1,))
    context = system.CreateDefaultContext()
    system.color_image_input.FixValue(context, ImageRgba8U(4, 4))
    system.depth_image_input.FixValue(context, ImageDepth32F(4, 4))
    system.X_BT_measured_input.FixValue(context, RigidTransform([4.5, 0.0, 1.5]))
    X_CO1 = RigidTransform([0.0, 0.15, 0.45])
    filtered = EstimateSet(0.0, 0.0, "gma", (ObjectEstimate(1, X_CO1, 1.0, "", 0.0),))
    system.filtered_estimates_input.FixValue(context, filtered)
    simulator = Simulator(system, context)
    system.X_BT_measured_input.FixValue(context, RigidTransform([4.5, 0.3, 1.5]))  # the crane moved
    simulator.AdvanceTo(0.01)
    assert estimator.priors[-1][1].IsExactlyEqualTo(X_CO1)  # not carried: it moves with the camera


def test_a_held_prior_carries_its_gate_and_the_estimator_keeps_only_poses_inside_it():
    import numpy as np
    from pydrake.math import RollPitchYaw
    from pydrake.systems.sensors import ImageDepth32F, ImageRgba8U

    from hdlr.perception.priors import GatedPrior, within_gate
    from hdlr.systems.messages import EstimateSet, ObjectEstimate
    from hdlr.systems.pose_estimator import PoseEstimator

    estimator = _Recording({1: (None, 0.0, "not detected")})
    system = PoseEstimator(estimator, [1], 0.3, 0.0, held_ids=(1,), held_gate=(15.0, 2.5))
    context = system.CreateDefaultContext()
    system.color_image_input.FixValue(context, ImageRgba8U(4, 4))
    system.depth_image_input.FixValue(context, ImageDepth32F(4, 4))
    system.X_BT_measured_input.FixValue(context, RigidTransform([4.5, 0.0, 1.5]))
    X_CO1 = RigidTransform([0.0, 0.15, 0.45])
    system.filtered_estimates_input.FixValue(context, EstimateSet(0.0, 0.0, "gma", (
        ObjectEstimate(1, X_CO1, 1.0, "", 0.0),)))
    Simulator(system, context).AdvanceTo(0.01)
    prior = estimator.priors[-1][1]
    assert isinstance(prior, GatedPrior) and (prior.gate_mm, prior.gate_deg) == (15.0, 2.5)
    assert prior.X_CO.IsExactlyEqualTo(X_CO1)
    # Its own gate replaces the estimator's wide one; a plain prior keeps the one given.
    R = X_CO1.rotation().matrix()
    t = 1000.0 * X_CO1.translation()
    tilted = RollPitchYaw(np.radians([3.8, 0.0, 0.0])).ToRotationMatrix().matrix() @ R
    assert within_gate(R, t + [0, 0, 10.0], prior, 60.0, 10.0)
    assert not within_gate(R, t - [0, 0, 43.0], prior, 60.0, 10.0)
    assert not within_gate(tilted, t, prior, 60.0, 10.0)
    assert within_gate(tilted, t - [0, 0, 43.0], X_CO1, 60.0, 10.0)


class _Held(_Recording):
    """An estimator that refines held objects on earlier images: records what it was given."""

    def __init__(self, result):
        super().__init__(result)
        self.earlier, self.cut = [], 0
        from hdlr.perception.held_refinement import HeldRefinementConfig

        self.held_config = HeldRefinementConfig(count=2, interval_s=1.0)

    uses_earlier_images = True

    def held_frame(self, obj_id, rgb, X_CO):
        self.cut += 1
        return f"frame {self.cut}"

    def estimate(self, rgb, depth, priors=None, earlier=None):
        self.earlier.append({k: list(v) for k, v in (earlier or {}).items()})
        return super().estimate(rgb, depth, priors)


def test_a_held_object_is_refined_on_one_earlier_frame_per_interval_the_newest_kept():
    from pydrake.systems.sensors import ImageDepth32F, ImageRgba8U

    from hdlr.systems.messages import EstimateSet
    from hdlr.systems.pose_estimator import PoseEstimator

    estimator = _Held({1: (RigidTransform([0.0, 0.15, 0.45]), 0.9, "")})
    system = PoseEstimator(estimator, [1], 0.3, 0.0, held_ids=(1,))
    context = system.CreateDefaultContext()
    system.color_image_input.FixValue(context, ImageRgba8U(4, 4))
    system.depth_image_input.FixValue(context, ImageDepth32F(4, 4))
    system.X_BT_measured_input.FixValue(context, RigidTransform([4.5, 0.0, 1.5]))
    system.filtered_estimates_input.FixValue(context, EstimateSet())
    simulator = Simulator(system, context)
    simulator.AdvanceTo(3.65)  # looks at 0, 0.3, ..., 3.6 s
    # A frame is cut only when one is due (0, 1.2, 2.4, 3.6 s: the first look at least 1 s after the last
    # kept), each look gets the kept ones (at most 2), never its own.
    assert estimator.cut == 4
    assert estimator.earlier[0] == {1: []}
    assert estimator.earlier[1] == {1: ["frame 1"]}
    assert estimator.earlier[5] == {1: ["frame 1", "frame 2"]}
    assert estimator.earlier[12] == {1: ["frame 2", "frame 3"]}
    # A look without a pose keeps nothing.
    estimator.result = {1: (None, 0.0, "not detected")}
    simulator.AdvanceTo(6.0)
    assert estimator.cut == 4
