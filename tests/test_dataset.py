"""The generator (hdlr.experiments.dataset) writes a consistent, reproducible, resumable BOP dataset."""

import hashlib
import json
import os
from dataclasses import asdict, replace

import cv2
import numpy as np
import pytest
from numpy._core._multiarray_umath import __cpu_features__

from hdlr.experiments import dataset
from hdlr.experiments.dataset import DONE_MARKER, dataset_checksums, generate_dataset
from hdlr.perception import bop
from hdlr.perception.dataset_config import DatasetConfig
from hdlr.perception.dataset_noise import DatasetCamera
from hdlr.perception.sensor_model import draw_sensor_case, sensor_preset

# Small images and no occluders other than the two objects, so the test can predict
# every visible mask from the models alone; the ideal camera, so through cam_K exactly.
SMALL = DatasetConfig(images=24, seed=11, width=320, height=180, images_per_chunk=8, images_per_setting=4,
                      distractors_max=0, tool_holder=False, sensing="ideal")
# The same first chunk with the realistic camera (the default): the same scenes and poses.
REALISTIC = replace(SMALL, images=8, sensing="realistic")
TINY = DatasetConfig(images=4, seed=5, width=96, height=64, images_per_chunk=2, images_per_setting=2)


@pytest.fixture(scope="module")
def small_dataset(tmp_path_factory):
    out = tmp_path_factory.mktemp("small") / "ds"
    report = generate_dataset(SMALL, out, workers=2, progress=False)
    assert report.chunks_rendered == [0, 1, 2] and not report.chunks_failed
    return out


@pytest.fixture(scope="module")
def realistic_dataset(tmp_path_factory):
    out = tmp_path_factory.mktemp("realistic") / "ds"
    generate_dataset(REALISTIC, out, workers=1, progress=False)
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


def _image_case(config, chunk, im_id):
    """The sensor case of one image, drawn as the generator draws it (its own seed's first child)."""
    seed = np.random.SeedSequence([config.seed, chunk], spawn_key=(im_id,))
    K = dataset.dataset_camera(config).K()
    return draw_sensor_case(config.sensor_model_config(), K, np.random.default_rng(seed.spawn(2)[0]))


def test_realistic_split_is_rectified_to_each_images_calibration(realistic_dataset, small_dataset):
    """cam_K is the calibration each image's case drew (the images are undistorted with it); camera.json
    keeps the nominal K; the poses are the true ones, the same as the ideal split's; the metadata says how
    the images were sensed."""
    record = json.loads((realistic_dataset / "dataset_config.json").read_text())
    assert record["sensing"] == "realistic" and record["sensor_model"] == asdict(sensor_preset("realistic"))
    assert json.loads((small_dataset / "dataset_config.json").read_text())["sensing"] == "ideal"
    nominal = dataset.dataset_camera(REALISTIC).K()
    camera = json.loads((realistic_dataset / "camera.json").read_text())
    assert [camera[k] for k in ("fx", "fy", "cx", "cy")] == [nominal[0, 0], nominal[1, 1], nominal[0, 2], nominal[1, 2]]
    scene = realistic_dataset / "train_pbr" / "000000"
    cam_K = {int(k): np.reshape(v["cam_K"], (3, 3)) for k, v in bop.read_json(scene / "scene_camera.json").items()}
    assert len(cam_K) == 8
    for im_id, K in cam_K.items():
        np.testing.assert_array_equal(K, _image_case(REALISTIC, 0, im_id).K_calibrated)
        assert 0.1 < np.abs(K - nominal).max() < 5.0  # a calibration residual: pixels, not tens
    assert len({K[0, 2] for K in cam_K.values()}) == 8  # a fresh case per image
    assert (bop.read_json(scene / "scene_gt.json")
            == bop.read_json(small_dataset / "train_pbr" / "000000" / "scene_gt.json"))
    ideal = next(iter(bop.read_json(small_dataset / "train_pbr" / "000000" / "scene_camera.json").values()))
    np.testing.assert_array_equal(np.reshape(ideal["cam_K"], (3, 3)), nominal)


