"""Model-based, frame-to-frame tracking of one object's pose (the peg O1 or the slab O2) on its contour.

Each frame the previous pose X_CO (R_CO, t_CO mm) predicts the object's silhouette; a region of
interest around it (margin `roi_margin_px`) is cut from the image and downscaled by `scale`, and the
edge refinement (`refine_pose_with_edges`, the RAPID-like contour matcher the estimator uses) runs on
that crop with the camera matrix moved and scaled with it. Its contour support (the fraction of
visible contour samples with an image edge within `support_px`) is the confidence.

States: "uninitialised" (no pose yet), "tracking" (the last frame confirmed the pose), "coasting"
(low confidence: the last pose is kept and reported as coasting), "lost" (coasting for more than
`max_coast_frames`: no pose is published until `reinitialize`). A re-initialisation (a pose from the
network estimator) replaces the tracked pose; the *published* pose then moves towards it by at most
`max_step_mm` / `max_step_deg` per frame, so the output never jumps.
"""

import dataclasses
import math
from dataclasses import dataclass, field

import cv2
import numpy as np

from hdlr.kinematics import rotation_angle
from hdlr.perception.edge_models import ObjectEdges, object_edges, project_points
from hdlr.perception.edge_refinement import EdgeRefinementConfig, MaskSampler, refine_pose_with_edges


def _tracking_edge_config() -> EdgeRefinementConfig:
    # Frame-to-frame motion is a few pixels: a shorter search than the estimator's single-shot
    # refinement (16/8/4/3 px, one matching each, 250 samples), 8/4/2 px with two matchings each and
    # 160 samples: on an ideal 30-frame sweep about as fast, with a third of the peak errors.
    # Partner bounds: a slab side face seen nearly edge-on no longer pulls the slab ~1 mm and 0.5 deg
    # off (bench_tracker, ideal: slab median 1.57 -> 0.67 mm, 0.26 -> 0.13 deg). Compiled: numpy's
    # per-call overhead was most of a tracked frame's time (EdgeRefinementConfig.compiled).
    return EdgeRefinementConfig(search_px=8.0, levels=3, min_search_px=2.0, matches_per_level=2,
                                max_samples=160, max_translation_mm=60.0, max_rotation_deg=10.0,
                                partner_bounds=True, compiled=True)


# A scenario section (perception.tracker), read by yaml_load_typed: field types stay real types
# here (no `from __future__ import annotations` in this module).
@dataclass
class PoseTrackerConfig:
    """Settings of the pose tracker (pixels of the full-resolution image unless said otherwise)."""

    # Downscale of the region of interest before matching (1.0: the 1280x720 stream's own pixels).
    # 0.5 (a 640x360-equivalent image) is only ~15 % faster, since the matching cost is per contour
    # sample, and 3x less accurate on the slab (1.4 mm against 0.4 mm on the benchmark sweep).
    scale: float = 1.0
    # Margin around the predicted silhouette's bounding box (full-resolution px).
    roi_margin_px: float = 40.0
    # Confidence (contour support, 0..1) at or above which a frame confirms the pose.
    min_support: float = 0.5
    # Frames of coasting after which the track is lost (15 frames = 0.5 s at 30 Hz).
    max_coast_frames: int = 15
    # The largest change of the published pose per frame (mm, deg); a re-initialised pose is
    # approached at this rate. 10 mm and 2 deg per frame at 30 Hz = 0.3 m/s and 60 deg/s.
    max_step_mm: float = 10.0
    max_step_deg: float = 2.0
    # A frame whose refinement moves the tracked pose further than this (mm, deg) is not trusted
    # (coasting): frame-to-frame motion of the camera is far smaller.
    max_frame_motion_mm: float = 30.0
    max_frame_motion_deg: float = 5.0
    # Mask the other tracked objects' predicted silhouettes (those nearer the camera) out of the
    # matching, so that the held peg's contour does not pull the slab.
    mask_occluders: bool = True
    # The edge refinement's own settings, in pixels of the downscaled crop.
    edges: EdgeRefinementConfig = field(default_factory=_tracking_edge_config)


@dataclass(frozen=True)
class TrackedPose:
    """The tracker's state for one object: the tracked pose (what the next frame starts from), the
    published pose (rate-limited towards it), and the track's status."""

    obj_id: int
    status: str = "uninitialised"  # uninitialised, tracking, coasting, lost
    R_CO: np.ndarray | None = None  # tracked pose (mm)
    t_CO_mm: np.ndarray | None = None
    R_published: np.ndarray | None = None  # published pose (mm), never jumping
    t_published_mm: np.ndarray | None = None
    confidence: float = 0.0  # contour support of the latest frame
    coast_frames: int = 0  # consecutive frames without confirmation
    frames: int = 0  # frames tracked since the last (re-)initialisation
    reason: str = ""  # why the latest frame did not confirm the pose, '' if it did

    def __deepcopy__(self, memo):
        return self  # immutable: arrays are replaced, never written

    @property
    def coasting(self) -> bool:
        return self.status == "coasting"

    @property
    def has_pose(self) -> bool:
        """Whether there is a pose to publish (tracking or coasting)."""
        return self.status in ("tracking", "coasting") and self.R_published is not None


