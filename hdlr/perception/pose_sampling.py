"""Where the dataset puts the camera, the slab, the peg and the distractors: rejection sampling
within the application's constraints (plain numpy and pydrake.math).

Two kinds of view (DatasetConfig.approach_probability): free views of the slab 0.6-1.5 m away,
and approach views with the slab right behind the peg tip, as the crane sees it while aligning
positions. Every draw comes from the generator passed in, in a fixed order, so a chunk's seed
fixes its poses.
"""

import math

import numpy as np

from hdlr.models.objects import hole_frames
from hdlr.perception.dataset_config import DatasetConfig


def _unit(v):
    """v / |v| with the length from math.hypot: np.linalg.norm of a vector is BLAS's ddot, whose
    kernel (and so the last bit) depends on the CPU (OpenBLAS picks SkylakeX or Haswell kernels at
    run time), and these numbers are written into the dataset's files."""
    v = np.asarray(v, dtype=float)
    return v / math.hypot(*v)


def _rotation_look_at(z_axis):
    """R_WC whose +z is z_axis and whose +y points as far down (world -z) as possible."""
    from pydrake.math import RotationMatrix

    z = _unit(z_axis)
    x = _unit(np.cross(z, [0.0, 0.0, 1.0]))
    y = np.cross(z, x)
    return RotationMatrix(np.column_stack([x, y, z]))


def X_FC(config: DatasetConfig):
    """The camera in the flange frame: looking along flange +x, pitched down."""
    from pydrake.math import RigidTransform, RollPitchYaw, RotationMatrix

    R_F_look = RotationMatrix(RollPitchYaw(np.radians([-90.0, 0.0, -90.0])))
    R_FC = RotationMatrix.MakeYRotation(np.radians(config.camera_pitch_down_deg)) @ R_F_look
    return RigidTransform(R_FC, config.p_FC)


def sample_X_CO1(config: DatasetConfig, generator: np.random.Generator):
    """Peg pose in the camera frame: nominal mount with the dataset's wider offsets."""
    from pydrake.math import RigidTransform, RollPitchYaw, RotationMatrix

    R_F_look = RotationMatrix(RollPitchYaw(np.radians([-90.0, 0.0, -90.0])))
    X_FO1_nominal = RigidTransform(R_F_look, config.p_FO1)
    a = np.radians(config.mount_angle_range_deg)
    tilt = RollPitchYaw(generator.uniform(-a, a), generator.uniform(-a, a), generator.uniform(-np.pi, np.pi))
    dp = generator.uniform(-config.mount_position_range, config.mount_position_range, 3)
    return X_FC(config).inverse() @ X_FO1_nominal @ RigidTransform(RotationMatrix(tilt), dp)


def sample_poses(config: DatasetConfig, camera, generator: np.random.Generator, peg_vertices, slab_vertices):
    """(X_WC, X_WO2, X_CO1) within the application's constraints, by rejection sampling.

    Raises ValueError when no sample satisfies the constraints in max_pose_tries tries.
    """
    from pydrake.math import RigidTransform, RollPitchYaw, RotationMatrix

    K = camera.K()
    R_W_look = RotationMatrix(RollPitchYaw(np.radians([-90.0, 0.0, -90.0])))
    # Drawn once per image (not per try) so the fraction of approach views is exact in law.
    approach = config.approach_probability > 0 and generator.random() < config.approach_probability
    for _ in range(config.max_pose_tries):
        if approach:
            sample = _sample_approach(config, generator, R_W_look)
            if sample is not None:
                return sample
            continue
        yaw = np.radians(generator.uniform(-config.slab_yaw_max_deg, config.slab_yaw_max_deg))
        tilt = np.radians(config.slab_tilt_max_deg)
        R_tilt = RotationMatrix(RollPitchYaw(generator.uniform(-tilt, tilt), generator.uniform(-tilt, tilt), 0.0))
        R_WO2 = RotationMatrix.MakeZRotation(yaw) @ R_W_look @ R_tilt
        p_WO2 = np.array([5.5 + generator.uniform(-0.3, 0.3), generator.uniform(-0.4, 0.4),
                          generator.uniform(config.slab_height_min, config.slab_height_max)])
        X_WO2 = RigidTransform(R_WO2, p_WO2)
        # Camera on the front side of the slab: direction rotated from the slab's -z (its outward normal).
        d = generator.uniform(config.slab_distance_min, config.slab_distance_max)
        azimuth = np.radians(generator.uniform(-config.view_azimuth_max_deg, config.view_azimuth_max_deg))
        elevation = np.radians(generator.uniform(config.view_elevation_min_deg, config.view_elevation_max_deg))
        heading = math.atan2(-R_WO2.col(2)[1], -R_WO2.col(2)[0]) + azimuth
        u = np.array([math.cos(elevation) * math.cos(heading), math.cos(elevation) * math.sin(heading),
                      math.sin(elevation)])
        p_WC = p_WO2 + d * u
        if not 0.3 < p_WC[2] < 3.5:
            continue
        aim = p_WO2 + R_WO2 @ np.array([*generator.uniform(-config.aim_offset_max, config.aim_offset_max, 2), 0.0])
        roll = np.radians(generator.uniform(-config.camera_roll_max_deg, config.camera_roll_max_deg))
        R_WC = _rotation_look_at(aim - p_WC) @ RotationMatrix.MakeZRotation(roll)
        X_WC = RigidTransform(R_WC, p_WC)
        # The slab faces the camera within the allowed angle (its normal is -z_O2).
        cos_view = float(sum(R_WC.col(2) * R_WO2.col(2)))
        if cos_view < math.cos(np.radians(config.view_angle_max_deg)):
            continue
        X_CO2 = X_WC.inverse() @ X_WO2
        X_CO1 = sample_X_CO1(config, generator)
        # Both objects in front of the near plane; the slab's centre inside the image.
        # (Drake's products, not numpy's BLAS ones: the same bits on every CPU.)
        p_C_slab = X_CO2.multiply(slab_vertices.T).T
        p_C_peg = X_CO1.multiply(peg_vertices.T).T
        if p_C_slab[:, 2].min() < 0.3 or p_C_peg[:, 2].min() < camera.clipping_near + 0.02:
            continue
        # The peg stays in front of the slab (it may not pierce it).
        if p_C_peg[:, 2].max() >= p_C_slab[:, 2].min():
            continue
        p = X_CO2.translation()
        u_px, v_px = K[0, 0] * p[0] / p[2] + K[0, 2], K[1, 1] * p[1] / p[2] + K[1, 2]
        if not (0 <= u_px < camera.width and 0 <= v_px < camera.height):
            continue
        return X_WC, X_WO2, X_CO1
    raise ValueError(
        f"dataset: no camera/slab pose satisfies the constraints in {config.max_pose_tries} tries; "
        "widen the distance, angle or elevation ranges"
    )


