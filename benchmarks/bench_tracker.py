"""Accuracy and rate of the contour pose tracker (hdlr.perception.pose_tracker) on rendered sequences.

`--scene vtk` (the default; writes benchmarks/results/bench_tracker.json): the issue's sequence. The
closed loop's renderer (Drake's RenderEngineVtk, the dataset's room with a training-family
appearance: lights, textures, distractors, the tool holder) at 1280x720, 30 Hz, with the camera
moving as the loop moves it: the calibration path (quintic 50 mm along the camera's x in 2 s, then
200 mm along its y in 4 s, the default `CalibrationPathConfig`), 0.5 s at rest, then an approach
(quintic 120 / -60 / 150 mm in the camera frame in 5 s, towards the slab). The held peg sways
1.5 mm / 0.3 deg at 1 Hz in the camera frame (the boom's bending). The start (camera, slab, peg) is
the dataset's pose sampler's first look view from `--seed` whose slab stays in the image along the
whole motion. Each frame goes through the camera sensor model (`--sensing`; one sensor case for the
whole sequence: lens, calibration residual, exposure, bias; per frame noise and motion blur from
the camera's velocity), undistorted with the calibrated intrinsics, which the tracker uses.
`--scene flat` (writes bench_tracker_flat.json): the earlier stand-in, a sideways sweep before the
slab on flat-shaded ray casts of the BOP meshes (tests/flat_render.py): the eye-in-hand camera
sweeps at 60 mm/s (2 mm and 0.05 deg of yaw per frame), the peg sways as above.
Both objects start 9 mm / 1.4 deg off. Rate: tracking both objects per frame (not the render or the
sensor model), one thread. Run:
    .venv/bin/python benchmarks/bench_tracker.py [--scene vtk|flat] [--sensing realistic|ideal]
"""

import os

os.environ.setdefault("OMP_NUM_THREADS", "1")  # one core: set before numpy / OpenCV load
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import argparse  # noqa: E402
import json  # noqa: E402
import math  # noqa: E402
import pathlib  # noqa: E402
import platform  # noqa: E402
import subprocess  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402

import cv2  # noqa: E402
import numpy as np  # noqa: E402

ROOT = pathlib.Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "tests"))

from flat_render import H, K, W, render, rotation, sweep  # noqa: E402

from hdlr.kinematics import rotation_angle  # noqa: E402
from hdlr.perception.pose_tracker import ContourTracker, PoseTrackerConfig, track_objects  # noqa: E402

FPS = 30.0
R_SLAB, T_SLAB = rotation([0.1, -0.15, 0.02]), np.array([-60.0, 30.0, 900.0])
R_PEG, T_PEG = rotation([0.22, -0.16, 1.72]), np.array([10.0, 60.0, 460.0])
WRONG = rotation([0.02, 0.01, -0.015]), np.array([3.0, -2.0, 8.0])  # 1.4 deg, 9 mm
VELOCITY_MM = np.array([2.0, 0.3, 0.0])  # per frame
YAW_DEG = 0.05  # per frame


def sequence(frames: int):
    poses = sweep(frames, [0, 0, 0], VELOCITY_MM, R_SLAB, T_SLAB, R_PEG, T_PEG, yaw_deg_per_frame=YAW_DEG)
    for k, p in enumerate(poses):
        phase = 2 * math.pi * k / FPS  # 1 Hz sway of the held peg
        p[1] = (rotation([math.radians(0.3) * math.sin(phase), 0.0, 0.0]) @ R_PEG,
                T_PEG + [1.5 * math.sin(phase), 0.0, 0.0])
    return poses


