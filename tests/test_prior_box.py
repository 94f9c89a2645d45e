"""The held peg's prior as a detection of its own (`EstimatorConfig.prior_box`), the peg's edge
refinement not hidden by the slab's mask (`EstimatorConfig.unoccluded`), and the starts slid farther
along the prior's viewing ray (`EstimatorConfig.range_start`).

Seed 706 case 4 lost the peg for 6 s from its first look: the detector's peg peaks were grey pillars,
the peg's own box scored under the threshold, and the slab's mask, spilling onto the peg's tip in
front of it, hid the tip's contour samples from the refinement of the right crop. The estimator runs
here with the flat renders of test_edge_refinement, a detector whose detections the test sets, and
"networks" that give the true mask and surface codes of whatever crop they are shown.
"""

import cv2
import numpy as np
import pytest
from pydrake.math import RigidTransform, RotationMatrix
from test_edge_refinement import POSES, K, _caster, _render

import hdlr.perception.detector as detector_module
from hdlr.perception.detector import Detection, DetectorConfig
from hdlr.perception.estimator import EstimatorConfig, PoseEstimatorPipeline
from hdlr.perception.look_geometry import mask_box
from hdlr.perception.pose_solver import SquareCrop
from hdlr.perception.priors import prior_box
from hdlr.perception.surface_codes import SurfaceCodeConfig, build_surface_codes

H, W = 720, 1280
PEG = 1


def _peg_pose():
    R, _ = cv2.Rodrigues(POSES[PEG][0])
    return R, POSES[PEG][1].astype(float)


def test_the_prior_box_is_the_visible_box_of_the_model_at_the_prior():
    R, t = _peg_pose()
    _, mask = _render(PEG, R, t)
    v, u = np.nonzero(mask)
    vertices = _caster(PEG)[1]
    box = prior_box(vertices, RigidTransform(RotationMatrix(R), t / 1000.0), K, W, H)
    assert box == pytest.approx((u.min(), v.min(), np.ptp(u) + 1, np.ptp(v) + 1), abs=2.0)
    # Cut by the image's border: clipped, as the networks' visible boxes are.
    low = prior_box(vertices, RigidTransform(RotationMatrix(R), (t + [0.0, 150.0, 0.0]) / 1000.0), K, W, H)
    assert low[1] + low[3] == pytest.approx(H) and low[3] < box[3]
    assert prior_box(vertices, RigidTransform(RotationMatrix(R), [0.0, 0.0, -0.5]), K, W, H) is None
    assert prior_box(vertices, RigidTransform(RotationMatrix(R), [5.0, 0.0, 0.5]), K, W, H) is None


def test_mask_box_is_the_mask_cells_box_in_original_pixels():
    s = 0.5
    crop_w = SquareCrop(10.0, 20.0, 64.0)  # working pixels: one mask cell per working pixel at n = 64
    mask = np.zeros((64, 64), np.float32)
    mask[8:40, 4:12] = 0.9
    x, y, w, h = mask_box(mask, crop_w, s, (H, W), 0.5)
    # Cells 4..11 x 8..39 -> working pixels 14..21 x 28..59 -> original ((x_w + 0.5) / s - 0.5)
    # 28.5..42.5 x 56.5..118.5, widened by half a cell (1 px).
    assert (x, y, w, h) == pytest.approx((27.5, 55.5, 16.0, 64.0), abs=1e-6)
    assert mask_box(np.zeros((64, 64)), crop_w, s, (H, W), 0.5) is None


class _Detector:
    """Outputs nothing of its own: the test's detections come from `decode_detections` (patched)."""

    config = DetectorConfig()

    def __call__(self, tensor):
        return ()


class _TruthNetworks:
    """The pose networks' maps of a crop, from the truth (what perfect networks give), and the
    detector's detections, as the test sets them."""

    def __init__(self, poses, shifted_centroids_mm=(0.0, 0.0, 0.0)):
        self.poses = poses  # obj_id -> (R, t mm)
        self.codes = {}
        for obj_id in poses:
            from hdlr.models.objects import BOP_MODELS_DIR
            from hdlr.perception.bop import load_ply

            v, f = load_ply(BOP_MODELS_DIR / f"obj_{obj_id:06d}.ply")
            self.codes[obj_id] = build_surface_codes(v, f, SurfaceCodeConfig(bits=12, points_per_leaf=2))
        self.shift = np.asarray(shifted_centroids_mm, float)
        self.calls = []

    def pipeline(self, config):
        centroids = {i: c.leaf_centroids + (self.shift if i == PEG else 0.0) for i, c in self.codes.items()}
        centroids.setdefault(2, centroids[PEG])  # the slab's pose is not under test: any codes will do
        pipeline = PoseEstimatorPipeline(_Detector(), {}, centroids, config)
        pipeline._network_maps = self.maps
        return pipeline

    def maps(self, obj_id, working, box_w):
        self.calls.append((obj_id, box_w))
        s = working.shape[1] / W
        crop = SquareCrop.around_box(box_w, 1.3)
        n = 64
        uv = (crop.pixel_centres(n).reshape(-1, 2) + 0.5) / s - 0.5  # working -> original pixels
        mask = np.zeros(n * n, np.float32)
        leaf = np.zeros(n * n, int)
        if obj_id in self.poses:
            R, t = self.poses[obj_id]
            hit, p = _caster(obj_id)[0].cast(uv, K, R, t)
            mask[hit] = 1.0
            leaf[hit] = self.codes[obj_id].nearest_leaf(p[hit])
        code = self.codes[obj_id].code_bits(leaf).reshape(n, n, -1).transpose(2, 0, 1).astype(np.float32)
        return crop, mask.reshape(n, n), code


