"""The generator (hdlr.experiments.dataset) writes a consistent, reproducible, resumable BOP dataset."""

import hashlib
import json
import os
from dataclasses import replace

import numpy as np
import pytest

from hdlr.experiments import dataset
from hdlr.experiments.dataset import DONE_MARKER, dataset_checksums, generate_dataset
from hdlr.perception import bop
from hdlr.perception.dataset_config import DatasetConfig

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
        silhouettes = [bop.project_model_mask(*models[o], R, t, s.K, 320, 180)
                       for o, R, t in zip(s.obj_ids, s.R_m2c, s.t_m2c_mm)]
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


def _failing(monkeypatch, chunks, times):
    """render_chunk fails for `chunks` on their first `times` tries (in this process: workers=1)."""
    original, tries = dataset.render_chunk, {}

    def render_chunk(config, chunk_index, chunk_dir):
        tries[chunk_index] = tries.get(chunk_index, 0) + 1
        if chunk_index in chunks and tries[chunk_index] <= times:
            raise RuntimeError(f"chunk {chunk_index}: failure requested by the test")
        return original(config, chunk_index, chunk_dir)

    monkeypatch.setattr(dataset, "render_chunk", render_chunk)


def test_resume_keeps_finished_chunks_and_retries_failures(tmp_path, monkeypatch):
    out = tmp_path / "ds"
    with monkeypatch.context() as patch:
        _failing(patch, chunks=(1,), times=1)
        report = generate_dataset(TINY, out, workers=1, progress=False)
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
    _failing(monkeypatch, chunks=(0,), times=1)
    report = generate_dataset(TINY, out, workers=1, progress=False, overwrite=True, retries=0)
    assert report.chunks_failed == {0: "RuntimeError: chunk 0: failure requested by the test"}
    assert report.chunks_rendered == [1] and not (out / "train_pbr" / "000000").exists()


@pytest.mark.parametrize("bad, message", [
    (dict(images=0), "images"),
    (dict(slab_distance_min=2.0, slab_distance_max=1.0), "slab_distance"),
    (dict(slab_distance_min=0.3, slab_distance_max=0.4), "pierce"),
    (dict(view_angle_max_deg=1.0, slab_yaw_max_deg=60.0, view_azimuth_max_deg=60.0, slab_tilt_max_deg=20.0),
     "constraints"),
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
    from hdlr.cli import main

    out = tmp_path / "cli"
    args = ["dataset", "--out", str(out), "--images", "2", "--seed", "5", "--width", "96", "--height", "64",
            "--images-per-chunk", "2", "--workers", "1", "--no-progress"]
    assert main(args) == 0
    assert "1 rendered" in capsys.readouterr().out
    assert main(args) == 2  # non-empty folder without --resume / --overwrite
    assert "not empty" in capsys.readouterr().err
    assert main(args + ["--resume"]) == 0


def test_ray_tasks_give_the_same_dataset(tmp_path):
    """Chunks as Ray tasks on an existing cluster (a local head bound to 127.0.0.1 only)."""
    from ray_loopback import loopback_ray_cluster

    local = tmp_path / "local"
    generate_dataset(TINY, local, workers=1, progress=False)
    with loopback_ray_cluster() as address:
        report = generate_dataset(TINY, tmp_path / "ray", ray_address=address, progress=False)
    assert report.chunks_rendered == [0, 1]
    assert dataset_checksums(tmp_path / "ray") == dataset_checksums(local)
    with pytest.raises(ValueError, match="existing Ray cluster"):
        generate_dataset(TINY, tmp_path / "refused", ray_address="local", progress=False)


def test_a_failed_write_fails_the_chunk_without_a_marker(tmp_path, monkeypatch):
    original = dataset._annotate_and_write

    def failing(config, camera, models, chunk_dir, frame):
        if frame.im_id == 1:
            raise OSError("disk full")
        return original(config, camera, models, chunk_dir, frame)

    monkeypatch.setattr(dataset, "_annotate_and_write", failing)
    with pytest.raises(OSError, match="disk full"):
        dataset.render_chunk(replace(TINY, images=3, images_per_chunk=3), 0, tmp_path / "chunk")
    assert not (tmp_path / "chunk" / DONE_MARKER).exists()


# sha256 of the sorted `dataset_checksums` of two small datasets, made by the generator before
# it was split into perception / diagrams / experiments (issue 10); the split must not change a
# byte. MIXED has approach views too. The pixels depend on the renderer (Drake's VTK on Mesa's
# llvmpipe here): after a renderer upgrade, regenerate them and say so in the commit.
MIXED = DatasetConfig(images=6, seed=7, width=160, height=120, images_per_chunk=3, images_per_setting=3,
                      approach_probability=0.5)
PINNED = {
    "tiny": ("e4e964c4600a7ee376a64930b8daee2e6152f6ededd94e2e4b97def027a0c171", TINY),
    "mixed": ("f4e43dc3e990c67003ba6f35e34c2218a34cd33090dd98234a70a661096bd4fe", MIXED),
}


@pytest.mark.parametrize("name", sorted(PINNED))
def test_output_is_byte_identical_to_the_pinned_hashes(tmp_path, name):
    expected, config = PINNED[name]
    generate_dataset(config, tmp_path / name, workers=1, progress=False)
    checksums = dataset_checksums(tmp_path / name)
    # Per chunk its three JSON files; per image rgb, depth and two masks of each object.
    assert len(checksums) == 3 * len(config.chunk_sizes()) + 6 * config.images
    assert hashlib.sha256(json.dumps(checksums, sort_keys=True).encode()).hexdigest() == expected
