"""BOP writers and loader round-trip; broken files are named in the error; the fast rasterizer and
depth encoder equal their slow references here."""

import json

import numpy as np
import pytest

from hdlr.perception import bop


def _write_scene(scene_dir, depth_m, R, p):
    for sub in ("rgb", "depth", "mask", "mask_visib"):
        (scene_dir / sub).mkdir(parents=True)
    K = np.array([[100.0, 0, 31.5], [0, 100.0, 23.5], [0, 0, 1]])
    rgb = np.zeros((48, 64, 3), np.uint8)
    rgb[..., 0] = 200
    bop.write_rgb(scene_dir / "rgb" / "000000.jpg", rgb)
    stored = bop.write_depth(scene_dir / "depth" / "000000.png", depth_m, 0.1)
    mask = np.zeros((48, 64), bool)
    mask[10:20, 5:30] = True
    bop.write_mask(scene_dir / "mask" / "000000_000000.png", mask)
    bop.write_mask(scene_dir / "mask_visib" / "000000_000000.png", mask)
    bop.write_json(scene_dir / "scene_camera.json", {"0": {"cam_K": K.reshape(9).tolist(), "depth_scale": 0.1}})
    bop.write_json(scene_dir / "scene_gt.json", {"0": [bop.gt_entry(1, R, p)]})
    bop.write_json(scene_dir / "scene_gt_info.json", {"0": [{"bbox_visib": bop.mask_bbox(mask), "visib_fract": 1.0}]})
    return K, stored, mask


def test_scene_round_trip(tmp_path):
    scene_dir = tmp_path / "train_pbr" / "000003"
    depth = np.full((48, 64), 1.2345, np.float32)
    depth[0, 0], depth[0, 1], depth[0, 2] = np.inf, 0.0, 9.0  # invalid, invalid, beyond uint16 at 0.1 mm
    R = np.array([[0, -1, 0], [1, 0, 0], [0, 0, 1.0]])
    K, stored, mask = _write_scene(scene_dir, depth, R, [0.1, -0.2, 0.9])
    samples = list(bop.iter_samples(tmp_path))
    assert len(samples) == 1
    s = samples[0]
    assert (s.scene_id, s.im_id, s.obj_ids) == (3, 0, [1])
    np.testing.assert_allclose(s.K, K)
    np.testing.assert_allclose(s.R_m2c[0], R)
    np.testing.assert_allclose(s.t_m2c_mm[0], [100.0, -200.0, 900.0])
    assert s.depth_mm[5, 5] == pytest.approx(1234.5)
    assert s.depth_mm[0, 0] == 0 and s.depth_mm[0, 1] == 0 and s.depth_mm[0, 2] == 0
    np.testing.assert_array_equal(s.masks[0], mask)
    np.testing.assert_array_equal(s.masks_visib[0], mask)
    assert s.gt_info[0]["bbox_visib"] == [5, 10, 25, 10]
    assert abs(int(s.rgb[20, 20, 0]) - 200) < 4 and s.rgb[20, 20, 2] < 4  # RGB order kept


def test_missing_and_corrupt_files_are_named(tmp_path):
    scene_dir = tmp_path / "train_pbr" / "000000"
    _write_scene(scene_dir, np.ones((48, 64)), np.eye(3), [0, 0, 1])
    (scene_dir / "scene_gt.json").write_text("{ not json")
    with pytest.raises(bop.BopFormatError, match="scene_gt.json"):
        bop.load_scene(scene_dir)
    (scene_dir / "scene_gt.json").write_text(json.dumps({"0": [bop.gt_entry(1, np.eye(3), [0, 0, 1])]}))
    (scene_dir / "depth" / "000000.png").write_bytes(b"garbage")
    with pytest.raises(bop.BopFormatError, match="depth/000000.png"):
        bop.load_scene(scene_dir).sample(0)
    (scene_dir / "mask_visib" / "000000_000000.png").unlink()
    with pytest.raises(bop.BopFormatError, match="missing"):
        bop.load_scene(tmp_path / "train_pbr" / "000009")
    with pytest.raises(bop.BopFormatError, match="models_info.json"):
        bop.load_models_info(tmp_path)