def camera_images(poses, sensing: str, seed: int):
    """(images, K the tracker uses)."""
    if sensing == "ideal":
        return [render(p)[0] for p in poses], K
    from hdlr.perception.sensor_lens import remap_undistorted, undistortion_maps
    from hdlr.perception.sensor_model import SensorModel, sensor_preset

    model = SensorModel(sensor_preset(sensing), K, W, H, np.random.default_rng(seed))
    K_used, distortion = model.case.K_calibrated, model.case.distortion_calibrated
    maps = undistortion_maps(K_used, distortion, W, H)
    # The camera's velocity in W, expressed in C (nearly W here): the sweep and the yaw rate about y.
    V_WC_C = np.array([0.0, math.radians(YAW_DEG) * FPS, 0.0, *(VELOCITY_MM * FPS / 1000.0)])
    images = []
    for k, p in enumerate(poses):
        rgb, _, depth_mm = render(p)
        color, _ = model.apply(rgb, depth_mm / 1000.0, generator=np.random.default_rng([seed, k]), V_WC_C=V_WC_C)
        images.append(remap_undistorted(color, maps))
    return images, K_used


def calibrated_reference(R, t_mm, vertices_mm, K_true, distortion_true, K_calibrated, distortion_calibrated):
    """The pose (R, t mm) a perfect estimator in the *calibrated* camera reports for the true pose (R,
    t_mm): the model's vertices imaged by the true lens, their pixels undistorted with the calibrated
    intrinsics (as the consumers undistort the image), and the pose fitted to them (PnP from the
    truth). Its offset from the truth is what the calibration residual alone costs; the tracker's
    error against it is the tracker's own. Evaluation only (it reads the truth)."""
    from hdlr.perception.sensor_lens import distort_pixels, undistort_pixels

    X = vertices_mm @ R.T + t_mm
    pinhole = (X @ K_true.T)[:, :2] / X[:, 2:3]
    seen = undistort_pixels(distort_pixels(pinhole, K_true, distortion_true), K_calibrated,
                            distortion_calibrated, K_calibrated)
    rvec, tvec = cv2.Rodrigues(R)[0], t_mm.reshape(3, 1).astype(np.float64)
    ok, rvec, tvec = cv2.solvePnP(vertices_mm.astype(np.float64), seen.astype(np.float64), K_calibrated, None,
                                  rvec, tvec, useExtrinsicGuess=True, flags=cv2.SOLVEPNP_ITERATIVE)
    return cv2.Rodrigues(rvec)[0], tvec.reshape(3)


PATH_MM = ((np.array([50.0, 0.0, 0.0]), 2.0), (np.array([0.0, 200.0, 0.0]), 4.0), (np.zeros(3), 0.5),
           (np.array([120.0, -60.0, 150.0]), 5.0))  # camera-frame displacement, duration (s)


def camera_path(frames_per_s: float = FPS):
    """(offsets (N, 3) mm, velocities (N, 3) mm/s) of the camera in its start frame, per frame."""
    from hdlr.trajectories import quintic_time_scaling

    offsets, start = [], np.zeros(3)
    for displacement, duration in PATH_MM:
        for k in range(int(round(duration * frames_per_s))):
            offsets.append(start + displacement * float(quintic_time_scaling(k / (duration * frames_per_s))))
        start = start + displacement
    offsets.append(start)
    offsets = np.array(offsets)
    return offsets, np.gradient(offsets, 1.0 / frames_per_s, axis=0)