def _detections(monkeypatch, detections):
    monkeypatch.setattr(detector_module, "prepare_image", lambda rgb, K, focal: (None, 1.0))
    monkeypatch.setattr(detector_module, "decode_detections", lambda *a, **k: list(detections))


def test_a_missed_peg_is_found_in_its_prior_box(monkeypatch):
    """The detector misses the peg (its peak is elsewhere, under the threshold): the box of the
    model at the prior (a mount 20 mm and 1.5 deg off) stands in, re-cut on the network's mask, and
    gives the peg; without `prior_box` there is no pose."""
    R, t = _peg_pose()
    image, _ = _render(PEG, R, t)
    truth = _TruthNetworks({PEG: (R, t)})
    tilt = cv2.Rodrigues(np.radians(1.5) * np.array([1.0, 0.0, 0.0]))[0]
    prior = {PEG: RigidTransform(RotationMatrix(tilt @ R), (t + [0.0, 20.0, 0.0]) / 1000.0)}
    _detections(monkeypatch, [Detection(PEG, (900.0, 100.0, 120.0, 240.0), 0.03)])

    found = truth.pipeline(EstimatorConfig()).estimate(image, None, K, prior)[PEG]
    assert found.ok and found.edge_refined and found.detection_score == EstimatorConfig().prior_only_score
    assert np.linalg.norm(1000.0 * found.X_CO.translation() - t) < 1.5
    assert found.score == pytest.approx(EstimatorConfig().prior_only_score * found.edge_support)
    # Crops: the prior's box, then each re-cut around the network's mask (the last one's maps give the pose).
    peg_calls = [box for obj_id, box in truth.calls if obj_id == PEG]
    assert len(peg_calls) == EstimatorConfig().prior_box_recrops + 1

    missed = truth.pipeline(EstimatorConfig(prior_box=[])).estimate(image, None, K, prior)[PEG]
    assert not missed.ok and "no detection" in missed.reason


def test_the_slabs_mask_does_not_hide_the_pegs_tip(monkeypatch):
    """The slab's mask spills over the peg's tip (the peg is in front of it): with the peg
    `unoccluded` (the default) its edge refinement still sees the tip, the only contour that fixes
    the peg along its axis, and corrects a PnP pose 12 mm off along it; as an occluder the mask hides
    the tip and the error stays."""
    R, t = _peg_pose()
    image, mask = _render(PEG, R, t)
    v, u = np.nonzero(mask)
    # The slab's "mask": a box over the peg's far end (its tip is the top of the image here).
    tip = (float(u.min() - 30), float(v.min() - 30), float(np.ptp(u) + 60), 90.0)
    truth = _TruthNetworks({PEG: (R, t)}, shifted_centroids_mm=(0.0, 0.0, 12.0))

    def maps(obj_id, working, box_w):
        if obj_id != 2:
            return _TruthNetworks.maps(truth, obj_id, working, box_w)
        crop = SquareCrop.around_box(box_w, 1.0)
        return crop, np.ones((64, 64), np.float32), np.zeros((12, 64, 64), np.float32)

    _detections(monkeypatch, [Detection(PEG, (u.min(), v.min(), np.ptp(u) + 1, np.ptp(v) + 1), 0.5),
                              Detection(2, tip, 0.5)])
    errors = {}
    for unoccluded in (["peg"], []):
        pipeline = truth.pipeline(EstimatorConfig(unoccluded=unoccluded))
        pipeline._network_maps = maps
        peg = pipeline.estimate(image, None, K, None)[PEG]
        assert peg.ok
        errors[bool(unoccluded)] = np.linalg.norm(1000.0 * peg.X_CO.translation() - t)
    assert errors[True] < 1.5 and errors[False] > 5.0, errors