def step_towards(R0, t0, R1, t1, max_mm: float, max_deg: float):
    """(R, t): from (R0, t0) towards (R1, t1), by at most max_mm and max_deg."""
    dt = np.asarray(t1, float) - t0
    distance = float(np.linalg.norm(dt))
    t = t0 + dt * min(1.0, max_mm / distance) if distance > 0 else np.array(t0, float)
    angle = rotation_angle(R0, R1)
    if angle <= math.radians(max_deg):
        return np.array(R1, float), t
    w = cv2.Rodrigues(np.asarray(R1, float) @ np.asarray(R0, float).T)[0]
    return cv2.Rodrigues(w * (math.radians(max_deg) / angle))[0] @ R0, t


class RegionOfInterest:
    """A crop (x0, y0, w, h) of the full image, resized by (sx, sy): image and camera matrix."""

    def __init__(self, x0, y0, w, h, scale):
        self.x0, self.y0, self.w, self.h = int(x0), int(y0), int(w), int(h)
        self.out_w, self.out_h = max(1, round(self.w * scale)), max(1, round(self.h * scale))
        self.sx, self.sy = self.out_w / self.w, self.out_h / self.h

    @classmethod
    def around(cls, uv: np.ndarray, margin: float, width: int, height: int, scale: float):
        """The ROI around the points uv (full-resolution px) plus margin, inside the image; None if empty."""
        lo = np.floor(uv.min(axis=0) - margin).astype(int)
        hi = np.ceil(uv.max(axis=0) + margin).astype(int) + 1
        x0, y0 = max(0, lo[0]), max(0, lo[1])
        x1, y1 = min(width, hi[0]), min(height, hi[1])
        if x1 - x0 < 16 or y1 - y0 < 16:
            return None
        return cls(x0, y0, x1 - x0, y1 - y0, scale)

    def image(self, image: np.ndarray) -> np.ndarray:
        crop = image[self.y0:self.y0 + self.h, self.x0:self.x0 + self.w]
        if (self.out_w, self.out_h) == (self.w, self.h):
            return crop
        return cv2.resize(crop, (self.out_w, self.out_h), interpolation=cv2.INTER_AREA)

    def K(self, K: np.ndarray) -> np.ndarray:
        # Pixel centres at integer coordinates: u' = (u - x0 + 0.5) sx - 0.5.
        K = np.array(K, dtype=np.float64)
        S = np.array([[self.sx, 0.0, (0.5 - self.x0) * self.sx - 0.5],
                      [0.0, self.sy, (0.5 - self.y0) * self.sy - 0.5], [0.0, 0.0, 1.0]])
        return S @ K