def _tetrahedron():
    v = np.array([[0, 0, 0], [10, 0, 0], [0, 10, 0], [0, 0, 10]], float)
    f = np.array([[0, 2, 1], [0, 1, 3], [0, 3, 2], [1, 2, 3]])
    return v, f


def test_ply_ascii_and_binary(tmp_path):
    v, f = _tetrahedron()
    header = ["ply", None, f"element vertex {len(v)}", "property float x", "property float y", "property float z",
              "property uchar red", f"element face {len(f)}", "property list uchar int vertex_indices", "end_header"]
    ascii_path = tmp_path / "a.ply"
    header[1] = "format ascii 1.0"
    rows = [f"{a} {b} {c} 255" for a, b, c in v] + [f"3 {a} {b} {c}" for a, b, c in f]
    ascii_path.write_text("\n".join(header + rows) + "\n")
    binary_path = tmp_path / "b.ply"
    header[1] = "format binary_little_endian 1.0"
    vertex = np.zeros(len(v), dtype=[("x", "<f4"), ("y", "<f4"), ("z", "<f4"), ("red", "u1")])
    vertex["x"], vertex["y"], vertex["z"] = v.T
    face = np.zeros(len(f), dtype=[("n", "u1"), ("i", "<i4", 3)])
    face["n"], face["i"] = 3, f
    binary_path.write_bytes(("\n".join(header) + "\n").encode() + vertex.tobytes() + face.tobytes())
    for path in (ascii_path, binary_path):
        vertices, faces = bop.load_ply(path)
        np.testing.assert_allclose(vertices, v)
        np.testing.assert_array_equal(faces, f)
    binary_path.write_bytes(binary_path.read_bytes()[:-10])
    with pytest.raises(bop.BopFormatError, match="b.ply"):
        bop.load_ply(binary_path)


def test_rasterised_square_matches_its_pixels():
    # A 40 x 20 mm rectangle 1 m ahead, f = 100 px: 4 x 2 px whose edges lie on pixel borders.
    v = np.array([[-20, -10, 0], [20, -10, 0], [20, 10, 0], [-20, 10, 0]], float)
    f = np.array([[0, 2, 1], [0, 3, 2]])  # facing the camera (-z)
    K = np.array([[100.0, 0, 10.5], [0, 100.0, 10.5], [0, 0, 1]])
    mask = bop.project_model_mask(v, f, np.eye(3), [0.0, 0.0, 1000.0], K, 21, 21)
    ys, xs = np.nonzero(mask)
    assert mask.sum() == 8 and (xs.min(), xs.max(), ys.min(), ys.max()) == (9, 12, 10, 11)
    # Seen from behind it is culled (back faces are not part of a closed silhouette).
    assert bop.project_model_mask(v, f[:, ::-1], np.eye(3), [0, 0, 1000.0], K, 21, 21).sum() == 0
    crop, x0, y0 = bop.rasterize_model(v, f, np.eye(3), [400.0, 0, 1000.0], K, 21, 21, pad=40)
    assert crop.sum() == 8 and bop.crop_bbox(crop, x0, y0) == [49, 10, 4, 2]


