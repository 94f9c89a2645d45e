"""The held peg's range / tilt ambiguity on one captured look: the edge refinement started from the
*true* peg pose, the edge support of the truth and of where it slid, and an overlay of both
silhouettes (truth green, slid pose red; the crop around the peg at 2x).

    .venv/bin/python benchmarks/peg_contour_family.py /tmp/looks/707_19.npz --look 0 \
        --out benchmarks/results/peg_contour_family/707_19 [--image docs/images/NAME.jpg]

The capture comes from benchmarks/capture_looks.py (the truth recorded on the evaluation side).
Writes NAME.json (offsets in camera x / y / z in mm, axis angle, supports) and prints it.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import cv2
import numpy as np
from replay_looks import case_scenario

from hdlr.perception.edge_refinement import edge_support, refine_pose_with_edges
from hdlr.perception.estimator import PoseEstimatorPipeline
from hdlr.perception.primitive_fits import model_pixels

PEG = 1


def silhouette(estimator, K, R, t, shape):
    """The peg's silhouette mask at (R, t mm): the pixels the model covers (primitive_fits.model_pixels)."""
    uv = model_pixels(estimator._raycaster(PEG), estimator.model(PEG)[0], R, t, K, shape).astype(int)
    mask = np.zeros(shape, np.uint8)
    mask[uv[:, 1], uv[:, 0]] = 1
    return mask


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("capture", type=Path)
    parser.add_argument("--look", type=int, default=0)
    parser.add_argument("--out", type=Path, required=True, help="output path without extension")
    parser.add_argument("--image", type=Path, default=None, help="overlay JPEG (default: OUT.jpg)")
    args = parser.parse_args()
    capture = np.load(args.capture)
    config = case_scenario(capture, []).perception.network
    estimator = PoseEstimatorPipeline.load_default(config=config)
    rgb, K, T = capture["color"][args.look], capture["K"], capture["X_CO1"][args.look]
    R, t = T[:3, :3], 1000.0 * T[:3, 3]
    edges = estimator._edges(PEG)
    slid = refine_pose_with_edges(R, t, rgb, K, edges, config.edges, None, [])
    support = {name: edge_support(Ra, ta, rgb, K, edges, config.edges)[0]
               for name, (Ra, ta) in (("truth", (R, t)), ("slid", (slid.R_CM, slid.t_CM_mm)))}
    result = dict(capture=str(args.capture), look=args.look, t=float(capture["t"][args.look]),
                  slid_offset_mm=[float(v) for v in slid.t_CM_mm - t],
                  slid_axis_deg=float(np.degrees(np.arccos(np.clip(slid.R_CM[:, 2] @ R[:, 2], -1, 1)))),
                  edge_support=support)
    overlay = rgb.copy()
    for (Ra, ta), colour in (((R, t), (0, 255, 0)), ((slid.R_CM, slid.t_CM_mm), (255, 0, 0))):
        contours, _ = cv2.findContours(silhouette(estimator, K, Ra, ta, rgb.shape[:2]), cv2.RETR_EXTERNAL,
                                       cv2.CHAIN_APPROX_NONE)
        cv2.drawContours(overlay, contours, -1, colour, 1)
    mask = silhouette(estimator, K, R, t, rgb.shape[:2])
    ys, xs = np.nonzero(mask)
    x0, y0 = max(0, xs.min() - 120), max(0, ys.min() - 150)
    crop = overlay[y0:ys.max() + 1, x0:min(rgb.shape[1], xs.max() + 120)]
    crop = cv2.resize(crop, None, fx=2, fy=2, interpolation=cv2.INTER_NEAREST)
    image = args.image or args.out.with_suffix(".jpg")
    args.out.parent.mkdir(parents=True, exist_ok=True)
    image.parent.mkdir(parents=True, exist_ok=True)
    cv2.imwrite(str(image), cv2.cvtColor(crop, cv2.COLOR_RGB2BGR), [cv2.IMWRITE_JPEG_QUALITY, 85])
    result["image"] = str(image)
    args.out.with_suffix(".json").write_text(json.dumps(result, indent=1) + "\n")
    print(json.dumps(result, indent=1))


if __name__ == "__main__":
    main()
