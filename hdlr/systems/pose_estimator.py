"""Detection + 6D pose estimation of the two objects from the eye-in-hand image, as a system.

The estimator itself is injected: `NetworkEstimator` wraps the trained detector + pose networks
(hdlr.perception.estimator, issue 4), `OracleEstimator` is the ground truth plus configurable
noise and is labelled "oracle" in every estimate it makes.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
from pydrake.common.value import Value
from pydrake.math import RigidTransform, RollPitchYaw
from pydrake.systems.framework import LeafSystem
from pydrake.systems.sensors import ImageDepth32F, ImageRgba8U

from hdlr.systems.messages import EstimateSet, ObjectEstimate


@dataclasses.dataclass
class OracleTruth:
    """Where the oracle reads the truth: body indices in the plant's body_poses and the camera
    mount X_FC on the flange body."""

    camera_body_index: int
    X_FC: RigidTransform
    object_body_indices: dict  # obj_id -> body index whose frame is O_id


class OracleEstimator:
    """Ground truth + noise (camera frame): NOT a perception method, a stand-in for one.

    Position noise is drawn per axis of the camera frame (lateral_std across, depth_std along the
    optical axis) and rotation noise about each camera axis; an object whose origin is behind the
    camera or outside the image is "not detected", and any object drops out with the configured
    probability. The noise of image k comes from (seed, k), so runs repeat exactly.
    """

    label = "oracle"
    needs_image = False
    needs_truth = True

    def __init__(self, noise, truth: OracleTruth, K: np.ndarray, width: int, height: int,
                 seed: int = 0):
        self.noise = noise
        self.truth = truth
        self.K = np.asarray(K, dtype=float)
        self.width, self.height = width, height
        self.seed = seed

    def estimate_from_truth(self, body_poses, image_index: int) -> dict:
        X_WC = body_poses[self.truth.camera_body_index] @ self.truth.X_FC
        rng = np.random.default_rng([self.seed, self.noise.seed, max(image_index, 0)])
        out = {}
        for obj_id, body_index in sorted(self.truth.object_body_indices.items()):
            X_CO = X_WC.inverse() @ body_poses[body_index]
            draw = rng.standard_normal(6)
            dropout = rng.random() < self.noise.dropout_probability
            p = X_CO.translation()
            if p[2] <= 0.05:
                out[obj_id] = (None, 0.0, "not detected: behind the camera")
                continue
            u, v = (self.K @ (p / p[2]))[:2]
            if not (0 <= u < self.width and 0 <= v < self.height):
                out[obj_id] = (None, 0.0, "not detected: outside the image")
                continue
            if dropout:
                out[obj_id] = (None, 0.0, "not detected: dropout")
                continue
            dp = draw[:3] * np.array([self.noise.lateral_std, self.noise.lateral_std,
                                      self.noise.depth_std])
            dR = RollPitchYaw(draw[3:] * math.radians(self.noise.angle_std_deg)).ToRotationMatrix()
            out[obj_id] = (RigidTransform(dR @ X_CO.rotation(), p + dp), 1.0, "")
        return out


class NetworkEstimator:
    """The trained detector + pose networks (hdlr.perception.estimator.PoseEstimatorPipeline)."""

    label = "network"
    needs_image = True
    needs_truth = False

    def __init__(self, pipeline, K: np.ndarray, priors: dict | None = None):
        self.pipeline = pipeline
        self.K = np.asarray(K, dtype=float)
        # {obj_id: X_CO}: approximate poses known beforehand (the peg's nominal mount), a second
        # start for the edge refinement (hdlr.perception.estimator.PoseEstimatorPipeline.estimate).
        self.priors = dict(priors or {})

    @staticmethod
    def available() -> bool:
        try:
            from hdlr.perception.estimator import PoseEstimatorPipeline  # noqa: F401
        except ImportError:
            return False
        return True

    @staticmethod
    def load_default(K: np.ndarray, config=None, priors: dict | None = None
                     ) -> "NetworkEstimator":
        """The shipped weights with `config` (an EstimatorConfig; default: its defaults)."""
        from hdlr.perception.estimator import PoseEstimatorPipeline

        return NetworkEstimator(PoseEstimatorPipeline.load_default(config=config), K, priors)

    supports_priors = True

    @property
    def uses_earlier_images(self) -> bool:
        """Whether held objects are refined on earlier images too (`held_frame`, `estimate`'s `earlier`)."""
        return self.pipeline.uses_earlier_images

    @property
    def held_config(self):
        return self.pipeline.config.held

    def held_frame(self, obj_id: int, rgb: np.ndarray, X_CO):
        """What of this image later looks of a held object are refined on (or None)."""
        return self.pipeline.held_frame(obj_id, rgb, self.K, X_CO)

    def estimate(self, rgb: np.ndarray, depth: np.ndarray, priors: dict | None = None, earlier: dict | None = None
                 ) -> dict:
        """`priors` {obj_id: X_CO} for this image join (and override) the fixed ones; `earlier`
        {obj_id: [held_frame, ...]} of earlier images."""
        out = {}
        for obj_id, estimate in self.pipeline.estimate(rgb, depth, self.K, {**self.priors, **(priors or {})},
                                                       earlier).items():
            X = getattr(estimate, "X_CO", None)
            reason = getattr(estimate, "reason", "") or ""
            if X is None and not reason:
                reason = "not detected"
            elif X is None and not reason.startswith("not detected"):
                reason = f"not detected: {reason}"
            out[int(obj_id)] = (X, float(getattr(estimate, "score", 0.0)), reason)
        return out


def _rgb(rgba: np.ndarray) -> np.ndarray:
    """The H×W×3 RGB of an RGBA image: cvtColor drops alpha 30x faster than a strided copy (the
    same bytes)."""
    import cv2

    return (cv2.cvtColor(rgba, cv2.COLOR_RGBA2RGB) if rgba.size
            else np.ascontiguousarray(rgba[:, :, :3]))


_CAPTURES_KEPT = 400  # two minutes of looks at 0.3 s: a filtered pose held longer gets no prior


@dataclasses.dataclass(frozen=True)
class _EstimatorState:
    published: EstimateSet
    pending: tuple  # ((release time, EstimateSet), …) oldest first
    # ((image stamp, X_BT_measured 4x4, {predicted obj_id: its raw X_CO 4x4}), …) of the last images,
    # oldest first
    captures: tuple = ()
    # {held obj_id: ((image stamp, held_frame), …) oldest first}: earlier images the held objects'
    # looks are refined on too (estimators with `uses_earlier_images`).
    held_frames: tuple = ()

    def __deepcopy__(self, memo):
        return self


class PoseEstimator(LeafSystem):
    """Runs the injected estimator on the camera image at the perception period.

    .. pydrake_system::

        name: PoseEstimator
        input_ports:
        - color_image
        - depth_image_32f
        - body_poses (oracle only)
        output_ports:
        - estimates

    Each image taken at t_k is estimated at t_k and published at t_k + latency with the image time
    as its stamp (an EstimateSet). Every object has an entry: a pose with its score, or none with
    the reason ("not detected: …", "score 0.2 below 0.3"). Images are rendered only when the
    estimator needs them.
    """

    def __init__(self, estimator, obj_ids, period_s: float, latency_s: float,
                 min_score: float = 0.0, latency_sampler=None, clock_offset_s: float = 0.0,
                 predicted_ids=(), held_ids=(), held_gate=None):
        super().__init__()
        if not period_s > 0 or latency_s < 0:
            raise ValueError("perception period must be positive and latency not negative")
        self._estimator = estimator
        self._obj_ids = tuple(int(i) for i in obj_ids)
        self._period = period_s
        self._latency = latency_s
        # latency_sampler(k) -> look k's latency [s] (None: always latency_s). A result is published at
        # the first update (period start or publication offset) at or after its image time + latency.
        self._latency_sampler = latency_sampler
        # Images are stamped by the camera's clock: simulation time + clock_offset_s.
        self._clock_offset = float(clock_offset_s)
        self._min_score = min_score
        self.source = estimator.label
        self.color_image_input = self.DeclareAbstractInputPort("color_image", Value(ImageRgba8U()))
        self.depth_image_input = self.DeclareAbstractInputPort(
            "depth_image_32f", Value(ImageDepth32F()))
        self.body_poses_input = None
        if estimator.needs_truth:
            self.body_poses_input = self.DeclareAbstractInputPort(
                "body_poses", Value([RigidTransform()]))
        # Objects that stand still in the world (the slab): each look gets their last accepted pose
        # carried to this image by the rigid kinematics' motion since that pose's image, as a prior
        # for the estimator (the camera taken at the nominal tcp). The last accepted image is the
        # filtered estimate's stamp, and its pose is this system's own raw estimate of that image:
        # not the filtered pose, which averages camera-frame poses of a moving camera into a pose of
        # no image (after the calibration path of an RGB-only test case, seed 712 case 8, it was
        # 90 mm off, outside the slab's 80 mm gate, and every look ended "not verified" for 3 s; in
        # case 3 for 6 s, and the case aborted). Needs an estimator that takes priors; the inputs
        # ``filtered_estimates`` and ``X_BT_measured`` then exist.
        # Objects that ride with the camera (the peg on the wrist): their last filtered pose is the
        # prior as it is, replacing a fixed one (it has the mount's offsets in it); with `held_gate`
        # (mm, deg) that prior carries this gate, tighter than the nominal mount's (a GatedPrior).
        self._held_gate = None if held_gate is None else (float(held_gate[0]), float(held_gate[1]))
        priors_ok = getattr(estimator, "supports_priors", False)
        self._predicted = tuple(int(i) for i in predicted_ids) if priors_ok else ()
        self._held = tuple(int(i) for i in held_ids) if priors_ok else ()
        # Held objects ride at one pose in C: later looks are refined on earlier images too.
        self._held_frames = self._held if getattr(estimator, "uses_earlier_images", False) else ()
        self.filtered_estimates_input = self.X_BT_measured_input = None
        if self._predicted or self._held:
            self.filtered_estimates_input = self.DeclareAbstractInputPort("filtered_estimates", Value(EstimateSet()))
            self.X_BT_measured_input = self.DeclareAbstractInputPort("X_BT_measured", Value(RigidTransform()))
        self._state = self.DeclareAbstractState(Value(_EstimatorState(EstimateSet(), ())))
        # One handler for both schedules (it releases what is due, then captures on a capture
        # tick), so simultaneous events compute the same new state instead of overwriting.
        self.DeclarePeriodicUnrestrictedUpdateEvent(period_s, 0.0, self._update)
        if self.publication_offset_s > 0.0:
            self.DeclarePeriodicUnrestrictedUpdateEvent(
                period_s, self.publication_offset_s, self._update)
        self.estimates_output = self.DeclareAbstractOutputPort(
            "estimates", lambda: Value(EstimateSet()), self._calc_estimates,
            {self.abstract_state_ticket(self._state)})

    @property
    def publication_offset_s(self) -> float:
        """When, within each period, a new EstimateSet appears on ``estimates``: the latency
        modulo the period (0 when it is a whole number of periods). A consumer that updates on
        publication runs periodically at `period_s` with an offset strictly after this one."""
        offset = self._latency % self._period
        return offset if min(offset, self._period - offset) > 1e-9 else 0.0

    def _calc_estimates(self, context, output):
        output.set_value(context.get_abstract_state(int(self._state)).get_value().published)

    def predicted_priors(self, context, captures) -> dict:
        """{obj_id: X_CO}: the held objects' filtered poses, and the predicted objects' carried to
        now, where their filtered pose has an image in `captures`."""
        if not (self._predicted or self._held):
            return {}
        filtered = self.filtered_estimates_input.Eval(context)
        X_BT_now = self.X_BT_measured_input.Eval(context)
        priors = {obj_id: filtered.get(obj_id).X_CO for obj_id in self._held if filtered.get(obj_id).valid}
        if self._held_gate is not None:
            from hdlr.perception.priors import GatedPrior

            priors = {obj_id: GatedPrior(X, *self._held_gate) for obj_id, X in priors.items()}
        for obj_id in self._predicted:
            estimate = filtered.get(obj_id)
            if not estimate.valid:
                continue
            then = [capture for capture in captures if abs(capture[0] - estimate.stamp) < 1e-6]
            if then:
                _, X_BT_then, raw = then[-1]
                X_CO = RigidTransform(raw[obj_id]) if raw.get(obj_id) is not None else estimate.X_CO
                priors[obj_id] = X_BT_now.inverse() @ RigidTransform(X_BT_then) @ X_CO
        return priors

    def current_priors(self, context) -> dict:
        """The priors a look at the context's time would get (for diagnosis: benchmarks/capture_looks.py)."""
        return self.predicted_priors(context, context.get_abstract_state(int(self._state)).get_value().captures)

    def run_estimator(self, context, captures=(), held_frames=()) -> tuple:
        """(EstimateSet, held_frames) of the image at the context's time (the heavy part):
        `held_frames` ((obj_id, ((stamp, frame), …)), …) with this image's frame kept where due."""
        t = context.get_time()
        kept = dict(held_frames)
        try:
            if self._estimator.needs_truth:
                raw = self._estimator.estimate_from_truth(
                    self.body_poses_input.Eval(context), int(round(t / self._period)))
            else:
                color = self.color_image_input.Eval(context).data
                if color.size == 0:  # the camera delivered no frame
                    raw = {i: (None, 0.0, "not detected: frame dropped") for i in self._obj_ids}
                else:
                    depth = self.depth_image_input.Eval(context).data[:, :, 0]
                    priors = self.predicted_priors(context, captures)
                    rgb = _rgb(color)
                    if self._held_frames:
                        earlier = {i: [frame for _, frame in kept.get(i, ())] for i in self._held_frames}
                        raw = self._estimator.estimate(rgb, depth, priors, earlier)
                        kept = self._keep_held_frames(kept, raw, rgb, t + self._clock_offset)
                    else:
                        raw = (self._estimator.estimate(rgb, depth, priors) if priors
                               else self._estimator.estimate(rgb, depth))
        except Exception as error:  # a failing stage is reported, never raised into the loop
            raw = {i: (None, 0.0, f"not detected: estimator failed: {error}")
                   for i in self._obj_ids}
        estimates = []
        for obj_id in self._obj_ids:
            X, score, reason = raw.get(obj_id, (None, 0.0, "not detected"))
            if X is not None and not reason:
                if not np.all(np.isfinite(X.GetAsMatrix4())):
                    X, reason = None, "not detected: non-finite pose from the estimator"
                elif not score >= self._min_score:
                    reason = f"not detected: score {score:.2f} below {self._min_score:.2f}"
                    X = None
            elif not reason:
                reason = "not detected"
            estimates.append(ObjectEstimate(obj_id, X, float(score), reason, t))
        latency = self._latency
        if self._latency_sampler is not None:
            latency = float(self._latency_sampler(int(round(t / self._period))))
        stamp = t + self._clock_offset
        return EstimateSet(stamp, t + latency, self.source, tuple(
            dataclasses.replace(estimate, stamp=stamp) for estimate in estimates)), tuple(kept.items())

    def _keep_held_frames(self, kept: dict, raw: dict, rgb, stamp: float) -> dict:
        """`kept` with this image's frame of each held object whose pose it confirms, where due."""
        from hdlr.perception.held_refinement import frame_due, keep_frame

        out = dict(kept)
        for obj_id in self._held_frames:
            X, _, reason = raw.get(obj_id, (None, 0.0, ""))
            if X is not None and not reason and np.all(np.isfinite(X.GetAsMatrix4())):
                frames = kept.get(obj_id, ())
                if not frame_due(frames, stamp, self._estimator.held_config):
                    continue  # not due: the gradient is not cut
                frame = self._estimator.held_frame(obj_id, rgb, X)
                out[obj_id] = keep_frame(frames, stamp, frame, self._estimator.held_config)
        return out

    def _update(self, context, state):
        current = context.get_abstract_state(int(self._state)).get_value()
        t = context.get_time()
        published = current.published
        due = [item for item in current.pending if item[0] <= t + 1e-9]
        pending = tuple(item for item in current.pending if item[0] > t + 1e-9)
        if due:  # the newest image among those due; never an older one after a newer
            newest = max(due, key=lambda item: item[1].stamp)[1]
            if not newest.stamp <= published.stamp:
                published = newest
        ticks = t / self._period
        captures = current.captures
        held_frames = current.held_frames
        if abs(ticks - round(ticks)) < 1e-6:
            result, held_frames = self.run_estimator(context, captures, current.held_frames)
            if self._predicted:
                X_BT = self.X_BT_measured_input.Eval(context).GetAsMatrix4()
                raw = {e.obj_id: e.X_CO.GetAsMatrix4() for e in result.estimates
                       if e.obj_id in self._predicted and e.valid}
                captures = (captures + ((result.stamp, X_BT, raw),))[-_CAPTURES_KEPT:]
            if result.published <= t + 1e-9:
                published = result
            else:
                pending = pending + ((result.published, result),)
        state.get_mutable_abstract_state(int(self._state)).set_value(
            _EstimatorState(published, pending, captures, held_frames))