def _visible_mask_ious(dataset_dir):
    models = {obj_id: bop.load_model(dataset_dir, obj_id) for obj_id in (1, 2)}
    ious = []
    for s in bop.iter_samples(dataset_dir):
        silhouettes = [bop.project_model_mask(*models[o], R, t, s.K, 320, 180)
                       for o, R, t in zip(s.obj_ids, s.R_m2c, s.t_m2c_mm)]
        expected = [silhouettes[0], silhouettes[1] & ~silhouettes[0]]
        ious += [_iou(expected[k], s.masks_visib[k]) for k in range(2) if s.gt_info[k]["px_count_visib"] > 200]
        for g, mask, visib in zip(s.gt_info, s.masks, s.masks_visib):
            assert g["px_count_visib"] == visib.sum() and not np.any(visib & ~mask)
    return ious


def test_realistic_masks_and_the_true_poses_through_cam_K(realistic_dataset, tmp_path):
    """The masks follow the pixels. Through the calibrated cam_K the true poses miss them by the calibration
    residual (a pixel or so: at 320 x 180 a visible IoU of about 0.93, measured); through the true K they fit
    as well as in the ideal split (about 0.98), the lens's distortion residual aside."""
    calibrated = _visible_mask_ious(realistic_dataset)
    generate_dataset(replace(REALISTIC, label_intrinsics="true"), tmp_path / "true", workers=1, progress=False)
    true = _visible_mask_ious(tmp_path / "true")
    assert len(calibrated) == len(true) >= 8
    assert 0.85 < np.median(calibrated) < 0.97 and min(calibrated) > 0.6
    assert np.median(true) > 0.97 and min(true) > 0.93
    nominal = dataset.dataset_camera(REALISTIC).K()
    assert all(np.array_equal(s.K, nominal) for s in bop.iter_samples(tmp_path / "true", load_masks=False))


def _recording_sense(monkeypatch):
    """Records (render rgb, depth, label, sensed image) of every image DatasetCamera.sense handles."""
    calls, original = [], DatasetCamera.sense

    def sense(self, rgb, depth, label, case_generator, frame_generator):
        image = original(self, rgb, depth, label, case_generator, frame_generator)
        calls.append((rgb, depth, label, image))
        return image

    monkeypatch.setattr(DatasetCamera, "sense", sense)
    return calls


def test_ideal_sensing_stores_the_renders(tmp_path, monkeypatch):
    calls = _recording_sense(monkeypatch)
    config = replace(REALISTIC, images=4, images_per_chunk=4, sensing="ideal")
    dataset.render_chunk(config, 0, tmp_path / "000000")
    assert len(calls) == 4
    for (rgb, depth, label, image), s in zip(calls, bop.load_scene(tmp_path / "000000")):
        assert rgb.shape == (180, 320, 3)  # no lens, no margin
        np.testing.assert_array_equal(image.rgb, rgb)
        np.testing.assert_array_equal(image.depth, np.where(np.isfinite(depth) & (depth > 0), depth, 0))
        np.testing.assert_array_equal(image.label, label)
        valid = np.isfinite(depth) & (depth > 0)
        np.testing.assert_allclose(s.depth_mm[valid], depth[valid] * 1000.0, atol=0.05 + 1e-3)
        np.testing.assert_array_equal(s.K, dataset.dataset_camera(config).K())


