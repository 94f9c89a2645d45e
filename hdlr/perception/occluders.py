"""Where the unseen family's occluders stand (hdlr.perception.appearance): a cable stretched across
the slab and a plate partly in front of it, both between the slab's face and the camera.

In the dataset they are drawn per image, anywhere in front of the face that keeps them clear of the
peg and the camera (`sample_occluder_pose`). In the closed loop (`loop_occluder_pose`) they are fixed
to the slab and keep clear of every hole's approach: the cable runs between the hole rows or
columns, the plate covers part of the margin outside the hole cells.

Poses are in the slab frame O2 (+z into the slab: in front of the face is z < 0). A cable is a
Drake Cylinder (radius size[0], length size[1]) along its frame's z; a plate is a Box of `size`.
"""

import numpy as np

from hdlr.models.objects import SlabGeometry

# An occluder that finds no free place is parked here in O2, out of every view (beyond the far
# clipping plane, behind the slab).
PARKED_O2 = (0.0, 0.0, 50.0)
# Least clearance from the peg (and the camera: 5 cm) of an occluder's surface, metres.
PEG_CLEARANCE_M = 0.005
CAMERA_CLEARANCE_M = 0.05
TRIES = 30


def _cable_transform(p_O2, axis_O2):
    from pydrake.math import RigidTransform, RotationMatrix

    axis = np.asarray(axis_O2, float) / np.linalg.norm(axis_O2)
    return RigidTransform(RotationMatrix.MakeFromOneVector(axis, 2), np.asarray(p_O2, float))


def _cable_clear(X_O2G, radius, points_O2, clearance) -> bool:
    p, axis = X_O2G.translation(), X_O2G.rotation().matrix()[:, 2]
    d = points_O2 - p
    lateral = d - np.outer(d @ axis, axis)
    return bool(np.linalg.norm(lateral, axis=1).min(initial=np.inf) > radius + clearance)


def _plate_clear(X_O2G, size, points_O2, clearance) -> bool:
    local = (points_O2 - X_O2G.translation()) @ X_O2G.rotation().matrix()
    inside = np.all(np.abs(local) < np.asarray(size) / 2 + clearance, axis=1)
    return not bool(inside.any())


def parked_pose():
    from pydrake.math import RigidTransform

    return RigidTransform(np.array(PARKED_O2))


def sample_occluder_pose(spec, generator: np.random.Generator, X_O2C, X_CO1, peg_points_O1: np.ndarray):
    """X_O2G of one dataset occluder (`spec`: a ShapeSpec "cable" or "plate") for the camera at X_O2C
    and the peg at X_CO1; parked out of view (`parked_pose`) where no pose keeps clear."""
    from pydrake.math import RigidTransform, RollPitchYaw

    slab = SlabGeometry()
    peg_O2 = (X_O2C @ X_CO1).multiply(np.asarray(peg_points_O1, float).T).T
    camera_O2 = X_O2C.translation()[None, :]
    camera_depth = -camera_O2[0, 2]
    if camera_depth < 0.15:
        return parked_pose()
    for _ in range(TRIES):
        d = generator.uniform(0.01, min(0.25, camera_depth - 0.1))
        if spec.shape == "cable":
            radius = float(spec.size[0])
            theta, tilt = generator.uniform(0, np.pi), generator.uniform(-0.15, 0.15)
            p = [generator.uniform(-0.4, 0.4) * slab.width, generator.uniform(-0.4, 0.4) * slab.height, -d - radius]
            X = _cable_transform(p, [np.cos(theta), np.sin(theta), tilt])
            if _cable_clear(X, radius, peg_O2, PEG_CLEARANCE_M) and _cable_clear(X, radius, camera_O2,
                                                                              CAMERA_CLEARANCE_M):
                return X
        else:
            size = np.asarray(spec.size, float)
            cx, cy = generator.uniform(-0.75, 0.75) * slab.width, generator.uniform(-0.8, 0.8) * slab.height
            if abs(cx) < 0.2 * slab.width and abs(cy) < 0.2 * slab.height:
                continue  # it would hide the middle of the slab, not part of it
            rpy = [generator.uniform(-0.25, 0.25), generator.uniform(-0.25, 0.25), generator.uniform(-np.pi, np.pi)]
            X = RigidTransform(RollPitchYaw(rpy), [cx, cy, -d - size.max() / 2])
            if _plate_clear(X, size, peg_O2, PEG_CLEARANCE_M) and _plate_clear(X, size, camera_O2,
                                                                             CAMERA_CLEARANCE_M):
                return X
    return parked_pose()


def loop_occluder_pose(spec, generator: np.random.Generator):
    """X_O2G of one closed-loop occluder, fixed to the slab, off every hole's approach corridor (a
    peg of 20 mm radius along each hole's axis)."""
    from pydrake.math import RigidTransform, RollPitchYaw

    slab = SlabGeometry()
    xs, ys = np.abs(slab.hole_centres_x), np.abs(slab.hole_centres_y)
    corridor = 0.020 + 0.010  # the peg's radius and a margin
    if spec.shape == "cable":
        radius = float(spec.size[0])
        d = generator.uniform(0.03, 0.2)
        angle = np.radians(generator.uniform(-4.0, 4.0))
        if generator.random() < 0.5:  # between the hole rows, nearly horizontal
            room = ys.min() - corridor - radius - np.tan(abs(angle)) * xs.max()
            p = [0.0, generator.uniform(-1, 1) * max(room, 0.0) * 0.5, -d - radius]
            axis = [np.cos(angle), np.sin(angle), 0.0]
        else:  # between the hole columns, nearly vertical
            room = xs.min() - corridor - radius - np.tan(abs(angle)) * ys.max()
            p = [generator.uniform(-1, 1) * max(room, 0.0) * 0.5, 0.0, -d - radius]
            axis = [np.sin(angle), np.cos(angle), 0.0]
        return _cable_transform(p, axis)
    size = np.asarray(spec.size, float)
    d = generator.uniform(0.01, 0.1)
    side = int(generator.integers(4))
    yaw = generator.uniform(-0.1, 0.1)
    if side < 2:  # beside the hole columns, over the left or right margin
        half = abs(np.cos(yaw)) * size[0] / 2 + abs(np.sin(yaw)) * size[1] / 2
        p = [(1 if side else -1) * (xs.max() + corridor + half + generator.uniform(0.0, 0.04)),
             generator.uniform(-0.5, 0.5) * slab.height, -d - size[2] / 2]
    else:  # above or below the hole rows
        half = abs(np.sin(yaw)) * size[0] / 2 + abs(np.cos(yaw)) * size[1] / 2
        p = [generator.uniform(-0.5, 0.5) * slab.width,
             (1 if side == 3 else -1) * (ys.max() + corridor + half + generator.uniform(0.0, 0.04)),
             -d - size[2] / 2]
    return RigidTransform(RollPitchYaw([0.0, 0.0, yaw]), p)
