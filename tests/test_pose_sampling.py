"""The dataset's poses keep to the application's constraints: free views and approach views."""

import numpy as np

from hdlr.models.objects import BOP_MODELS_DIR, PEG_OBJ_ID, SLAB_OBJ_ID, hole_frames
from hdlr.perception import bop
from hdlr.perception.dataset_config import DatasetConfig
from hdlr.perception.pose_sampling import X_FC, sample_distractor_pose, sample_poses
from hdlr.scenario.vision import camera_config_for_size


def _vertices_m():
    return [bop.load_ply(BOP_MODELS_DIR / f"obj_{k:06d}.ply")[0] / 1000.0 for k in (PEG_OBJ_ID, SLAB_OBJ_ID)]


def test_approach_views_put_the_slab_right_behind_the_peg_tip():
    """Approach views (as while aligning positions): the peg tip stands off a hole along the
    slab normal, the slab upright in the room; free views keep the slab beyond the peg."""
    config = DatasetConfig(approach_probability=1.0)
    camera = camera_config_for_size(640, 480)
    peg, slab = _vertices_m()
    holes = [X.translation() for X in hole_frames()]
    generator = np.random.default_rng(3)
    for _ in range(30):
        X_WC, X_WO2, X_CO1 = sample_poses(config, camera, generator, peg, slab)
        X_O2O1 = (X_WC.inverse() @ X_WO2).inverse() @ X_CO1
        tip = X_O2O1.translation()
        assert -config.approach_standoff_max - 0.01 <= tip[2] <= -config.approach_standoff_min + 0.003
        lateral = min(np.linalg.norm(tip[:2] - h[:2]) for h in holes)
        assert lateral <= np.sqrt(2) * config.approach_lateral_max + 0.03
        axis = X_O2O1.rotation().matrix()[:, 2]
        assert np.degrees(np.arccos(np.clip(axis[2], -1, 1))) <= 1.5 * config.approach_tilt_max_deg + 1
        up = -X_WO2.rotation().matrix()[:, 1]  # the slab's up axis in the room
        assert up[2] > np.cos(np.radians(config.slab_tilt_max_deg * 1.5))


def test_free_views_keep_the_distance_and_angle_and_repeat_with_the_seed():
    config = DatasetConfig(approach_probability=0.0)
    camera = camera_config_for_size(640, 480)
    peg, slab = _vertices_m()
    draws = []
    for seed in (4, 4):
        generator = np.random.default_rng(seed)
        draws.append([sample_poses(config, camera, generator, peg, slab) for _ in range(20)])
    for (X_WC, X_WO2, X_CO1), (Y_WC, _, _) in zip(*draws):
        assert X_WC.IsExactlyEqualTo(Y_WC)
        X_CO2 = X_WC.inverse() @ X_WO2
        distance = np.linalg.norm(X_CO2.translation())
        # The camera's distance to the slab centre; the aim offset tilts the axis a little.
        assert config.slab_distance_min - 1e-9 <= distance <= config.slab_distance_max + 1e-9
        assert X_CO2.rotation().col(2)[2] >= np.cos(np.radians(config.view_angle_max_deg)) - 1e-9
        # The peg's mount is the nominal one within the dataset's range (flange frame F).
        X_FO1 = X_FC(config) @ X_CO1
        assert np.all(np.abs(X_FO1.translation() - config.p_FO1) < np.sqrt(3) * config.mount_position_range + 1e-9)


def test_distractors_stay_in_the_room():
    config = DatasetConfig()
    camera = camera_config_for_size(640, 480)
    generator = np.random.default_rng(8)
    X_WC, X_WO2, _ = sample_poses(config, camera, generator, *_vertices_m())
    for _ in range(50):
        p = sample_distractor_pose(generator, X_WC, X_WO2).translation()
        assert 3.0 < p[0] < 8.0 and abs(p[1]) < 4.0 and -0.5 < p[2] < 4.0