def test_realistic_sensing_adds_the_models_depth_noise(tmp_path, monkeypatch):
    """On the slab's face, away from its edges and holes, the render's depth is smooth and the stored
    depth has the sensor model's noise: second differences of a plane are ~0, of noise sqrt(6) sigma."""
    calls = _recording_sense(monkeypatch)
    config = replace(REALISTIC, images=4, images_per_chunk=4)
    dataset.render_chunk(config, 0, tmp_path / "000000")
    margin = (calls[0][0].shape[1] - 320) // 2
    assert margin > 0 and calls[0][0].shape[:2] == (180 + 2 * margin, 320 + 2 * margin)
    depth_config = sensor_preset("realistic").depth

    def face_second_differences(z, face):
        face = cv2.erode(face.astype(np.uint8), np.ones((9, 9), np.uint8)) > 0
        rows = face[:, :-2] & face[:, 1:-1] & face[:, 2:] & (z[:, :-2] > 0) & (z[:, 1:-1] > 0) & (z[:, 2:] > 0)
        return (z[:, :-2] - 2 * z[:, 1:-1] + z[:, 2:])[rows], z[:, 1:-1][rows]

    ratios = []
    for _rgb, depth, label, image in calls:
        render_second, _ = face_second_differences(np.where(np.isfinite(depth), depth, 0), label == 2)
        second, z = face_second_differences(image.depth, image.label == 2)
        if len(second) < 200:
            continue  # too little of the face in view
        assert np.std(render_second) < 2e-4  # the render: a smooth plane
        sigma = (depth_config.axial_std_constant
                 + depth_config.axial_std_quadratic * (np.mean(z) - depth_config.axial_std_reference_depth) ** 2)
        ratios.append(np.std(second) / np.sqrt(6) / sigma)
    # The model's noise; quantization (1/32 px disparity steps) and a slanted face's angle term add a little.
    assert len(ratios) >= 2 and all(0.85 < r < 1.3 for r in ratios), ratios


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
    assert json.loads((out / "dataset_config.json").read_text())["sensing"] == "realistic"  # the default
    # --sensing names the preset, --sensor-config changes some of its keys; both reach the metadata.
    (tmp_path / "sensor.yaml").write_text("depth:\n  bias_scale_std: 0.0\n")
    assert main(args[:2] + [str(tmp_path / "harsh")] + args[3:] + ["--sensing", "harsh", "--sensor-config",
                                                                  str(tmp_path / "sensor.yaml"),
                                                                  "--label-intrinsics", "true"]) == 0
    record = json.loads((tmp_path / "harsh" / "dataset_config.json").read_text())
    expected = asdict(sensor_preset("harsh"))
    expected["depth"]["bias_scale_std"] = 0.0
    assert record["sensing"] == "harsh" and record["sensor_model"] == expected
    assert record["label_intrinsics"] == "true"
    (tmp_path / "typo.yaml").write_text("depth:\n  bias_scale: 0.0\n")
    capsys.readouterr()
    assert main(args[:2] + [str(tmp_path / "typo")] + args[3:] + ["--sensor-config", str(tmp_path / "typo.yaml")]) == 2
    assert "bias_scale" in capsys.readouterr().err  # an unknown key is an error, not a silent default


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

    def failing(config, camera, sensor, models, chunk_dir, frame):
        if frame.im_id == 1:
            raise OSError("disk full")
        return original(config, camera, sensor, models, chunk_dir, frame)

    monkeypatch.setattr(dataset, "_annotate_and_write", failing)
    with pytest.raises(OSError, match="disk full"):
        dataset.render_chunk(replace(TINY, images=3, images_per_chunk=3), 0, tmp_path / "chunk")
    assert not (tmp_path / "chunk" / DONE_MARKER).exists()


