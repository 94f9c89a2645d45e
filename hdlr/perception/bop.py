"""BOP-format dataset I/O: writers used by the generator and a loader used by training and tests.

Layout (https://github.com/thodan/bop_toolkit/blob/master/docs/bop_datasets_format.md):
  camera.json, models/obj_XXXXXX.ply + models_info.json,
  <split>/<scene_id:06d>/{rgb,depth,mask,mask_visib}/, scene_camera.json,
  scene_gt.json, scene_gt_info.json.
Poses are model-to-camera (cam_R_m2c row-major, cam_t_m2c in mm); depth PNGs
are uint16 with depth_mm = value * depth_scale. No Drake in here.
"""

import json
from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np


class BopFormatError(ValueError):
    """A dataset file is missing or cannot be read; the message names the file."""


# ---------------------------------------------------------------- writing


def write_json(path: Path, data) -> None:
    """Writes JSON with sorted integer-like keys, then renames into place (no half-written files)."""
    path = Path(path)
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(json.dumps(data, indent=1, sort_keys=False) + "\n")
    tmp.replace(path)


def camera_json(K: np.ndarray, width: int, height: int, depth_scale: float) -> dict:
    return {
        "cx": float(K[0, 2]), "cy": float(K[1, 2]), "depth_scale": float(depth_scale),
        "fx": float(K[0, 0]), "fy": float(K[1, 1]), "height": int(height), "width": int(width),
    }


def gt_entry(obj_id: int, R_CM: np.ndarray, p_CM_m: np.ndarray) -> dict:
    """One scene_gt.json entry from the model pose in the camera frame (metres)."""
    return {
        "cam_R_m2c": [float(v) for v in np.asarray(R_CM).reshape(9)],
        "cam_t_m2c": [float(v) * 1000.0 for v in np.asarray(p_CM_m).reshape(3)],
        "obj_id": int(obj_id),
    }


def encode_depth(depth_m: np.ndarray, depth_scale: float) -> np.ndarray:
    """Metres -> uint16 BOP depth (invalid, inf, nan and unrepresentable values -> 0)."""
    # In place on one float64 copy: about 40 % of the time of the np.where formulation
    # (tests/test_bop.py keeps that one as the reference it must equal).
    value = np.array(depth_m, dtype=np.float64)
    value *= 1000.0
    value /= depth_scale
    np.round(value, out=value)
    invalid = ~np.isfinite(value)
    invalid |= value <= 0
    invalid |= value > np.iinfo(np.uint16).max
    value[invalid] = 0
    return value.astype(np.uint16)


# PNG row filtering is most of the cost of writing an uncompressed PNG and buys nothing without
# compression. Noisy 16-bit depth barely compresses (zlib took ~30 ms of a ~180 ms image), and
# textures are temporary files that Drake reads once: both are stored uncompressed.
PNG_UNCOMPRESSED = [cv2.IMWRITE_PNG_COMPRESSION, 0, cv2.IMWRITE_PNG_FILTER, cv2.IMWRITE_PNG_FILTER_NONE]
# 1-bit masks: about 4x faster to write than 8-bit; they read back as 0 / 255.
PNG_BILEVEL = [cv2.IMWRITE_PNG_BILEVEL, 1, cv2.IMWRITE_PNG_FILTER, cv2.IMWRITE_PNG_FILTER_NONE]


def write_image(path: Path, image: np.ndarray, params) -> None:
    """cv2.imwrite that raises when the file could not be written (cv2 only returns False)."""
    if not cv2.imwrite(str(path), image, params):
        raise OSError(f"could not write image {path}")


def write_depth(path: Path, depth_m: np.ndarray, depth_scale: float) -> np.ndarray:
    """Writes the uint16 PNG and returns the stored values."""
    values = encode_depth(depth_m, depth_scale)
    write_image(path, values, PNG_UNCOMPRESSED)
    return values


def write_mask(path: Path, mask: np.ndarray) -> None:
    write_image(path, np.asarray(mask, dtype=bool).view(np.uint8) * np.uint8(255), PNG_BILEVEL)


