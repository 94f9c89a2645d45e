"""Synthetic BOP-format training data rendered with Drake, with domain randomization (`hdlr dataset`).

The scene is the application's (hdlr.diagrams.render_scene): the camera (C, the crane's TCP
frame) with the peg held in front of it by a stand-in of the wrist's tool holder, and the slab
standing upright 0.6-1.5 m away in a room with randomised walls, floor, lights, materials and
distractors. Each chunk (one BOP scene folder, one job of hdlr.experiments.job_pool) is drawn
from its own generator seeded with (seed, chunk index), so any chunk can be rendered again, by
any worker, with the same result.

Appearance and renderer: `DatasetConfig.appearance` picks the family each setting is drawn from
("train", the default; "unseen" for evaluation splits only, docs/appearance.md) and
`DatasetConfig.renderer` the render engine ("vtk", the default, or "gl" on a display hdlr starts
itself where none is set).

Sensing: the scene renders a pinhole image a little wider than the camera's (the lens margin);
each image then goes through the camera sensor model named by `DatasetConfig.sensing` with a fresh
case from its own seed, and is undistorted with that case's calibrated intrinsics, which become its
cam_K unless `label_intrinsics` is "true" (hdlr.perception.dataset_noise). The poses stay the true ones.

Masks: `mask_visib` is the object's pixels in Drake's label image of the full scene, carried
through the same lens and rectification as the colour (nearest); `mask` is the full silhouette,
rasterised from the model at its ground-truth pose through cam_K (united with `mask_visib`);
px_count_all counts the silhouette beyond the image border too, as BOP does.
"""

import hashlib
import os
import shutil
import sys
import tempfile
import time
from collections import deque
from concurrent.futures import ThreadPoolExecutor
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from hdlr.diagrams.render_scene import bare_object_meshes, dataset_camera, make_render_scene, render_camera
from hdlr.diagrams.virtual_display import ensure_display
from hdlr.experiments.job_pool import run_jobs
from hdlr.models.objects import BOP_MODELS_DIR, PEG_OBJ_ID, SLAB_OBJ_ID
from hdlr.perception import bop
from hdlr.perception.dataset_config import DatasetConfig
from hdlr.perception.dataset_noise import DatasetCamera
from hdlr.perception.occluders import sample_occluder_pose
from hdlr.perception.pose_sampling import sample_distractor_pose, sample_poses

DONE_MARKER = "chunk_done.json"
CONFIG_FILE = "dataset_config.json"
# Images waiting for the writer thread at most (bounds memory; the render is the slower stage).
_WRITE_QUEUE = 2


@dataclass
class _Frame:
    """One render (the sensor model not yet applied), its poses and its seed: what `_annotate_and_write` needs."""

    im_id: int
    rgb: np.ndarray  # the render: DatasetCamera.render_size, intrinsics K_render
    depth: np.ndarray  # metres, float32
    label: np.ndarray
    X_WC: object
    X_WO2: object
    X_CO1: object
    seed: np.random.SeedSequence  # the image's own: its sensor case and its frame noise


