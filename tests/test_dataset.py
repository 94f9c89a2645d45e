"""The generator writes a consistent, reproducible, resumable BOP dataset."""

import json
import os
import shutil
from dataclasses import replace

import numpy as np
import pytest

from hdlr.perception import bop
from hdlr.perception.dataset import DONE_MARKER, DatasetConfig, dataset_checksums, generate_dataset

# Small images and no occluders other than the two objects, so the test can predict
# every visible mask from the models alone.
SMALL = DatasetConfig(images=24, seed=11, width=320, height=180, images_per_chunk=8, images_per_setting=4,
                      distractors_max=0, tool_holder=False)
TINY = DatasetConfig(images=4, seed=5, width=96, height=64, images_per_chunk=2, images_per_setting=2)


@pytest.fixture(scope="module")
def small_dataset(tmp_path_factory):
    out = tmp_path_factory.mktemp("small") / "ds"
    report = generate_dataset(SMALL, out, workers=2, progress=False)
    assert report.chunks_rendered == [0, 1, 2] and not report.chunks_failed
    return out


def _iou(a, b):
    union = np.logical_or(a, b).sum()
    return np.logical_and(a, b).sum() / union if union else 1.0


def test_layout_and_annotations(small_dataset):
    camera = json.loads((small_dataset / "camera.json").read_text())
    assert (camera["width"], camera["height"], camera["depth_scale"]) == (320, 180, 0.1)
    info = bop.load_models_info(small_dataset)
    assert set(info) == {1, 2} and "symmetries_continuous" in info[1]
    samples = list(bop.iter_samples(small_dataset))
    assert len(samples) == 24 and len(bop.scene_dirs(small_dataset)) == 3
    for s in samples:
        assert s.rgb.shape == (180, 320, 3) and s.depth_mm.shape == (180, 320)
        assert s.obj_ids == [1, 2]
        for R, t, g, mask, visib in zip(s.R_m2c, s.t_m2c_mm, s.gt_info, s.masks, s.masks_visib):
            np.testing.assert_allclose(R @ R.T, np.eye(3), atol=1e-9)
            assert 100 < t[2] < 2000  # mm: the peg ~0.2-0.5 m, the slab 0.6-1.5 m away
            assert g["px_count_visib"] == visib.sum() <= mask.sum() <= g["px_count_all"]
            assert g["px_count_valid"] <= mask.sum()
            assert g["visib_fract"] == pytest.approx(g["px_count_visib"] / g["px_count_all"])
            assert not np.any(visib & ~mask)
        # The slab is upright and roughly faces the camera: its +z (into the slab) points away.
        R_CO2 = s.R_m2c[1]
        assert R_CO2[2, 2] > np.cos(np.radians(50)) - 1e-9
        # Depth at visible slab pixels agrees with the slab's distance (within its size).
        slab_depth = s.depth_mm[s.masks_visib[1] & (s.depth_mm > 0)]
        assert np.all(np.abs(slab_depth - s.t_m2c_mm[1][2]) < 400)


def test_gt_poses_reproject_onto_visible_masks(small_dataset):
    """Every pose with visib_fract >= 0.9 reprojects onto its mask_visib with IoU >= 0.95.

    The prediction is independent of the generator: the PLY models (mm) at the
    ground-truth poses through cam_K, the peg occluding the slab where it is nearer.
    """
    models = {obj_id: bop.load_model(small_dataset, obj_id) for obj_id in (1, 2)}
    checked, ious = 0, []
    for s in bop.iter_samples(small_dataset):
        silhouettes = [bop.project_model_mask(*models[o], R, t, s.K, 320, 180) for o, R, t in zip(s.obj_ids, s.R_m2c, s.t_m2c_mm)]
        # The generator keeps the peg on the camera's side of the slab's front face (z_O2 < 0), so
        # along every ray the peg comes first; in approach views the slab's near edge may still be
        # closer to the camera than the peg tip.
        p_C_peg = models[1][0] @ s.R_m2c[0].T + s.t_m2c_mm[0]
        peg_in_O2 = (p_C_peg - s.t_m2c_mm[1]) @ s.R_m2c[1]
        assert peg_in_O2[:, 2].max() < 0.0
        assert (-s.t_m2c_mm[1] @ s.R_m2c[1])[2] < 0.0  # the camera is in front of the face too
        expected = [silhouettes[0], silhouettes[1] & ~silhouettes[0]]
        for k in range(2):
            iou = _iou(expected[k], s.masks_visib[k])
            if s.gt_info[k]["px_count_visib"] > 200:
                ious.append(iou)
            if s.gt_info[k]["visib_fract"] >= 0.9:
                checked += 1
                assert iou >= 0.95, (s.scene_id, s.im_id, k, iou)
    assert checked >= 5, "the test dataset must contain fully visible objects to check"
    # Truncated or occluded objects too: their visible part agrees with the models.
    assert np.median(ious) > 0.95 and min(ious) > 0.85