def write_rgb(path: Path, rgb: np.ndarray, jpeg_quality: int = 95) -> None:
    bgr = cv2.cvtColor(np.ascontiguousarray(rgb), cv2.COLOR_RGB2BGR)
    write_image(path, bgr, [cv2.IMWRITE_JPEG_QUALITY, jpeg_quality])


def mask_bbox(mask: np.ndarray) -> list[int]:
    """[x, y, width, height] of a boolean mask; [-1, -1, -1, -1] when empty (BOP)."""
    return crop_bbox(np.asarray(mask, dtype=bool), 0, 0)


# ---------------------------------------------------------------- reading


def read_json(path: Path):
    path = Path(path)
    try:
        return json.loads(path.read_text())
    except FileNotFoundError:
        raise BopFormatError(f"missing file: {path}") from None
    except (json.JSONDecodeError, UnicodeDecodeError) as error:
        raise BopFormatError(f"corrupt JSON file {path}: {error}") from None


def read_image(path: Path, flags=cv2.IMREAD_UNCHANGED) -> np.ndarray:
    path = Path(path)
    if not path.is_file():
        raise BopFormatError(f"missing file: {path}")
    image = cv2.imread(str(path), flags)
    if image is None:
        raise BopFormatError(f"corrupt or unreadable image: {path}")
    return image


def load_ply(path: Path) -> tuple[np.ndarray, np.ndarray]:
    """(vertices (N,3) float64, faces (M,3) int64) of a triangle PLY (ascii or binary_little_endian)."""
    path = Path(path)
    if not path.is_file():
        raise BopFormatError(f"missing file: {path}")
    data = path.read_bytes()
    end = data.find(b"end_header")
    if not data.startswith(b"ply") or end < 0:
        raise BopFormatError(f"not a PLY file: {path}")
    header = data[:end].decode("ascii", "replace").splitlines()
    body_start = data.index(b"\n", end) + 1
    fmt, elements, current = None, [], None
    for line in header:
        words = line.split()
        if not words:
            continue
        if words[0] == "format":
            fmt = words[1]
        elif words[0] == "element":
            current = {"name": words[1], "count": int(words[2]), "props": []}
            elements.append(current)
        elif words[0] == "property" and current is not None:
            current["props"].append(words[1:])
    try:
        if fmt == "ascii":
            return _load_ply_ascii(data[body_start:].decode("ascii").split("\n"), elements)
        if fmt == "binary_little_endian":
            return _load_ply_binary(data[body_start:], elements)
    except (ValueError, IndexError) as error:
        raise BopFormatError(f"corrupt PLY file {path}: {error}") from None
    raise BopFormatError(f"unsupported PLY format {fmt!r} in {path}")


def _load_ply_ascii(lines, elements):
    row, vertices, faces = 0, None, None
    for element in elements:
        rows = lines[row:row + element["count"]]
        row += element["count"]
        if element["name"] == "vertex":
            names = [p[-1] for p in element["props"]]
            table = np.array([r.split() for r in rows], dtype=np.float64)
            vertices = table[:, [names.index("x"), names.index("y"), names.index("z")]]
        elif element["name"] == "face":
            table = [list(map(int, r.split())) for r in rows]
            if any(t[0] != 3 for t in table):
                raise ValueError("only triangle faces are supported")
            faces = np.array([t[1:4] for t in table], dtype=np.int64)
    if vertices is None or faces is None:
        raise ValueError("no vertex or face element")
    return vertices, faces


_PLY_TYPES = {"char": "i1", "uchar": "u1", "short": "<i2", "ushort": "<u2", "int": "<i4", "uint": "<u4",
              "float": "<f4", "double": "<f8", "int8": "i1", "uint8": "u1", "int16": "<i2", "uint16": "<u2",
              "int32": "<i4", "uint32": "<u4", "float32": "<f4", "float64": "<f8"}