def vtk_sequence(sensing: str, seed: int):
    """(poses, images, K the tracker uses, scene note) of the VTK sequence: poses[k][i] = (R, t mm) of
    object i in the true camera at frame k."""
    import tempfile
    from dataclasses import replace

    from pydrake.math import RigidTransform, RotationMatrix

    from hdlr.diagrams.render_scene import bare_object_meshes, dataset_camera, make_render_scene, render_camera
    from hdlr.experiments.dataset import load_object_models
    from hdlr.models.objects import PEG_OBJ_ID, SLAB_OBJ_ID
    from hdlr.perception.dataset_config import DatasetConfig
    from hdlr.perception.pose_sampling import sample_distractor_pose, sample_poses
    from hdlr.perception.sensor_lens import remap_undistorted, render_margin_px, undistortion_maps
    from hdlr.perception.sensor_model import SensorModel, sensor_preset

    config = replace(DatasetConfig(), seed=seed, sensing=sensing, approach_probability=0.0)
    camera = dataset_camera(config)
    K_true = camera.K()
    sensor_config = sensor_preset(sensing)
    margin = render_margin_px(K_true, sensor_config.lens.distortion(), camera.width, camera.height)
    model = SensorModel(sensor_config, K_true, camera.width, camera.height, np.random.default_rng([seed, 1]), margin)
    K_used, distortion = model.case.K_calibrated, model.case.distortion_calibrated
    maps = undistortion_maps(K_used, distortion, camera.width, camera.height)
    vertices = {i: v / 1000.0 for i, (v, _) in load_object_models().items()}
    offsets, velocities = camera_path()
    generator = np.random.default_rng([seed, 0])
    for _ in range(200):  # the first look view whose slab stays in the image along the whole path
        X_WC0, X_WO2, X_CO1 = sample_poses(config, camera, generator, vertices[PEG_OBJ_ID], vertices[SLAB_OBJ_ID])
        X_C0O2 = X_WC0.inverse() @ X_WO2
        centre = X_C0O2.translation()[None, :] - offsets / 1000.0  # slab centre in the moving camera
        uv = (centre @ K_true.T)[:, :2] / centre[:, 2:3]
        inside = (uv[:, 0] > 80) & (uv[:, 0] < camera.width - 80) & (uv[:, 1] > 80) & (uv[:, 1] < camera.height - 80)
        if np.all(inside) and np.all(centre[:, 2] > 0.5):
            break
    else:
        raise RuntimeError("no start keeps the slab in view along the path")
    with tempfile.TemporaryDirectory(prefix="hdlr_bench_tracker_") as tmp:
        folder = pathlib.Path(tmp)
        scene = make_render_scene(config, render_camera(camera, model.render_size, model.K_render), generator,
                                  folder, "bench", bare_object_meshes(folder))
        X_WD = [sample_distractor_pose(generator, X_WC0, X_WO2) for _ in scene.distractor_bodies]
        poses, images, references = [], [], []
        for k, (offset, velocity) in enumerate(zip(offsets, velocities)):
            X_WC = X_WC0 @ RigidTransform(offset / 1000.0)
            phase = 2 * math.pi * k / FPS  # 1 Hz sway of the held peg
            sway = RotationMatrix.MakeXRotation(math.radians(0.3) * math.sin(phase))
            X_CO1k = RigidTransform(X_CO1.rotation() @ sway, X_CO1.translation() + [1.5e-3 * math.sin(phase), 0.0, 0.0])
            rgb, depth, _ = scene.render(X_WC, X_WO2, X_CO1k, X_WD)
            V_WC_C = np.array([0.0, 0.0, 0.0, *(velocity / 1000.0)])
            color, _ = model.apply(rgb, depth, generator=np.random.default_rng([seed, 2, k]), V_WC_C=V_WC_C)
            images.append(remap_undistorted(color, maps))
            X_CO2 = X_WC.inverse() @ X_WO2
            poses.append({i: (X.rotation().matrix(), 1000.0 * X.translation()) for i, X in ((1, X_CO1k), (2, X_CO2))})
            references.append({i: calibrated_reference(R, t, 1000.0 * vertices[i], K_true, model.distortion, K_used,
                                                       distortion) for i, (R, t) in poses[-1].items()})
    note = (f"slab at {1000 * X_C0O2.translation()[2]:.0f} mm, peg at {1000 * X_CO1.translation()[2]:.0f} mm "
            "from the camera at the start")
    return poses, images, K_used, note, references


def cached_vtk_sequence(sensing: str, seed: int, cache: str | None):
    """vtk_sequence, through the pickle `cache` when given (read if it exists, else written)."""
    import pickle

    if cache is None:
        return vtk_sequence(sensing, seed)
    path = pathlib.Path(cache)
    if path.exists():
        with path.open("rb") as f:
            stored = pickle.load(f)
        if (stored["sensing"], stored["seed"]) != (sensing, seed):
            raise SystemExit(f"{path} holds --sensing {stored['sensing']} --seed {stored['seed']}, "
                             f"not {sensing} {seed}")
        return stored["sequence"]
    sequence = vtk_sequence(sensing, seed)
    with path.open("wb") as f:
        pickle.dump({"sensing": sensing, "seed": seed, "sequence": sequence}, f, protocol=pickle.HIGHEST_PROTOCOL)
    return sequence