# sha256 of the sorted `dataset_checksums` of two small datasets: a change that should not alter the
# output must not change a byte. MIXED has approach views too. Regenerated in session 4 (issue 11)
# when the images began to go through the camera sensor model instead of the dataset's own colour
# and depth noise: every rgb and depth image and scene_gt_info.json (px_count_valid) changed, the
# realistic images' full masks and cam_K too; scene_gt.json (the poses) did not, and the ideal dataset's
# masks and scene_camera.json are the pre-change bytes (checked file by file against the generator
# before the change).
# The pixels depend on the renderer (Drake's VTK on Mesa's llvmpipe here) and on the installed
# packages: after an upgrade, regenerate them and say so in the commit. Session 7: tiny_ideal
# regenerated. The packages were unpinned then, and a fresh venv of new releases (the code of a
# commit that had passed, 2dce593, run unchanged) gave other ideal bytes and the same realistic ones;
# opencv 5.0/5.1 and numpy 2.2/2.3/2.4 each give the new bytes, the package was not found. Since
# then make install pins every package (constraints.txt).
# Session 15: CI's machines differ in CPU, and the poses' last bits did too: np.linalg.norm of a vector is
# BLAS's ddot, and OpenBLAS picks its kernel at run time (SkylakeX on AVX-512 machines, Haswell or Zen
# elsewhere; OPENBLAS_CORETYPE=Haswell reproduced the other machine's hash here). The pose sampler now
# normalises with math.hypot and transforms with Drake's products; both hashes regenerated (only
# scene_gt.json / scene_camera.json changed, in the last bits), the same under every OPENBLAS_CORETYPE.
# Session 18: on an AMD EPYC without AVX-512 (numpy 2.4.6, the pinned environment) the realistic bytes
# differ and are the same run after run, at this code and at the last commit CI passed (675543b); the
# ideal bytes and the BLAS test agree. The likely cause (not reproduced on an AVX-512 machine here):
# kernels dispatched only where the CPU has AVX512_SKX — numpy's SVML array power / arccos (the colour
# model's gamma, the depth model's incidence angle) or OpenCV's AVX-512 paths — whose last bits differ
# from the generic ones. The realistic bytes are pinned per kind of CPU.
MIXED = DatasetConfig(images=6, seed=7, width=160, height=120, images_per_chunk=3, images_per_setting=3,
                      approach_probability=0.5)
_SVML = __cpu_features__.get("AVX512_SKX", False)
PINNED = {
    "tiny_ideal": ("e82cba12a1cb39cbc00cb92a2efa6fcad60caa0e433b6dfd15a06a987fe1c87f", replace(TINY, sensing="ideal")),
    "mixed": ("5dad63c903a2f6dde3b49fa803d0d58e3c0925ff370f214c7afec7c7a3892b9b" if _SVML  # realistic
              else "985093fdb5ca6428198fabd740b0bc94d9a8436c70f85969612aee892f9d2ad8", MIXED),
}


@pytest.mark.parametrize("name", sorted(PINNED))
def test_output_is_byte_identical_to_the_pinned_hashes(tmp_path, name):
    expected, config = PINNED[name]
    generate_dataset(config, tmp_path / name, workers=1, progress=False)
    checksums = dataset_checksums(tmp_path / name)
    # Per chunk its three JSON files; per image rgb, depth and two masks of each object.
    assert len(checksums) == 3 * len(config.chunk_sizes()) + 6 * config.images
    assert hashlib.sha256(json.dumps(checksums, sort_keys=True).encode()).hexdigest() == expected


def test_the_pinned_bytes_do_not_depend_on_the_blas_kernel(tmp_path):
    """OpenBLAS picks its kernel per CPU at run time (CI's machines differ); the dataset must not go
    through it. Forcing the Haswell kernel (AVX2; where the CPU has AVX-512 the default is SkylakeX)
    in a fresh process gives the pinned bytes."""
    import subprocess
    import sys

    expected, _ = PINNED["tiny_ideal"]
    script = (
        "import hashlib, json, sys\n"
        "from dataclasses import replace\n"
        "from hdlr.experiments.dataset import dataset_checksums, generate_dataset\n"
        "from hdlr.perception.dataset_config import DatasetConfig\n"
        "config = replace(DatasetConfig(images=4, seed=5, width=96, height=64, images_per_chunk=2,\n"
        "                               images_per_setting=2), sensing='ideal')\n"
        "generate_dataset(config, sys.argv[1], workers=1, progress=False)\n"
        "print(hashlib.sha256(json.dumps(dataset_checksums(sys.argv[1]), sort_keys=True).encode()).hexdigest())\n")
    assert replace(TINY, sensing="ideal") == PINNED["tiny_ideal"][1]  # the script's config is the pinned one
    env = {**os.environ, "OPENBLAS_CORETYPE": "Haswell"}
    out = subprocess.run([sys.executable, "-c", script, str(tmp_path / "d")], env=env, capture_output=True,
                         text=True, timeout=300, check=True)
    assert out.stdout.strip().splitlines()[-1] == expected