def _load_ply_binary(buffer, elements):
    offset, vertices, faces = 0, None, None
    for element in elements:
        if element["name"] == "face":
            (_, count_type, index_type, _name), = element["props"][:1]
            dtype = np.dtype([("n", _PLY_TYPES[count_type]), ("i", _PLY_TYPES[index_type], 3)])
            table = np.frombuffer(buffer, dtype=dtype, count=element["count"], offset=offset)
            if np.any(table["n"] != 3):
                raise ValueError("only triangle faces are supported")
            faces = table["i"].astype(np.int64)
        else:
            dtype = np.dtype([(p[-1], _PLY_TYPES[p[0]]) for p in element["props"]])
            table = np.frombuffer(buffer, dtype=dtype, count=element["count"], offset=offset)
            if element["name"] == "vertex":
                vertices = np.stack([table["x"], table["y"], table["z"]], axis=1).astype(np.float64)
        offset += dtype.itemsize * element["count"]
    if vertices is None or faces is None:
        raise ValueError("no vertex or face element")
    return vertices, faces


@dataclass
class BopSample:
    """One image of a scene with its annotations (poses: model in camera, t in mm)."""

    scene_id: int
    im_id: int
    rgb: np.ndarray  # (H, W, 3) uint8, RGB order
    depth_mm: np.ndarray  # (H, W) float32, millimetres, 0 = invalid
    K: np.ndarray  # (3, 3)
    depth_scale: float
    obj_ids: list[int]
    R_m2c: list[np.ndarray]  # (3, 3) each
    t_m2c_mm: list[np.ndarray]  # (3,) each
    gt_info: list[dict]
    masks: list[np.ndarray] = field(default_factory=list)  # bool (H, W), full silhouette
    masks_visib: list[np.ndarray] = field(default_factory=list)  # bool (H, W), visible part


@dataclass
class BopScene:
    scene_dir: Path
    scene_camera: dict
    scene_gt: dict
    scene_gt_info: dict

    @property
    def im_ids(self) -> list[int]:
        return sorted(int(k) for k in self.scene_gt)

    def sample(self, im_id: int, load_masks: bool = True) -> BopSample:
        key = str(im_id)
        for name, table in (("scene_camera.json", self.scene_camera), ("scene_gt_info.json", self.scene_gt_info)):
            if key not in table:
                raise BopFormatError(f"image {im_id} missing from {self.scene_dir / name}")
        camera = self.scene_camera[key]
        depth_scale = float(camera["depth_scale"])
        rgb_path = self.scene_dir / "rgb" / f"{im_id:06d}.jpg"
        if not rgb_path.exists():
            rgb_path = rgb_path.with_suffix(".png")
        rgb = cv2.cvtColor(read_image(rgb_path, cv2.IMREAD_COLOR), cv2.COLOR_BGR2RGB)
        depth = read_image(self.scene_dir / "depth" / f"{im_id:06d}.png").astype(np.float32) * depth_scale
        gts = self.scene_gt[key]
        sample = BopSample(
            scene_id=int(self.scene_dir.name), im_id=im_id, rgb=rgb, depth_mm=depth,
            K=np.array(camera["cam_K"], dtype=np.float64).reshape(3, 3), depth_scale=depth_scale,
            obj_ids=[int(g["obj_id"]) for g in gts],
            R_m2c=[np.array(g["cam_R_m2c"], dtype=np.float64).reshape(3, 3) for g in gts],
            t_m2c_mm=[np.array(g["cam_t_m2c"], dtype=np.float64).reshape(3) for g in gts],
            gt_info=self.scene_gt_info[key],
        )
        if load_masks:
            for gt_index in range(len(gts)):
                name = f"{im_id:06d}_{gt_index:06d}.png"
                sample.masks.append(read_image(self.scene_dir / "mask" / name) > 0)
                sample.masks_visib.append(read_image(self.scene_dir / "mask_visib" / name) > 0)
        return sample

    def __iter__(self):
        for im_id in self.im_ids:
            yield self.sample(im_id)