def errors(obj_id, R, t, truth):
    R_true, t_true = truth
    if obj_id == 1:  # symmetric about its axis: the axes' angle
        angle = math.degrees(math.acos(float(np.clip(R[:, 2] @ R_true[:, 2], -1, 1))))
    else:
        angle = math.degrees(rotation_angle(R_true, R))
    return float(np.linalg.norm(t - t_true)), angle


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scene", default="vtk", choices=["vtk", "flat"])
    parser.add_argument("--frames", type=int, default=90, help="frames of the flat sweep (vtk: the path's)")
    parser.add_argument("--sensing", default="realistic", choices=["ideal", "realistic"])
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--settle-frames", type=int, default=5, help="frames left out of the medians")
    parser.add_argument("--out", default=None, help="default: benchmarks/results/bench_tracker[_flat].json")
    parser.add_argument("--frames-cache", default=None,
                        help="vtk: a pickle of the rendered sequence, written if missing and read if present "
                             "(to time the tracker again without rendering; it must come from the same "
                             "--sensing and --seed, which it records and checks)")
    args = parser.parse_args()
    if args.out is None:
        args.out = str(ROOT / "benchmarks/results" / ("bench_tracker.json" if args.scene == "vtk"
                                                       else "bench_tracker_flat.json"))
    cv2.setNumThreads(1)
    started = time.perf_counter()
    if args.scene == "vtk":
        poses, images, K_used, start_note, references = cached_vtk_sequence(args.sensing, args.seed, args.frames_cache)
        args.frames = len(images)
        renderer = "Drake RenderEngineVtk, the dataset's room and a training-family appearance"
        motion = ("calibration path (50 mm in x in 2 s, 200 mm in y in 4 s, quintic), 0.5 s rest, approach "
                  f"(120 / -60 / 150 mm in 5 s, quintic), camera frame; {start_note}; peg swaying 1.5 mm / 0.3 deg "
                  "at 1 Hz")
    else:
        poses = sequence(args.frames)
        images, K_used = camera_images(poses, args.sensing, args.seed)
        references = None
        renderer = "flat-shaded ray cast of the BOP meshes (tests/flat_render.py)"
        motion = ("camera sweep 60 mm/s lateral, 9 mm/s vertical, 1.5 deg/s yaw before the slab at 0.9 m; "
                  "peg held at 0.46 m, swaying 1.5 mm / 0.3 deg at 1 Hz")
    render_s = time.perf_counter() - started
    config = PoseTrackerConfig()
    trackers = {i: ContourTracker(i, config) for i in (1, 2)}
    tracks = {i: trackers[i].reinitialize(trackers[i].initial(), WRONG[0] @ poses[0][i][0],
                                          poses[0][i][1] + WRONG[1]) for i in (1, 2)}
    per_frame, rows = [], []
    load_before = list(os.getloadavg())
    for k, image in enumerate(images):
        t0 = time.perf_counter()
        tracks = track_objects(trackers, tracks, image, K_used)
        per_frame.append(time.perf_counter() - t0)
        row = {"frame": k, "time_ms": round(1000 * per_frame[-1], 2)}
        for i, name in ((1, "peg"), (2, "slab")):
            e_mm, e_deg = errors(i, tracks[i].R_published, tracks[i].t_published_mm, poses[k][i])
            row[name] = {"error_mm": round(e_mm, 3), "error_deg": round(e_deg, 3), "status": tracks[i].status,
                         "confidence": round(tracks[i].confidence, 3)}
            if references is not None:  # against the calibrated camera's view of the truth, and its offset
                r_mm, r_deg = errors(i, tracks[i].R_published, tracks[i].t_published_mm, references[k][i])
                o_mm, o_deg = errors(i, *references[k][i], poses[k][i])
                row[name].update(reference_error_mm=round(r_mm, 3), reference_error_deg=round(r_deg, 3),
                                 reference_offset_mm=round(o_mm, 3), reference_offset_deg=round(o_deg, 3))
        rows.append(row)
    settled = rows[args.settle_frames:]
    per_object = {}
    for name in ("peg", "slab"):
        e = np.array([[r[name]["error_mm"], r[name]["error_deg"]] for r in settled])
        per_object[name] = {"median_error_mm": float(np.median(e[:, 0])), "median_error_deg": float(np.median(e[:, 1])),
                            "max_error_mm": float(e[:, 0].max()), "max_error_deg": float(e[:, 1].max()),
                            "frames_tracking": sum(r[name]["status"] == "tracking" for r in rows)}
        if references is not None:
            f = np.array([[r[name][key] for key in ("reference_error_mm", "reference_error_deg",
                                                    "reference_offset_mm", "reference_offset_deg")] for r in settled])
            per_object[name].update(median_reference_error_mm=float(np.median(f[:, 0])),
                                    median_reference_error_deg=float(np.median(f[:, 1])),
                                    median_reference_offset_mm=float(np.median(f[:, 2])),
                                    median_reference_offset_deg=float(np.median(f[:, 3])))
    both = np.array([[r[n]["error_mm"], r[n]["error_deg"]] for r in settled for n in ("peg", "slab")])
    commit = subprocess.run(["git", "rev-parse", "--short", "HEAD"], cwd=ROOT, capture_output=True,
                            text=True).stdout.strip()
    result = {
        "rate_hz": 1.0 / float(np.median(per_frame)),
        "median_error_mm": float(np.median(both[:, 0])),
        "median_error_deg": float(np.median(both[:, 1])),
        "objects": per_object,
        "calibrated_reference": None if references is None else {
            **{f"median_{what}_{unit}": float(np.median([r[n][f"reference_{what}_{unit}"] for r in settled
                                                         for n in ("peg", "slab")]))
               for what in ("error", "offset") for unit in ("mm", "deg")},
            "note": "the tracker against the pose a perfect estimator reports in the calibrated camera (the true "
                    "lens's pixels undistorted with the calibrated intrinsics, PnP); offset: that pose against the "
                    "truth, what the calibration residual alone costs. Evaluation only."},
        "rate_note": "both objects per frame, one thread, median frame time (tracking only: not the render or "
                     "the sensor model); other load on the machine lowers it: see the load averages",
        "load_average_before_tracking": load_before, "load_average_after": list(os.getloadavg()),
        "frame_time_ms": {"median": 1000 * float(np.median(per_frame)),
                          "p90": 1000 * float(np.percentile(per_frame, 90)), "max": 1000 * float(np.max(per_frame))},
        "resolution": f"{images[0].shape[1]}x{images[0].shape[0]} stream, ROI around the predicted silhouette "
                      f"at scale {config.scale}",
        "sensing": args.sensing,
        "scene": args.scene, "renderer": renderer, "seed": args.seed,
        "frames": args.frames, "settle_frames": args.settle_frames, "fps": FPS,
        "motion": motion,
        "start_error": "9 mm, 1.4 deg on both objects",
        "render_s": render_s,
        "commit": commit, "machine": platform.node(), "per_frame": rows,
    }
    out = pathlib.Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(result, indent=1))
    print(f"tracker ({args.scene}, {args.sensing}, {args.frames} frames): {result['rate_hz']:.1f} Hz "
          "(both objects, one thread), "
          f"median error {result['median_error_mm']:.3f} mm / {result['median_error_deg']:.3f} deg")
    for name, o in per_object.items():
        print(f"  {name}: median {o['median_error_mm']:.3f} mm / {o['median_error_deg']:.3f} deg, max "
              f"{o['max_error_mm']:.3f} mm / {o['max_error_deg']:.3f} deg, "
              f"tracking {o['frames_tracking']}/{args.frames}")
    if result["calibrated_reference"] is not None:
        ref = result["calibrated_reference"]
        print(f"  against the calibrated camera's view of the truth: median {ref['median_error_mm']:.3f} mm / "
              f"{ref['median_error_deg']:.3f} deg (that view {ref['median_offset_mm']:.3f} mm from the truth)")
    print(f"wrote {out}")


if __name__ == "__main__":
    main()
