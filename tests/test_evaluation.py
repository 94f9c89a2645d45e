"""BOP metrics on known answers: symmetry-aware errors and average precision."""

import cv2
import numpy as np
import pytest

from hdlr.perception.evaluation import average_precision, pose_errors, rotation_error_deg, symmetry_rotations


def test_metrics_on_known_answers():
    R, _ = cv2.Rodrigues(np.array([0.2, -0.1, 0.3]))
    spin, _ = cv2.Rodrigues(np.array([0.0, 0.0, 1.0]))  # 57 degrees about the symmetry axis
    assert rotation_error_deg(R @ spin, R, np.array([0, 0, 1.0])) < 1e-6
    assert abs(rotation_error_deg(R @ spin, R) - np.degrees(1.0)) < 1e-6
    points = np.random.default_rng(0).normal(size=(200, 3)) * 50
    K = np.array([[640.0, 0, 639.5], [0, 640.0, 359.5], [0, 0, 1]])
    t = np.array([0, 0, 800.0])
    peg_symmetries = symmetry_rotations({"symmetries_continuous": [{"axis": [0, 0, 1], "offset": [0, 0, 0]}]})
    e = pose_errors(R @ peg_symmetries[9], t + [3, 0, 0], R, t, points, peg_symmetries, K)
    assert abs(e["mssd"] - 3.0) < 1e-6 and e["add"] > 10  # symmetric: only the 3 mm shift counts in MSSD
    assert average_precision([0.9, 0.8, 0.3], [1, 0, 1], 2) == pytest.approx(0.5 + 0.5 * 2 / 3)
    assert average_precision([0.9, 0.8], [1, 1], 4) == pytest.approx(0.5)
