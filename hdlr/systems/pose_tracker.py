"""Video-rate, model-based pose tracking of the peg and the slab as a Drake system."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
from pydrake.common.value import Value
from pydrake.math import RigidTransform, RotationMatrix
from pydrake.systems.framework import LeafSystem
from pydrake.systems.sensors import ImageRgba8U

from hdlr.perception.pose_tracker import ContourTracker, PoseTrackerConfig, TrackedPose, track_objects
from hdlr.systems.messages import EstimateSet, TrackedEstimate


@dataclasses.dataclass(frozen=True)
class _State:
    tracks: tuple  # TrackedPose per object, in obj_ids order
    offered_stamps: tuple  # stamp of the latest network estimate offered, per object
    last_reinit: tuple  # time of the latest re-initialisation, per object
    reinitializations: tuple  # count per object
    estimates: EstimateSet
    enabled_since: float = -math.inf  # when ``enabled`` last went high (-inf: always on)
    paused: bool = False

    def __deepcopy__(self, memo):
        return self


class PoseTracker(LeafSystem):
    """Frame-to-frame contour tracking of the objects' poses X_CO, re-initialised from the network.

    .. pydrake_system::

        name: PoseTracker
        input_ports:
        - color_image
        - initial_estimates (optional)
        - enabled (optional)
        output_ports:
        - estimates

    Every ``period`` (30 Hz) each object is tracked by `hdlr.perception.pose_tracker` from its
    previous pose on the color image. A new network estimate (on ``initial_estimates``, by its
    stamp) re-initialises an object that is not tracking, and is offered to a tracking one every
    ``reinit_period_s`` (taken when its edge support is higher). ``estimates`` is an EstimateSet of
    `TrackedEstimate` (source "tracker"): the rate-limited pose, its confidence and `coasting`.
    While the optional ``enabled`` input is 0 the tracker renders nothing and its objects are
    lost ("paused"); once it is 1 again, only network estimates of images taken since
    re-initialise them (the camera may have moved far while paused).
    """

    def __init__(self, K: np.ndarray, obj_ids=(1, 2), config: PoseTrackerConfig = PoseTrackerConfig(),
                 period: float = 1.0 / 30.0, reinit_period_s: float = 2.0):
        super().__init__()
        self._K = np.asarray(K, dtype=float)
        self._obj_ids = tuple(int(i) for i in obj_ids)
        self._trackers = {i: ContourTracker(i, config) for i in self._obj_ids}
        self._reinit_period = float(reinit_period_s)
        self.period_s = period
        self.color_image_input = self.DeclareAbstractInputPort("color_image", Value(ImageRgba8U()))
        self.initial_estimates_input = self.DeclareAbstractInputPort("initial_estimates", Value(EstimateSet()))
        self.enabled_input = self.DeclareVectorInputPort("enabled", 1)
        n = len(self._obj_ids)
        initial = _State(tuple(TrackedPose(i) for i in self._obj_ids), (-math.inf,) * n, (-math.inf,) * n,
                         (0,) * n, EstimateSet(source="tracker"))
        self._state = self.DeclareAbstractState(Value(initial))
        self.DeclarePeriodicUnrestrictedUpdateEvent(period, 0.0, self._update)
        self.estimates_output = self.DeclareAbstractOutputPort(
            "estimates", lambda: Value(EstimateSet()), self._calc_estimates,
            {self.abstract_state_ticket(self._state)})

    def _update(self, context, state):
        current = context.get_abstract_state(int(self._state)).get_value()
        now = context.get_time()
        enabled = not self.enabled_input.HasValue(context) or self.enabled_input.Eval(context)[0] > 0.5
        if not enabled:
            if not current.paused:
                lost = tuple(dataclasses.replace(self._trackers[i].initial(), status="lost", reason="paused")
                             for i in self._obj_ids)
                estimates = EstimateSet(now, now, "tracker", tuple(
                    _estimate(t, now, n) for t, n in zip(lost, current.reinitializations)))
                state.get_mutable_abstract_state(int(self._state)).set_value(dataclasses.replace(
                    current, tracks=lost, estimates=estimates, paused=True))
            return
        if current.paused:
            current = dataclasses.replace(current, paused=False, enabled_since=now)
        image = self.color_image_input.Eval(context).data
        image = image[..., :3] if image.size else None
        tracks = dict(zip(self._obj_ids, current.tracks))
        offered, last_reinit, counts = (list(x) for x in (current.offered_stamps, current.last_reinit,
                                                         current.reinitializations))
        network = (self.initial_estimates_input.Eval(context)
                   if self.initial_estimates_input.HasValue(context) else EstimateSet())
        for k, obj_id in enumerate(self._obj_ids):
            estimate = network.get(obj_id)
            track = tracks[obj_id]
            if not estimate.valid or not estimate.stamp > offered[k] or estimate.stamp < current.enabled_since:
                continue
            due = track.status != "tracking" or now - last_reinit[k] >= self._reinit_period
            if not due or image is None:
                continue
            offered[k] = estimate.stamp
            X = estimate.X_CO
            track, taken = self._trackers[obj_id].offer(track, X.rotation().matrix(), X.translation() * 1000.0,
                                                        image, self._K)
            if taken:
                tracks[obj_id], last_reinit[k], counts[k] = track, now, counts[k] + 1
            else:
                last_reinit[k] = now  # offered and declined: the next offer is a period later
        if image is not None:
            tracks = track_objects(self._trackers, tracks, image, self._K)
        else:  # a dropped frame: every track coasts one frame
            tracks = {i: self._trackers[i].step(t, None, self._K) for i, t in tracks.items()}
        estimates = EstimateSet(now, now, "tracker", tuple(
            _estimate(tracks[i], now, counts[k]) for k, i in enumerate(self._obj_ids)))
        state.get_mutable_abstract_state(int(self._state)).set_value(_State(
            tuple(tracks[i] for i in self._obj_ids), tuple(offered), tuple(last_reinit), tuple(counts), estimates,
            current.enabled_since))

    def _calc_estimates(self, context, output):
        output.set_value(context.get_abstract_state(int(self._state)).get_value().estimates)


def _estimate(track: TrackedPose, stamp: float, reinitializations: int) -> TrackedEstimate:
    common = dict(score=track.confidence, stamp=stamp, samples=track.frames, status=track.status,
                  coasting=track.coasting, reinitializations=reinitializations)
    if not track.has_pose:
        reason = "not initialised" if track.status == "uninitialised" else f"lost: {track.reason}"
        return TrackedEstimate(track.obj_id, None, reason=reason, **common)
    X_CO = RigidTransform(RotationMatrix(_orthonormal(track.R_published)), track.t_published_mm / 1000.0)
    note = f"coasting: {track.reason}" if track.coasting else ""
    return TrackedEstimate(track.obj_id, X_CO, note=note, **common)


def _orthonormal(R: np.ndarray) -> np.ndarray:
    u, _, vt = np.linalg.svd(R)
    return u @ vt
