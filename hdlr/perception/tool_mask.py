"""The static image mask of what moves with an eye-in-hand camera: the held tool and the flange.

Visual odometry must ignore pixels that ride with the camera, or it sees them standing still and
underestimates the motion. A real camera has no label image, so the mask is projected from what
is known: the tool's CAD model at its nominal mount X_FO1 in the flange frame F, the camera's
mount X_FC, and the flange's own CAD geometry. The tool's true mount differs from the nominal one
by an unknown offset, so the tool is projected at the nominal mount and at ±k standard deviations
of each of the six offset coordinates, and the union is dilated by a pixel margin. The result is
computed once and is static: tool and camera are rigidly attached.

Each part is a convex point set (the peg is convex; boxes and cylinders are), so its image is the
convex hull of its projected vertices. Points behind the near plane are dropped.
"""


import dataclasses
from pathlib import Path

import numpy as np
from pydrake.math import RigidTransform, RollPitchYaw


@dataclasses.dataclass
class ToolMaskConfig:
    """How the tool mask is grown around the nominal projection."""

    # The mount offset is covered out to this many standard deviations per coordinate.
    mount_offset_sigmas: float = 3.0
    # Dilation [px] of the union of the projections (the peg's rounded edges, rendering blur).
    margin_px: int = 6
    # Points closer than this to the camera plane [m] are dropped before projecting.
    near_plane: float = 0.02


def load_obj_vertices(path: str | Path) -> np.ndarray:
    """The vertex positions (N×3, the file's units) of a Wavefront OBJ file."""
    vertices = [line.split()[1:4] for line in Path(path).read_text().splitlines()
                if line.startswith("v ")]
    if not vertices:
        raise ValueError(f"no vertices in {path}")
    return np.asarray(vertices, dtype=float)


def box_vertices(size) -> np.ndarray:
    """The 8 corners of a box of `size` (x, y, z) centred on its frame."""
    half = 0.5 * np.asarray(size, dtype=float)
    signs = np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)])
    return signs * half


def cylinder_vertices(radius: float, length: float, num_sides: int = 32) -> np.ndarray:
    """Points on the two rims of a cylinder along its frame's z axis, centred on the frame.

    The rim polygon is circumscribed about the circle, so its hull contains the cylinder."""
    angle = np.linspace(0.0, 2.0 * np.pi, num_sides, endpoint=False)
    r = radius / np.cos(np.pi / num_sides)
    rim = np.stack([r * np.cos(angle), r * np.sin(angle)], axis=1)
    return np.concatenate([np.column_stack([rim, np.full(num_sides, z)])
                           for z in (-0.5 * length, 0.5 * length)])


def transform_points(X_AB: RigidTransform, p_B: np.ndarray) -> np.ndarray:
    """Points given in B expressed in A."""
    return p_B @ X_AB.rotation().matrix().T + X_AB.translation()


def mount_hypotheses(X_FO1_nominal: RigidTransform, position_std: float,
                     angle_std_deg: float, sigmas: float) -> list[RigidTransform]:
    """The nominal mount and the mounts offset by ±`sigmas` standard deviations in each of the
    three positions and three roll-pitch-yaw angles (in O1, as the scene draws the offset)."""
    hypotheses = [X_FO1_nominal]
    for i in range(6):
        for sign in (-1.0, 1.0):
            offset = np.zeros(6)
            offset[i] = sign * sigmas * (position_std if i < 3 else np.radians(angle_std_deg))
            hypotheses.append(X_FO1_nominal @ RigidTransform(RollPitchYaw(offset[3:]),
                                                             offset[:3]))
    return hypotheses


def project_convex_part(p_CV: np.ndarray, K: np.ndarray, width: int, height: int,
                        near_plane: float) -> np.ndarray:
    """uint8 image, 255 inside the projection of the convex point set p_CV (camera frame)."""
    import cv2

    image = np.zeros((height, width), np.uint8)
    front = p_CV[p_CV[:, 2] > near_plane]
    if len(front) < 3:
        return image
    uv = front[:, :2] / front[:, 2:3] * [K[0, 0], K[1, 1]] + [K[0, 2], K[1, 2]]
    # Keep the hull finite for points just in front of the near plane.
    uv = np.clip(uv, -10.0 * max(width, height), 10.0 * max(width, height))
    hull = cv2.convexHull(np.round(uv).astype(np.int32))
    cv2.fillConvexPoly(image, hull, 255)
    return image


def tool_mask(parts_C: list[np.ndarray], K: np.ndarray, width: int, height: int,
              config: ToolMaskConfig = ToolMaskConfig()) -> np.ndarray:
    """H×W bool validity mask: False on the (dilated) projection of any part (points in C)."""
    import cv2

    covered = np.zeros((height, width), np.uint8)
    for p_CV in parts_C:
        covered |= project_convex_part(np.asarray(p_CV, dtype=float), K, width, height,
                                       config.near_plane)
    if config.margin_px > 0:
        size = 2 * config.margin_px + 1
        kernel = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (size, size))
        covered = cv2.dilate(covered, kernel)
    return covered == 0


def eye_in_hand_tool_mask(K: np.ndarray, width: int, height: int, X_FC: RigidTransform,
                          tool_vertices_O1: np.ndarray, X_FO1_nominal: RigidTransform,
                          mount_position_std: float, mount_angle_std_deg: float,
                          flange_parts_F: list[np.ndarray] = (),
                          config: ToolMaskConfig = ToolMaskConfig()) -> np.ndarray:
    """The static mask of a camera at X_FC on the flange F: the tool (vertices in O1) at every
    mount hypothesis around X_FO1_nominal, plus the flange's own parts (vertices in F)."""
    X_CF = X_FC.inverse()
    parts_C = [transform_points(X_CF @ X_FO1, tool_vertices_O1)
               for X_FO1 in mount_hypotheses(X_FO1_nominal, mount_position_std,
                                             mount_angle_std_deg, config.mount_offset_sigmas)]
    parts_C += [transform_points(X_CF, p_F) for p_F in flange_parts_F]
    return tool_mask(parts_C, K, width, height, config)