class ContourTracker:
    """Tracks one object; pure: `step` and `reinitialize` return a new `TrackedPose`.

    `hull_points_M` (mm, model frame) predict the silhouette: their projections' bounding box is
    the ROI and their convex hull the mask this object makes on the others (default: the model's
    bounding-box corners).
    """

    def __init__(self, obj_id: int, config: PoseTrackerConfig | None = None,
                 edges: ObjectEdges | None = None, hull_points_M: np.ndarray | None = None):
        self.obj_id = int(obj_id)
        self.config = config or PoseTrackerConfig()
        self.edges = edges or object_edges(self.obj_id)
        if hull_points_M is None:
            from hdlr.models.objects import BOP_MODELS_DIR
            from hdlr.perception.bop import load_ply

            v = load_ply(BOP_MODELS_DIR / f"obj_{self.obj_id:06d}.ply")[0]
            lo, hi = v.min(axis=0), v.max(axis=0)
            hull_points_M = np.array([[x, y, z] for x in (lo[0], hi[0]) for y in (lo[1], hi[1])
                                      for z in (lo[2], hi[2])])
        self.hull_points_M = np.asarray(hull_points_M, dtype=np.float64)

    def initial(self) -> TrackedPose:
        return TrackedPose(self.obj_id)

    def silhouette(self, R, t, K) -> np.ndarray:
        """Projected hull points (full-resolution px) at pose (R, t mm); empty if behind the camera."""
        X, uv = project_points(self.hull_points_M, np.asarray(R, float), np.asarray(t, float), K)
        return uv if np.all(X[:, 2] > 1.0) else np.zeros((0, 2))

    def reinitialize(self, track: TrackedPose, R_CO, t_CO_mm) -> TrackedPose:
        """The track restarted from a pose of the network estimator. The published pose stays where
        it was (it approaches the new pose at the step limit), or starts there when there was none."""
        R = np.array(R_CO, dtype=np.float64)
        t = np.array(t_CO_mm, dtype=np.float64).reshape(3)
        if track.R_published is None:
            Rp, tp = R, t
        else:
            Rp, tp = track.R_published, track.t_published_mm
        return TrackedPose(self.obj_id, "tracking", R, t, Rp, tp, confidence=track.confidence)

    def offer(self, track: TrackedPose, R_CO, t_CO_mm, image, K, occluders=()) -> tuple:
        """(track, taken): a pose from the network estimator offered for re-initialisation. Taken
        outright when the track is not tracking; while tracking, only when its edge support on this
        image beats the track's latest confidence (so a periodic offer bounds drift without
        replacing a better track)."""
        if track.status != "tracking":
            return self.reinitialize(track, R_CO, t_CO_mm), True
        R, t, support, reason = self.measure(np.asarray(R_CO, float), np.asarray(t_CO_mm, float).reshape(3),
                                             image, K, occluders)
        if reason or support <= track.confidence:
            return track, False
        return self.reinitialize(track, R, t), True

    def step(self, track: TrackedPose, image: np.ndarray, K: np.ndarray, occluders=()) -> TrackedPose:
        """The track after one frame. `occluders`: silhouette points (full-resolution px, (M, 2) each)
        of objects in front of this one, masked out of the matching."""
        if track.status in ("uninitialised", "lost") or track.R_CO is None:
            return track
        cfg = self.config
        measured = self.measure(track.R_CO, track.t_CO_mm, image, K, occluders)
        R, t, support, reason = measured
        if not reason:
            moved_mm = float(np.linalg.norm(t - track.t_CO_mm))
            moved_deg = math.degrees(rotation_angle(track.R_CO, R))
            if moved_mm > cfg.max_frame_motion_mm or moved_deg > cfg.max_frame_motion_deg:
                reason = f"frame motion too large ({moved_mm:.1f} mm, {moved_deg:.2f} deg)"
            elif support < cfg.min_support:
                reason = f"low contour support ({support:.2f} < {cfg.min_support:.2f})"
        if reason:
            coast = track.coast_frames + 1
            status = "lost" if coast > cfg.max_coast_frames else "coasting"
            Rp, tp = step_towards(track.R_published, track.t_published_mm, track.R_CO, track.t_CO_mm,
                                  cfg.max_step_mm, cfg.max_step_deg)
            return dataclasses.replace(track, status=status, confidence=support, coast_frames=coast,
                                       frames=track.frames + 1, reason=reason, R_published=Rp,
                                       t_published_mm=tp)
        Rp, tp = step_towards(track.R_published, track.t_published_mm, R, t, cfg.max_step_mm, cfg.max_step_deg)
        return TrackedPose(self.obj_id, "tracking", R, t, Rp, tp, support, 0, track.frames + 1, "")

    def measure(self, R0, t0, image, K, occluders=()):
        """(R, t mm, support, reason) of the edge refinement from (R0, t0) on the ROI; reason '' if usable."""
        cfg = self.config
        image = None if image is None else np.asarray(image)
        if image is None or image.ndim not in (2, 3) or image.size == 0:
            return R0, t0, 0.0, "no image"
        if image.ndim == 3 and image.shape[2] == 4:
            image = image[..., :3]
        K = np.asarray(K, dtype=np.float64)
        uv = self.silhouette(R0, t0, K)
        roi = None if len(uv) == 0 else RegionOfInterest.around(uv, cfg.roi_margin_px, image.shape[1],
                                                               image.shape[0], cfg.scale)
        if roi is None:
            return R0, t0, 0.0, "predicted silhouette outside the image"
        crop, K_roi = roi.image(image), roi.K(K)
        masks = [self._mask(points, roi) for points in occluders if len(points)] if cfg.mask_occluders else []
        result = refine_pose_with_edges(R0, t0, crop, K_roi, self.edges, cfg.edges, occluders=masks)
        if not result.usable:
            return R0, t0, 0.0, result.reason
        return result.R_CM, result.t_CM_mm, result.support, ""

    @staticmethod
    def _mask(points_uv, roi: RegionOfInterest) -> MaskSampler:
        """The convex hull of full-resolution points, rasterised in the ROI's working pixels."""
        q = (np.asarray(points_uv, float) - [roi.x0, roi.y0] + 0.5) * [roi.sx, roi.sy] - 0.5
        mask = np.zeros((roi.out_h, roi.out_w), np.float32)
        hull = cv2.convexHull(np.round(q).astype(np.int32))
        cv2.fillConvexPoly(mask, hull, 1.0)
        return MaskSampler(mask, np.array([[1.0, 0.0, 0.0], [0.0, 1.0, 0.0]]))


def track_objects(trackers: dict, tracks: dict, image, K) -> dict:
    """One frame for several objects: each object is tracked with the silhouettes of the objects
    nearer the camera (by their tracked depth) masked out. trackers, tracks: obj_id -> ContourTracker,
    TrackedPose."""
    out = {}
    for obj_id, tracker in trackers.items():
        track = tracks[obj_id]
        occluders = []
        if track.t_CO_mm is not None:
            for other_id, other in tracks.items():
                if other_id != obj_id and other.has_pose and other.t_CO_mm[2] < track.t_CO_mm[2]:
                    occluders.append(trackers[other_id].silhouette(other.R_CO, other.t_CO_mm, K))
        out[obj_id] = tracker.step(track, image, K, occluders)
    return out