def test_same_seed_same_dataset_any_worker_count(small_dataset, tmp_path):
    again = tmp_path / "again"
    generate_dataset(replace(SMALL, images=16), again, workers=1, progress=False)
    first = dataset_checksums(small_dataset)
    second = dataset_checksums(again)
    assert second and all(first[k] == v for k, v in second.items())
    other = tmp_path / "other_seed"
    generate_dataset(replace(SMALL, images=8, seed=12), other, workers=1, progress=False)
    assert dataset_checksums(other)["train_pbr/000000/scene_gt.json"] != first["train_pbr/000000/scene_gt.json"]


def test_resume_keeps_finished_chunks_and_retries_failures(tmp_path):
    out = tmp_path / "ds"
    report = generate_dataset(TINY, out, workers=1, progress=False, fail_chunks_once=(1,))
    assert report.chunks_retried == [1] and not report.chunks_failed and report.chunks_rendered == [0, 1]
    reference = dataset_checksums(out)
    # Interrupt: chunk 1 never finished (no marker), a partial folder is left behind.
    (out / "train_pbr" / "000001" / DONE_MARKER).unlink()
    (out / "train_pbr" / ".000002.partial").mkdir()
    kept_stamp = os.stat(out / "train_pbr" / "000000" / "scene_gt.json").st_mtime_ns
    with pytest.raises(ValueError, match="not empty"):
        generate_dataset(TINY, out, workers=1, progress=False)
    with pytest.raises(ValueError, match="differ"):
        generate_dataset(replace(TINY, seed=6), out, workers=1, progress=False, resume=True)
    report = generate_dataset(TINY, out, workers=1, progress=False, resume=True)
    assert report.chunks_kept == [0] and report.chunks_rendered == [1]
    assert os.stat(out / "train_pbr" / "000000" / "scene_gt.json").st_mtime_ns == kept_stamp
    assert dataset_checksums(out) == reference
    assert not (out / "train_pbr" / ".000002.partial").exists()
    # A chunk that keeps failing is reported, not hidden.
    report = generate_dataset(TINY, out, workers=1, progress=False, overwrite=True, retries=0, fail_chunks_once=(0,))
    assert list(report.chunks_failed) == [0] and report.chunks_rendered == [1]


@pytest.mark.parametrize("bad, message", [
    (dict(images=0), "images"),
    (dict(slab_distance_min=2.0, slab_distance_max=1.0), "slab_distance"),
    (dict(slab_distance_min=0.3, slab_distance_max=0.4), "pierce"),
    (dict(view_angle_max_deg=1.0, slab_yaw_max_deg=60.0, view_azimuth_max_deg=60.0, slab_tilt_max_deg=20.0), "constraints"),
    (dict(width=8), "small"),
])
def test_impossible_settings_are_refused(tmp_path, bad, message):
    with pytest.raises(ValueError, match=message):
        generate_dataset(replace(TINY, **bad), tmp_path / "x", workers=1, progress=False)


def test_foreign_folder_is_never_deleted(tmp_path):
    (tmp_path / "precious.txt").write_text("keep me")
    with pytest.raises(ValueError, match="refusing"):
        generate_dataset(TINY, tmp_path, workers=1, progress=False, overwrite=True)
    assert (tmp_path / "precious.txt").exists()