def test_the_held_peg_is_also_refined_from_its_prior_slid_farther_along_its_ray(monkeypatch):
    """Seed 716, case 20 (RGB-only): every start ended 48-54 mm short of the truth; the prior slid
    20 and 40 mm farther along its viewing ray and refined ended 2.5 mm short, better confirmed
    (replays: docs/perception.md). Here: those two starts are refined, from the prior's rotation at
    its range plus each offset; on a clean render the estimate stays on the truth; off, no such start;
    a start whose refined pose leaves the prior's gate does not count."""
    import hdlr.perception.estimator as estimator_module

    R, t = _peg_pose()
    image, mask = _render(PEG, R, t)
    v, u = np.nonzero(mask)
    truth = _TruthNetworks({PEG: (R, t)}, shifted_centroids_mm=(0.0, 0.0, 30.0))  # PnP 30 mm off along the axis
    _detections(monkeypatch, [Detection(PEG, (u.min(), v.min(), np.ptp(u) + 1, np.ptp(v) + 1), 0.5)])
    prior_t = t * (1.0 - 20.0 / np.linalg.norm(t))  # 20 mm short of the truth along its ray
    prior = {PEG: RigidTransform(RotationMatrix(R), prior_t / 1000.0)}
    starts = []
    refine = estimator_module.refine_pose_with_edges

    def spy(R0, t0, *args, **kwargs):
        starts.append(np.asarray(t0, float).copy())
        return refine(R0, t0, *args, **kwargs)

    monkeypatch.setattr(estimator_module, "refine_pose_with_edges", spy)
    config = EstimatorConfig(prior_gate_mm=60.0)
    found = truth.pipeline(config).estimate(image, None, K, prior)[PEG]
    assert found.ok and np.linalg.norm(1000.0 * found.X_CO.translation() - t) < 1.5
    ranges = [np.linalg.norm(s) for s in starts]
    r_prior = np.linalg.norm(prior_t)
    for offset in config.range_start_offsets_mm:
        slid = [s for s, r in zip(starts, ranges) if abs(r - (r_prior + offset)) < 1e-6]
        assert len(slid) == 1 and np.allclose(slid[0] / np.linalg.norm(slid[0]), prior_t / r_prior)
    starts.clear()
    off = truth.pipeline(EstimatorConfig(prior_gate_mm=60.0, range_start=[])).estimate(image, None, K, prior)[PEG]
    assert off.ok and not any(abs(np.linalg.norm(s) - r_prior - 20.0) < 1e-6 for s in starts)
    # Offsets that land outside the gate: refined there, and not taken.
    far = EstimatorConfig(prior_gate_mm=60.0, range_start_offsets_mm=[400.0])
    assert far.prior_gate_mm < 400.0
    found_far = truth.pipeline(far).estimate(image, None, K, prior)[PEG]
    assert found_far.ok and np.linalg.norm(1000.0 * found_far.X_CO.translation() - t) < 1.5


def test_an_objects_own_detection_threshold_replaces_the_global_one(monkeypatch):
    """`EstimatorConfig.object_thresholds`: a peak at 0.03 is no detection at the global 0.05, and is
    one where the object's own threshold is lower (the loop lowers the slab's); other objects keep
    the global one, and an unknown object's name is an error."""
    R, t = _peg_pose()
    image, _ = _render(PEG, R, t)
    truth = _TruthNetworks({PEG: (R, t)})
    v, u = np.nonzero(_render(PEG, R, t)[1])
    box = (float(u.min()), float(v.min()), float(np.ptp(u) + 1), float(np.ptp(v) + 1))
    _detections(monkeypatch, [Detection(PEG, box, 0.03)])

    missed = truth.pipeline(EstimatorConfig(prior_box=[])).estimate(image, None, K, None)[PEG]
    assert not missed.ok and "no detection (best score 0.03)" in missed.reason
    found = truth.pipeline(EstimatorConfig(prior_box=[], object_thresholds={"peg": 0.02})).estimate(
        image, None, K, None)[PEG]
    assert found.ok and found.detection_score == pytest.approx(0.03)
    assert np.linalg.norm(1000.0 * found.X_CO.translation() - t) < 1.5
    slab_only = truth.pipeline(EstimatorConfig(prior_box=[], object_thresholds={"slab": 0.02}))
    assert slab_only.detection_threshold(PEG) == 0.05 and slab_only.detection_threshold(2) == 0.02
    assert not slab_only.estimate(image, None, K, None)[PEG].ok
    with pytest.raises(ValueError, match="unknown objects"):
        truth.pipeline(EstimatorConfig(object_thresholds={"hammer": 0.02}))
