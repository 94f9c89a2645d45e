"""One object's pose from one look, as the networks' estimator (hdlr.perception.estimator) returns it."""

from dataclasses import dataclass, field

import numpy as np

OBJECT_NAMES = {1: "peg", 2: "slab"}
SOURCE_NETWORK = "zebrapose-cpu"


@dataclass
class PoseEstimate:
    """The pose of object O in the camera frame C (metres), or None with the reason."""

    obj_id: int
    X_CO: object | None  # pydrake.math.RigidTransform
    # Confidence: the detection score times the pose's verification, which is the fraction of the
    # model's projected contour found on image edges (within 1.5 px) when the edge refinement
    # applied, else the PnP inlier ratio.
    score: float
    inliers: int = 0
    inlier_ratio: float = 0.0
    reason: str = ""
    # What produced it: "zebrapose-cpu" (optionally "+edges", "+edge-depth", "+depth") or "oracle: ground
    # truth + noise".
    source: str = SOURCE_NETWORK
    detection_box: tuple | None = None
    detection_score: float = 0.0
    depth_refined: bool = False
    edge_refined: bool = False
    edge_support: float = 0.0  # fraction of contour samples on an edge at the final RGB pose
    from_prior: bool = False  # the edge refinement started from the given prior pose, not PnP's
    # Visible-mask pixels (image coordinates) the pose came from, for drawing and depth refinement.
    mask_uv: np.ndarray | None = field(default=None, repr=False)

    @property
    def ok(self) -> bool:
        return self.X_CO is not None