def _image_sha(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def load_object_models() -> dict:
    """{obj_id: (vertices in mm, faces)} of the peg and the slab."""
    return {obj_id: bop.load_ply(BOP_MODELS_DIR / f"obj_{obj_id:06d}.ply") for obj_id in (PEG_OBJ_ID, SLAB_OBJ_ID)}


def _annotate_and_write(config: DatasetConfig, camera, sensor: DatasetCamera, models, chunk_dir: Path,
                        frame: _Frame):
    """Applies the sensor model, writes one image's files and returns
    (scene_camera entry, scene_gt entries, scene_gt_info entries, rgb sha256).

    Draws only from the frame's own seed, so it runs on the writer thread while the next
    image renders (cv2 and numpy release the GIL for the heavy parts).
    """
    name = f"{frame.im_id:06d}"
    case_generator, frame_generator = (np.random.default_rng(s) for s in frame.seed.spawn(2))
    image = sensor.sense(frame.rgb, frame.depth, frame.label, case_generator, frame_generator)
    # The poses stay true. With the calibrated cam_K (the K a consumer has) the labels carry the
    # calibration residual, as the loop's estimates do; with the true K they fit the pixels.
    K = image.K if config.label_intrinsics == "calibrated" else camera.K()
    rgb_path = chunk_dir / "rgb" / f"{name}.jpg"
    bop.write_rgb(rgb_path, image.rgb)
    depth_valid = bop.write_depth(chunk_dir / "depth" / f"{name}.png", image.depth, config.depth_scale) > 0
    X_CW = frame.X_WC.inverse()
    camera_entry = {
        "cam_K": [float(v) for v in K.reshape(9)],
        "depth_scale": float(config.depth_scale),
        "cam_R_w2c": [float(v) for v in X_CW.rotation().matrix().reshape(9)],
        "cam_t_w2c": [float(v) * 1000.0 for v in X_CW.translation()],
    }
    pad = max(camera.width, camera.height)
    gts, infos = [], []
    for gt_index, (obj_id, X_CO) in enumerate(((PEG_OBJ_ID, frame.X_CO1), (SLAB_OBJ_ID, X_CW @ frame.X_WO2))):
        R, p = X_CO.rotation().matrix(), X_CO.translation()
        gts.append(bop.gt_entry(obj_id, R, p))
        crop, x0, y0 = bop.rasterize_model(*models[obj_id], R, p * 1000.0, K, camera.width, camera.height, pad)
        visib = image.label == obj_id
        info, mask = bop.gt_info_entry(crop, x0, y0, visib, depth_valid)
        infos.append(info)
        mask_name = f"{name}_{gt_index:06d}.png"
        bop.write_mask(chunk_dir / "mask" / mask_name, mask)
        bop.write_mask(chunk_dir / "mask_visib" / mask_name, visib)
    return camera_entry, gts, infos, _image_sha(rgb_path)


def render_chunk(config: DatasetConfig, chunk_index: int, chunk_dir: Path) -> dict:
    """Renders chunk `chunk_index` into `chunk_dir` (a fresh folder) and returns its summary.

    Writes the done marker last. The result depends only on (config, chunk_index).
    """
    start = time.perf_counter()
    camera = dataset_camera(config)
    sensor = DatasetCamera(config.sensor_model_config(), camera.K(), camera.width, camera.height)
    render_camera_config = render_camera(camera, sensor.render_size, sensor.K_render)
    count = config.chunk_sizes()[chunk_index]
    generator = np.random.default_rng([int(config.seed), int(chunk_index)])
    chunk_dir = Path(chunk_dir)
    for sub in ("rgb", "depth", "mask", "mask_visib"):
        (chunk_dir / sub).mkdir(parents=True, exist_ok=True)
    models = load_object_models()
    vertices_m = {obj_id: v / 1000.0 for obj_id, (v, _) in models.items()}
    scene_camera, scene_gt, scene_gt_info, checksums = {}, {}, {}, {}

    def collect(im_id, future):
        key = str(im_id)
        scene_camera[key], scene_gt[key], scene_gt_info[key], checksums[f"{im_id:06d}"] = future.result()

    # Image files and annotations are written on one thread while the next image renders;
    # results are collected in image order and all of them before the JSON files and the marker.
    pending = deque()
    with tempfile.TemporaryDirectory(prefix="hdlr_textures_") as tmp, \
            ThreadPoolExecutor(max_workers=1, thread_name_prefix="hdlr_dataset_writer") as writer:
        texture_dir = Path(tmp)
        obj_paths = bare_object_meshes(texture_dir)
        scene = None
        for im_id in range(count):
            if im_id % config.images_per_setting == 0:
                scene = make_render_scene(config, render_camera_config, generator, texture_dir,
                                          f"c{chunk_index}_i{im_id}", obj_paths)
            X_WC, X_WO2, X_CO1 = sample_poses(config, camera, generator, vertices_m[PEG_OBJ_ID],
                                              vertices_m[SLAB_OBJ_ID])
            X_WD = [sample_distractor_pose(generator, X_WC, X_WO2) for _ in scene.distractor_bodies]
            X_O2C = X_WO2.inverse() @ X_WC
            X_WG = [X_WO2 @ sample_occluder_pose(spec, generator, X_O2C, X_CO1, vertices_m[PEG_OBJ_ID])
                    for spec in scene.appearance.occluders]  # none in the training family
            rgb, depth, label = scene.render(X_WC, X_WO2, X_CO1, X_WD, X_WG)
            # Sensor model, files and annotations on the writer thread. The sensor draws from the
            # image's own child stream of the chunk's seed (not from `generator`), so the result
            # does not depend on the threads' timing, and the poses and scenes do not depend on
            # the sensing. (Not default_rng([seed, chunk, im_id]): SeedSequence ignores trailing
            # zeros, image 0 would repeat the chunk's stream.)
            seed = np.random.SeedSequence([int(config.seed), int(chunk_index)], spawn_key=(im_id,))
            frame = _Frame(im_id, rgb, depth, label, X_WC, X_WO2, X_CO1, seed)
            pending.append((im_id, writer.submit(_annotate_and_write, config, camera, sensor, models, chunk_dir,
                                                 frame)))
            while len(pending) > _WRITE_QUEUE:
                collect(*pending.popleft())
        while pending:
            collect(*pending.popleft())
    bop.write_json(chunk_dir / "scene_camera.json", scene_camera)
    bop.write_json(chunk_dir / "scene_gt.json", scene_gt)
    bop.write_json(chunk_dir / "scene_gt_info.json", scene_gt_info)
    summary = {"chunk": chunk_index, "images": count, "seconds": time.perf_counter() - start, "rgb_sha256": checksums}
    bop.write_json(chunk_dir / DONE_MARKER, summary)  # last: marks the chunk finished
    return summary


# ---------------------------------------------------------------- the whole dataset


@dataclass
class DatasetReport:
    out_dir: Path
    chunks_total: int
    chunks_kept: list[int]
    chunks_rendered: list[int]
    chunks_retried: list[int]
    chunks_failed: dict  # chunk -> last error
    seconds: float


def _chunk_dir(out_dir: Path, chunk_index: int) -> Path:
    return out_dir / "train_pbr" / f"{chunk_index:06d}"


def render_chunk_in_place(config: DatasetConfig, chunk_index: int, out_dir: str) -> dict:
    """One job of the pool: renders into a partial folder, then renames it into place."""
    final = _chunk_dir(Path(out_dir), chunk_index)
    partial = final.with_name(f".{final.name}.partial")
    shutil.rmtree(partial, ignore_errors=True)
    summary = render_chunk(config, chunk_index, partial)
    shutil.rmtree(final, ignore_errors=True)
    partial.rename(final)
    return summary


def dataset_record(config: DatasetConfig) -> dict:
    """What dataset_config.json holds: the config, with `sensor_model` the whole sensor model used (the
    preset's when the config names only `sensing`), so a split says how its images were sensed."""
    return {**asdict(config), "sensor_model": asdict(config.sensor_model_config())}


def _prepare_out_dir(config: DatasetConfig, out_dir: Path, resume: bool, overwrite: bool) -> list[int]:
    """Checks / clears the output folder; returns the chunks already finished (kept)."""
    if resume and overwrite:
        raise ValueError("choose either resume or overwrite, not both")
    config_path = out_dir / CONFIG_FILE
    if out_dir.exists() and not out_dir.is_dir():
        raise ValueError(f"output path {out_dir} exists and is not a folder")
    non_empty = out_dir.is_dir() and any(out_dir.iterdir())
    if non_empty and not (resume or overwrite):
        raise ValueError(f"output folder {out_dir} is not empty; pass --resume or --overwrite")
    if non_empty and not config_path.exists():
        raise ValueError(f"{out_dir} is not empty and holds no {CONFIG_FILE}; refusing to resume into or delete it")
    kept = []
    if non_empty and overwrite:
        shutil.rmtree(out_dir)
    elif non_empty and resume:
        previous, record = bop.read_json(config_path), dataset_record(config)
        if previous != record:
            changed = sorted(k for k in set(previous) | set(record) if previous.get(k) != record.get(k))
            raise ValueError(f"cannot resume {out_dir}: settings differ from the first run ({', '.join(changed)})")
        split = out_dir / "train_pbr"
        if split.is_dir():
            for path in split.iterdir():
                if path.name.endswith(".partial"):
                    shutil.rmtree(path)  # an interrupted chunk: rendered again
                elif path.is_dir() and path.name.isdigit():
                    if (path / DONE_MARKER).is_file() and int(path.name) < len(config.chunk_sizes()):
                        kept.append(int(path.name))
                    else:
                        shutil.rmtree(path)
    out_dir.mkdir(parents=True, exist_ok=True)
    (out_dir / "train_pbr").mkdir(exist_ok=True)
    bop.write_json(config_path, dataset_record(config))
    camera = dataset_camera(config)
    camera_entry = bop.camera_json(camera.K(), camera.width, camera.height, config.depth_scale)
    bop.write_json(out_dir / "camera.json", camera_entry)
    models = out_dir / "models"
    models.mkdir(exist_ok=True)
    for src in sorted(BOP_MODELS_DIR.iterdir()):
        shutil.copyfile(src, models / src.name)
    return sorted(kept)


def generate_dataset(
    config: DatasetConfig,
    out_dir,
    workers: int | None = None,
    ray_address: str | None = None,
    resume: bool = False,
    overwrite: bool = False,
    retries: int = 1,
    progress: bool = True,
) -> DatasetReport:
    """Renders the dataset chunk by chunk: in local processes, or as Ray tasks given ray_address
    (an existing cluster; out_dir must then be storage every Ray node can write).

    Finished chunks found in out_dir are kept with resume=True. A chunk that raises, or whose
    worker dies, is tried `retries` more times; chunks that still fail are reported in the
    returned DatasetReport (and the caller decides; the CLI exits non-zero).
    """
    from tqdm import tqdm

    config.validate()
    if retries < 0:
        raise ValueError(f"retries must be >= 0, got {retries}")
    if config.renderer == "gl" and ray_address is None:
        ensure_display()  # before the workers start: they render on this process's display
    camera = dataset_camera(config)
    # Pre-flight: constraints that admit no pose are an error now, not a failed chunk later.
    vertices_m = {obj_id: v / 1000.0 for obj_id, (v, _) in load_object_models().items()}
    sample_poses(config, camera, np.random.default_rng(config.seed), vertices_m[PEG_OBJ_ID], vertices_m[SLAB_OBJ_ID])
    start = time.perf_counter()
    out_dir = Path(out_dir)
    kept = _prepare_out_dir(config, out_dir, resume, overwrite)
    sizes = config.chunk_sizes()
    jobs = {chunk: (config, chunk, str(out_dir)) for chunk in range(len(sizes)) if chunk not in kept}
    rendered, retried, failed = [], [], {}
    bar = tqdm(total=config.images, initial=sum(sizes[i] for i in kept), unit="img", desc="dataset",
               disable=not progress, file=sys.stderr)

    def on_retry(chunk, error, attempt):
        print(f"dataset: chunk {chunk} failed ({error}); retrying", file=sys.stderr)

    workers = workers or min(os.cpu_count() or 1, 4)
    for result in run_jobs(render_chunk_in_place, jobs, workers=workers, ray_address=ray_address,
                           attempts=retries + 1, on_retry=on_retry):
        if result.attempts > 1:
            retried.append(result.key)
        if result.ok:
            rendered.append(result.key)
            bar.update(sizes[result.key])
        else:
            failed[result.key] = result.error
            print(f"dataset: chunk {result.key} failed after {result.attempts} tries: {result.error}", file=sys.stderr)
    bar.close()
    return DatasetReport(out_dir, len(sizes), kept, sorted(rendered), sorted(retried), failed,
                         time.perf_counter() - start)


def dataset_checksums(out_dir) -> dict:
    """sha256 of scene_gt.json and of every rgb / depth / mask image, per chunk (for reproducibility)."""
    out_dir = Path(out_dir)
    result = {}
    for scene_dir in bop.scene_dirs(out_dir):
        for path in sorted(scene_dir.rglob("*")):
            if path.is_file() and path.name != DONE_MARKER and path.suffix in (".json", ".png", ".jpg"):
                result[str(path.relative_to(out_dir))] = _image_sha(path)
    return result