def test_command_line(tmp_path, capsys):
    from hdlr.commands import dataset as command

    out = tmp_path / "cli"
    args = ["--out", str(out), "--images", "2", "--seed", "5", "--width", "96", "--height", "64",
            "--images-per-chunk", "2", "--workers", "1", "--no-progress"]
    assert command.main(args) == 0
    assert "1 rendered" in capsys.readouterr().out
    assert command.main(args) == 2  # non-empty folder without --resume / --overwrite
    assert "not empty" in capsys.readouterr().err
    assert command.main(args + ["--resume"]) == 0


def test_ray_tasks_give_the_same_dataset(tmp_path):
    import ray  # a dependency of hdlr: the suite runs the Ray path for real
    local = tmp_path / "local"
    generate_dataset(TINY, local, workers=1, progress=False)
    ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False)
    try:
        report = generate_dataset(TINY, tmp_path / "ray", ray_address="local", progress=False)
    finally:
        ray.shutdown()
    assert report.chunks_rendered == [0, 1]
    assert dataset_checksums(tmp_path / "ray") == dataset_checksums(local)


def test_approach_views_put_the_slab_right_behind_the_peg_tip():
    """Approach views (as while aligning positions): the peg tip stands off a hole along the
    slab normal, the slab upright in the room; free views keep the slab beyond the peg."""
    from hdlr.scenario.vision import camera_config_for_size
    from hdlr.models.objects import PEG_OBJ_ID, SLAB_OBJ_ID, hole_frames
    from hdlr.perception.dataset import sample_poses

    from hdlr.models.objects import BOP_MODELS_DIR

    config = DatasetConfig(approach_probability=1.0)
    camera = camera_config_for_size(640, 480)
    peg, slab = (bop.load_ply(BOP_MODELS_DIR / f"obj_{k:06d}.ply")[0] / 1000.0
                 for k in (PEG_OBJ_ID, SLAB_OBJ_ID))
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


def test_fast_mask_and_depth_helpers_match_bop():
    """The generator's faster silhouette and depth encoding give bop's results exactly."""
    from hdlr.perception.dataset import _encode_depth, _rasterize_model
    from hdlr.models.objects import BOP_MODELS_DIR
    from pydrake.math import RollPitchYaw

    K = np.array([[384.0, 0, 319.5], [0, 384.0, 239.5], [0, 0, 1]])
    generator = np.random.default_rng(0)
    for obj_id in (1, 2):
        vertices, faces = bop.load_ply(BOP_MODELS_DIR / f"obj_{obj_id:06d}.ply")
        for _ in range(6):  # inside, partly outside and beyond the image
            R = RollPitchYaw(*generator.uniform(-np.pi, np.pi, 3)).ToRotationMatrix().matrix()
            t = np.array([*generator.uniform(-400, 400, 2), generator.uniform(400, 1500)])
            expected, x0, y0 = bop.rasterize_model(vertices, faces, R, t, K, 640, 480, 640)
            crop, u0, v0 = _rasterize_model(vertices, faces, R, t, K, 640, 480, 640)
            assert (u0, v0) == (x0, y0) and crop.shape == expected.shape and np.array_equal(crop, expected)
    depth = generator.uniform(-1.0, 8.0, (48, 64)).astype(np.float32)
    depth[:4] = np.inf
    depth[4:8] = np.nan
    depth[8:10] = 1e-6
    np.testing.assert_array_equal(_encode_depth(depth, 0.1), bop.encode_depth(depth, 0.1))


def test_a_failed_write_fails_the_chunk_without_a_marker(tmp_path, monkeypatch):
    from hdlr.perception import dataset

    original = dataset._annotate_and_write

    def failing(config, camera, models, chunk_dir, frame):
        if frame.im_id == 1:
            raise OSError("disk full")
        return original(config, camera, models, chunk_dir, frame)

    monkeypatch.setattr(dataset, "_annotate_and_write", failing)
    with pytest.raises(OSError, match="disk full"):
        dataset.render_chunk(replace(TINY, images=3, images_per_chunk=3), 0, tmp_path / "chunk")
    assert not (tmp_path / "chunk" / DONE_MARKER).exists()