def load_scene(scene_dir: Path) -> BopScene:
    """Reads a scene folder's JSON files (images are read lazily by `sample` / iteration)."""
    scene_dir = Path(scene_dir)
    if not scene_dir.is_dir():
        raise BopFormatError(f"missing scene folder: {scene_dir}")
    return BopScene(
        scene_dir=scene_dir,
        scene_camera=read_json(scene_dir / "scene_camera.json"),
        scene_gt=read_json(scene_dir / "scene_gt.json"),
        scene_gt_info=read_json(scene_dir / "scene_gt_info.json"),
    )


def scene_dirs(dataset_dir: Path, split: str = "train_pbr") -> list[Path]:
    """The scene folders of a split, sorted by scene id."""
    split_dir = Path(dataset_dir) / split
    if not split_dir.is_dir():
        raise BopFormatError(f"missing split folder: {split_dir}")
    return sorted(p for p in split_dir.iterdir() if p.is_dir() and p.name.isdigit())


def iter_samples(dataset_dir: Path, split: str = "train_pbr", load_masks: bool = True):
    """Every sample of a split, scene by scene."""
    for scene_dir in scene_dirs(dataset_dir, split):
        scene = load_scene(scene_dir)
        for im_id in scene.im_ids:
            yield scene.sample(im_id, load_masks)


def load_models_info(dataset_dir: Path) -> dict[int, dict]:
    return {int(k): v for k, v in read_json(Path(dataset_dir) / "models" / "models_info.json").items()}


def load_model(dataset_dir: Path, obj_id: int) -> tuple[np.ndarray, np.ndarray]:
    """(vertices in mm, faces) of obj_id from the dataset's models/ folder."""
    return load_ply(Path(dataset_dir) / "models" / f"obj_{obj_id:06d}.ply")


def rasterize_model(vertices_mm, faces, R_m2c, t_m2c_mm, K, width, height, pad=0, supersample=4):
    """Silhouette of a mesh at a pose by rasterising its front-facing triangles (cv2).

    Returns (mask, x0, y0): a bool crop of the silhouette whose top-left pixel
    is image pixel (x0, y0); the crop may extend up to `pad` pixels beyond the
    image on every side (BOP counts the truncated silhouette in px_count_all).
    A pixel is in the silhouette when at least half of its supersample x
    supersample sub-pixels are covered (close to a renderer's pixel-centre test).
    Vertices must lie in front of the camera.
    """
    s = int(supersample)
    if not 1 <= s <= 15:
        raise ValueError(f"supersample must be in 1..15 (s * s sub-pixels count in a uint8), got {supersample}")
    p_C = np.asarray(vertices_mm, dtype=np.float64) @ np.asarray(R_m2c).T + np.asarray(t_m2c_mm).reshape(1, 3)
    if np.any(p_C[:, 2] <= 0):
        raise ValueError("model vertices behind the camera")
    # Pixel coordinates with pixel centres at integers (like K).
    uv = (p_C @ np.asarray(K, dtype=np.float64).T)[:, :2] / p_C[:, 2:3]
    x0 = int(np.clip(np.floor(uv[:, 0].min()), -pad, width + pad))
    x1 = int(np.clip(np.ceil(uv[:, 0].max()) + 1, -pad, width + pad))
    y0 = int(np.clip(np.floor(uv[:, 1].min()), -pad, height + pad))
    y1 = int(np.clip(np.ceil(uv[:, 1].max()) + 1, -pad, height + pad))
    if x1 <= x0 or y1 <= y0:
        return np.zeros((0, 0), dtype=bool), 0, 0
    # Crop pixel i covers [i - 0.5, i + 0.5]; its s sub-pixel centres are s*i .. s*i + s-1.
    uv_sub = (uv - [x0, y0] + 0.5) * s - 0.5
    tri = uv_sub[np.asarray(faces)]
    edge1, edge2 = tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]
    front = edge1[:, 0] * edge2[:, 1] - edge1[:, 1] * edge2[:, 0] < 0  # image y points down
    shift = 4  # vertex coordinates in 1/16 sub-pixel
    fixed = np.round(np.clip(tri[front], -1e6, 1e6) * (1 << shift)).astype(np.int32)
    canvas = np.zeros(((y1 - y0) * s, (x1 - x0) * s), dtype=np.uint8)
    # Sub-pixels are filled with s * s, so cv2's area resize (the block mean) gives each pixel's
    # covered sub-pixel count exactly: about half the time of a numpy block sum.
    for triangle in fixed:
        cv2.fillConvexPoly(canvas, triangle, s * s, lineType=cv2.LINE_8, shift=shift)
    coverage = cv2.resize(canvas, (x1 - x0, y1 - y0), interpolation=cv2.INTER_AREA)
    return coverage * 2 >= s * s, x0, y0