def _sample_approach(config: DatasetConfig, generator: np.random.Generator, R_W_look):
    """(X_WC, X_WO2, X_CO1) of an approach view, or None when this draw breaks a constraint.

    The slab pose follows from the peg's: X_O2O1 = X_O2Hk · X_HkO1 with the tip standing off
    the face and tilted a little; the slab is placed upright in the room and the camera
    follows from X_WC = X_WO2 · X_CO2⁻¹.
    """
    from pydrake.math import RigidTransform, RollPitchYaw, RotationMatrix

    X_CO1 = sample_X_CO1(config, generator)
    holes = hole_frames()
    X_O2Hk = holes[int(generator.integers(len(holes)))]
    tilt = np.radians(config.approach_tilt_max_deg)
    standoff = generator.uniform(config.approach_standoff_min, config.approach_standoff_max)
    lateral = generator.uniform(-config.approach_lateral_max, config.approach_lateral_max, 2)
    R_HkO1 = RotationMatrix(RollPitchYaw(*generator.uniform(-tilt, tilt, 2), 0.0))
    X_HkO1 = RigidTransform(R_HkO1, [lateral[0], lateral[1], -standoff])
    X_CO2_raw = X_CO1 @ (X_O2Hk @ X_HkO1).inverse()
    # The peg spins freely about its axis: choose the spin that shows the slab upright in the
    # image (its +y along the camera's +y, as after the orientation alignment), then roll.
    z = X_CO2_raw.rotation().col(2)
    x = np.array([1.0, 0.0, 0.0]) - z[0] * z
    if math.hypot(*x) < 0.3:
        return None
    x = _unit(x)
    upright = RotationMatrix(np.column_stack([x, np.cross(z, x), z]))
    roll = np.radians(generator.uniform(-config.camera_roll_max_deg, config.camera_roll_max_deg))
    R_spin = X_CO2_raw.rotation().inverse() @ upright @ RotationMatrix.MakeZRotation(roll)
    # Spinning O2 about its own z through the hole keeps the peg-to-hole geometry.
    p_Hk = X_CO2_raw @ X_O2Hk.translation()
    R_CO2 = X_CO2_raw.rotation() @ R_spin
    X_CO2 = RigidTransform(R_CO2, p_Hk - R_CO2 @ X_O2Hk.translation())
    # The slab upright in the room, the camera where the crane would hold it.
    yaw = np.radians(generator.uniform(-config.slab_yaw_max_deg, config.slab_yaw_max_deg))
    slab_tilt = np.radians(config.slab_tilt_max_deg)
    R_WO2 = RotationMatrix.MakeZRotation(yaw) @ R_W_look @ RotationMatrix(
        RollPitchYaw(*generator.uniform(-slab_tilt, slab_tilt, 2), 0.0))
    p_WO2 = np.array([5.5 + generator.uniform(-0.3, 0.3), generator.uniform(-0.4, 0.4),
                      generator.uniform(config.slab_height_min, config.slab_height_max)])
    X_WO2 = RigidTransform(R_WO2, p_WO2)
    X_WC = X_WO2 @ X_CO2.inverse()
    if not 0.3 < X_WC.translation()[2] < 3.5:
        return None
    # The camera looks at the slab's front (its normal -z_O2 faces the camera).
    if X_CO2.rotation().col(2)[2] < math.cos(np.radians(config.view_angle_max_deg)):
        return None
    return X_WC, X_WO2, X_CO1


def sample_distractor_pose(generator, X_WC, X_WO2):
    """X_WD of a distractor: somewhere around the slab (beside, behind or on the floor),
    occasionally between the camera and the slab as a partial occluder."""
    from pydrake.math import RigidTransform, RollPitchYaw

    p_WO2 = X_WO2.translation()
    choice = generator.random()
    if choice < 0.15:  # between camera and slab: a partial occluder
        t = generator.uniform(0.5, 0.9)
        p = X_WC.translation() + t * (p_WO2 - X_WC.translation()) + generator.uniform(-0.4, 0.4, 3)
    elif choice < 0.6:
        p = p_WO2 + X_WO2.rotation() @ np.array([generator.uniform(-1.5, 1.5), generator.uniform(-0.5, 0.8),
                                                 generator.uniform(0.1, 1.5)])
    else:
        p = np.array([generator.uniform(4.0, 7.8), generator.uniform(-3.5, 3.5), generator.uniform(0.1, 0.3)])
    return RigidTransform(RollPitchYaw(generator.uniform(-np.pi, np.pi, 3)), p)