def _reference_rasterize(vertices_mm, faces, R_m2c, t_m2c_mm, K, width, height, pad=0, supersample=4):
    """The slow reference of bop.rasterize_model: sub-pixels filled with 1, a numpy block sum."""
    import cv2

    p_C = np.asarray(vertices_mm, dtype=np.float64) @ np.asarray(R_m2c).T + np.asarray(t_m2c_mm).reshape(1, 3)
    uv = (p_C @ np.asarray(K, dtype=np.float64).T)[:, :2] / p_C[:, 2:3]
    x0 = int(np.clip(np.floor(uv[:, 0].min()), -pad, width + pad))
    x1 = int(np.clip(np.ceil(uv[:, 0].max()) + 1, -pad, width + pad))
    y0 = int(np.clip(np.floor(uv[:, 1].min()), -pad, height + pad))
    y1 = int(np.clip(np.ceil(uv[:, 1].max()) + 1, -pad, height + pad))
    if x1 <= x0 or y1 <= y0:
        return np.zeros((0, 0), dtype=bool), 0, 0
    s = int(supersample)
    tri = ((uv - [x0, y0] + 0.5) * s - 0.5)[np.asarray(faces)]
    edge1, edge2 = tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]
    front = edge1[:, 0] * edge2[:, 1] - edge1[:, 1] * edge2[:, 0] < 0
    fixed = np.round(np.clip(tri[front], -1e6, 1e6) * 16).astype(np.int32)
    canvas = np.zeros(((y1 - y0) * s, (x1 - x0) * s), dtype=np.uint8)
    for triangle in fixed:
        cv2.fillConvexPoly(canvas, triangle, 1, lineType=cv2.LINE_8, shift=4)
    coverage = canvas.reshape(y1 - y0, s, x1 - x0, s).sum(axis=(1, 3), dtype=np.int32)
    return coverage * 2 >= s * s, x0, y0


def _reference_encode_depth(depth_m, depth_scale):
    """The plain formulation of bop.encode_depth."""
    depth = np.asarray(depth_m, dtype=np.float64)
    value = np.where(np.isfinite(depth) & (depth > 0), np.round(depth * 1000.0 / depth_scale), 0.0)
    value[value > np.iinfo(np.uint16).max] = 0
    return value.astype(np.uint16)


def test_fast_rasterizer_and_depth_encoder_equal_their_references():
    from pydrake.math import RollPitchYaw

    from hdlr.models.objects import BOP_MODELS_DIR

    K = np.array([[384.0, 0, 319.5], [0, 384.0, 239.5], [0, 0, 1]])
    generator = np.random.default_rng(0)
    for obj_id in (1, 2):
        vertices, faces = bop.load_ply(BOP_MODELS_DIR / f"obj_{obj_id:06d}.ply")
        for k in range(8):  # inside, partly outside and beyond the image
            R = RollPitchYaw(*generator.uniform(-np.pi, np.pi, 3)).ToRotationMatrix().matrix()
            t = np.array([*generator.uniform(-400, 400, 2), generator.uniform(400, 1500)])
            supersample = (4, 1, 2, 3)[k % 4]
            expected, x0, y0 = _reference_rasterize(vertices, faces, R, t, K, 640, 480, 640, supersample)
            crop, u0, v0 = bop.rasterize_model(vertices, faces, R, t, K, 640, 480, 640, supersample)
            assert (u0, v0) == (x0, y0) and crop.shape == expected.shape and np.array_equal(crop, expected)
            assert expected.any()
    with pytest.raises(ValueError, match="supersample"):
        bop.rasterize_model(vertices, faces, R, t, K, 640, 480, supersample=16)
    depth = generator.uniform(-1.0, 8.0, (48, 64)).astype(np.float32)
    depth[:4] = np.inf
    depth[4:8] = np.nan
    depth[8:10] = 1e-6
    np.testing.assert_array_equal(bop.encode_depth(depth, 0.1), _reference_encode_depth(depth, 0.1))


def test_gt_info_counts_the_silhouette_beyond_the_border():
    # A 4 x 3 silhouette whose left column lies outside a 10 x 8 image; 5 of its pixels visible,
    # one visible pixel outside the silhouette (the label image is what the renderer saw).
    crop = np.ones((3, 4), bool)
    visib = np.zeros((8, 10), bool)
    visib[2, 0:2] = visib[3, 0:2] = True
    visib[4, 0] = True
    visib[7, 9] = True
    depth_valid = np.ones((8, 10), bool)
    depth_valid[2, 0] = False
    info, mask = bop.gt_info_entry(crop, -1, 2, visib, depth_valid)
    assert mask[2:5, 0:3].all() and mask[7, 9] and mask.sum() == 10
    assert info["px_count_all"] == 13 and info["px_count_visib"] == 6 and info["px_count_valid"] == 9
    assert info["bbox_visib"] == [0, 2, 10, 6] and info["bbox_obj"] == [-1, 2, 11, 6]
    assert info["visib_fract"] == pytest.approx(6 / 13)