def project_model_mask(vertices_mm, faces, R_m2c, t_m2c_mm, K, width, height, supersample=4) -> np.ndarray:
    """The silhouette inside the image (bool, height x width); see `rasterize_model`."""
    crop, x0, y0 = rasterize_model(vertices_mm, faces, R_m2c, t_m2c_mm, K, width, height, 0, supersample)
    out = np.zeros((height, width), dtype=bool)
    if crop.size:
        out[y0:y0 + crop.shape[0], x0:x0 + crop.shape[1]] = crop
    return out


def crop_bbox(crop: np.ndarray, x0: int, y0: int) -> list[int]:
    """[x, y, width, height] of a cropped mask in image coordinates; [-1, -1, -1, -1] when empty."""
    rows, cols = np.flatnonzero(crop.any(axis=1)), np.flatnonzero(crop.any(axis=0))
    if len(rows) == 0:
        return [-1, -1, -1, -1]
    return [int(x0 + cols[0]), int(y0 + rows[0]), int(cols[-1] - cols[0] + 1), int(rows[-1] - rows[0] + 1)]


def gt_info_entry(crop: np.ndarray, x0: int, y0: int, visib: np.ndarray, depth_valid: np.ndarray):
    """(scene_gt_info entry, full in-image mask) of one object.

    `crop` at (x0, y0) is the object's silhouette from `rasterize_model` (it may reach beyond
    the image), `visib` its visible pixels in the image (from the renderer's label image) and
    `depth_valid` the pixels with a depth value. The in-image mask is the silhouette united with
    the visible pixels (so mask >= mask_visib); px_count_all also counts the silhouette beyond
    the image border, as BOP does.
    """
    height, width = visib.shape
    in_image = visib.copy()
    ix0, iy0 = max(x0, 0), max(y0, 0)
    ix1, iy1 = min(x0 + crop.shape[1], width), min(y0 + crop.shape[0], height)
    inside = 0
    if ix1 > ix0 and iy1 > iy0:
        in_crop = crop[iy0 - y0:iy1 - y0, ix0 - x0:ix1 - x0]
        in_image[iy0:iy1, ix0:ix1] |= in_crop
        inside = int(np.count_nonzero(in_crop))
    px_all = int(np.count_nonzero(in_image)) + int(np.count_nonzero(crop)) - inside
    px_visib = int(np.count_nonzero(visib))
    info = {
        "bbox_obj": _union_bbox(mask_bbox(in_image), crop_bbox(crop, x0, y0)),
        "bbox_visib": mask_bbox(visib),
        "px_count_all": px_all,
        "px_count_valid": int(np.count_nonzero(in_image & depth_valid)),
        "px_count_visib": px_visib,
        "visib_fract": float(px_visib / px_all) if px_all else 0.0,
    }
    return info, in_image


def _union_bbox(a, b):
    boxes = [box for box in (a, b) if box[2] > 0]
    if not boxes:
        return [-1, -1, -1, -1]
    x0 = min(box[0] for box in boxes)
    y0 = min(box[1] for box in boxes)
    x1 = max(box[0] + box[2] for box in boxes)
    y1 = max(box[1] + box[3] for box in boxes)
    return [x0, y0, x1 - x0, y1 - y0]
