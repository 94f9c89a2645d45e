"""The shipped weights on a small fresh 1280x720 test set (seed never used in training), and bad input.

Looser versions of the issue's floors, so a regression in data, training or decoding fails here;
the full floors are measured by `hdlr evaluate` (see docs/perception.md).
"""

import copy
import shutil

import numpy as np
import pytest
import torch

from hdlr.experiments.dataset import generate_dataset
from hdlr.perception.dataset_config import DatasetConfig
from hdlr.perception.estimator import EstimatorConfig, PoseEstimatorPipeline
from hdlr.perception.evaluation import evaluate_pipeline
from hdlr.perception.weights import WEIGHTS_DIR, WeightsError
from hdlr.scenario.vision import pose_estimation_camera

torch.set_num_threads(1)
FRESH_SEED = 424242  # training used seed 0, the reported evaluation seed 1000


@pytest.fixture(scope="module")
def pipeline():
    return PoseEstimatorPipeline.load_default(config=EstimatorConfig(threads=1))


@pytest.fixture(scope="module")
def fresh_set(tmp_path_factory):
    """Realistic sensing (the generator's default): noise, lens, calibrated intrinsics, depth bias."""
    out = tmp_path_factory.mktemp("fresh") / "ds"
    generate_dataset(DatasetConfig(images=8, seed=FRESH_SEED, images_per_chunk=8), out, workers=1, progress=False)
    return out


@pytest.fixture(scope="module")
def ideal_set(tmp_path_factory):
    """The same scenes through the ideal camera: depth without bias or noise."""
    out = tmp_path_factory.mktemp("ideal") / "ds"
    generate_dataset(DatasetConfig(images=8, seed=FRESH_SEED, images_per_chunk=8, sensing="ideal"), out, workers=1,
                     progress=False)
    return out


def test_loose_floors_on_fresh_renders(pipeline, fresh_set):
    result = evaluate_pipeline(pipeline, fresh_set)
    # RGB only (PnP + edge refinement, the default), measured on 100 test images: every median
    # under 1 mm and 0.3 deg, MSSD >= 0.88 (hdlr/models/weights/README.md). Looser for 8 images,
    # but at the RGB-only floors (2 / 2 / 6 mm, 1 deg).
    for name, m in result.metrics.items():
        assert m["detection_ap50"] >= 0.8, (name, m)
        assert m["estimates"] >= 0.75 * m["targets"], (name, m)
        assert m["mssd_recall"] >= 0.6, (name, m)
        assert m["abs_tx_mm"]["median"] <= 2 and m["abs_ty_mm"]["median"] <= 2, (name, m)
        assert m["abs_tz_mm"]["median"] <= 6, (name, m)
        assert m["rotation_error_deg"]["median"] <= 1, (name, m)


def test_depth_refinement_fixes_the_range_on_unbiased_depth_and_the_slab_normal_on_biased_depth(
        ideal_set, fresh_set, pipeline):
    # Unbiased depth, the ideal world's methods (ICP for the peg, the plane fit for the slab):
    # measured on 100 ideal test images, every median under 0.2 mm and 0.05 deg.
    ideal = EstimatorConfig(threads=1)
    ideal.depth.auto_methods = {"1": "icp", "2": "fit"}
    refined = PoseEstimatorPipeline.load_default(depth_refine=True, config=ideal)
    for name, m in evaluate_pipeline(refined, ideal_set).metrics.items():
        assert m["mssd_recall"] >= 0.7, (name, m)
        assert m["abs_tx_mm"]["median"] <= 1 and m["abs_ty_mm"]["median"] <= 1, (name, m)
        assert m["abs_tz_mm"]["median"] <= 3, (name, m)
        assert m["rotation_error_deg"]["median"] <= 0.5, (name, m)
    # Realistic depth carries a per-case bias (0.5 % scale, 2 mm offset std) that whatever depth
    # translates inherits; the default methods refine the peg on its edges and its shaft's depth
    # together, then guard its range (the held peg lies mostly under the sensor's minimum range),
    # and fit the slab's plane (measured on a 100-image
    # realistic development split of approach views: slab normal median 0.20 -> 0.04 deg;
    # docs/perception.md).
    realistic = PoseEstimatorPipeline.load_default(depth_refine=True, config=EstimatorConfig(threads=1))
    rgbd = evaluate_pipeline(realistic, fresh_set).metrics
    rgb = evaluate_pipeline(pipeline, fresh_set).metrics
    for name, m in rgbd.items():
        assert m["mssd_recall"] >= 0.6, (name, m)
        assert m["abs_tx_mm"]["median"] <= 2 and m["abs_ty_mm"]["median"] <= 2, (name, m)
        assert m["abs_tz_mm"]["median"] <= 6, (name, m)
        assert m["rotation_error_deg"]["median"] <= 1, (name, m)
    # The peg's range from its edges and its shaft's depth together (hdlr.perception.edge_depth): on
    # these 8 renders mean |t_z| 4.13 mm with RGB alone, 1.27 with depth (median 0.99 -> 0.85).
    assert rgbd["peg"]["abs_tz_mm"]["mean"] < rgb["peg"]["abs_tz_mm"]["mean"]
    assert rgbd["slab"]["depth_refined"] >= 0.75 * rgbd["slab"]["estimates"]
    assert rgbd["slab"]["rotation_error_deg"]["median"] < rgb["slab"]["rotation_error_deg"]["median"]


def test_bad_images_give_no_estimate_with_a_reason(pipeline):
    K = pose_estimation_camera().K()
    bad = {
        "empty": np.zeros((720, 1280, 3), np.uint8),
        "uniform": np.full((720, 1280, 3), 128, np.uint8),
        "NaN": np.full((720, 1280, 3), np.nan, np.float32),
        "not an RGB": np.zeros((720, 1280), np.uint8),
    }
    for expected, image in bad.items():
        for est in pipeline.estimate(image, None, K).values():
            assert est.X_CO is None and expected in est.reason, (expected, est.reason)
    noise = np.random.default_rng(0).integers(0, 255, (720, 1280, 3), dtype=np.uint8)
    for est in pipeline.estimate(noise, np.full((720, 1280), np.nan), K).values():
        assert est.X_CO is None or est.score > 0  # noise: no made-up pose without a score
        assert est.X_CO is not None or est.reason


def test_missing_or_corrupt_weights_name_the_file_and_the_command(tmp_path):
    with pytest.raises(WeightsError, match=r"detector\.pt.*hdlr train detector"):
        PoseEstimatorPipeline.load(tmp_path)
    for name in ("detector.pt", "pose_peg.pt", "pose_slab.pt"):
        shutil.copy(WEIGHTS_DIR / name, tmp_path / name)
    (tmp_path / "pose_slab.pt").write_bytes(b"not a torch file")
    with pytest.raises(WeightsError, match=r"pose_slab\.pt is corrupt.*hdlr train pose --object slab"):
        PoseEstimatorPipeline.load(tmp_path)


def test_the_loop_settings_keep_the_floors_and_drop_unconfirmed_poses(fresh_set, monkeypatch):
    """The closed loop's estimator (alias resolution, only edge-confirmed poses) on fresh renders;
    with the edge refinement failing everywhere it publishes no pose at all."""
    from hdlr.perception import estimator as estimator_module
    from hdlr.scenario import load_scenario

    config = load_scenario().perception.network
    config.depth_refine, config.threads = False, 1
    assert config.resolve_aliases and config.require_verified == ["slab"]
    config.require_verified = ["peg", "slab"]
    loop = PoseEstimatorPipeline.load_default(config=config)
    for name, m in evaluate_pipeline(loop, fresh_set).metrics.items():
        assert m["detection_ap50"] >= 0.8 and m["mssd_recall"] >= 0.6, (name, m)
        assert m["abs_tx_mm"]["median"] <= 2 and m["abs_ty_mm"]["median"] <= 2, (name, m)
    from hdlr.perception.edge_refinement import EdgeRefinementResult

    failing = lambda R, t, *args, **kwargs: EdgeRefinementResult(  # noqa: E731
        np.asarray(R), np.asarray(t), False, reason="test: no edges")
    monkeypatch.setattr(estimator_module, "refine_pose_with_edges", failing)
    from hdlr.perception.bop import iter_samples

    sample = next(iter_samples(fresh_set, load_masks=False))
    estimates = loop.estimate(sample.rgb, None, sample.K)
    assert any(e.detection_box is not None for e in estimates.values())
    for e in estimates.values():
        assert e.X_CO is None and (e.reason.startswith("not verified") or e.reason.startswith("no detection"))


def test_a_missed_object_with_a_prior_is_estimated_from_the_prior_only_when_the_edges_confirm_it(
        fresh_set, monkeypatch):
    from pydrake.math import RigidTransform, RollPitchYaw, RotationMatrix

    from hdlr.perception import detector as detector_module
    from hdlr.perception.bop import iter_samples
    from hdlr.scenario import load_scenario

    sample = next(s for s in iter_samples(fresh_set, load_masks=False) if 1 in s.obj_ids)
    k = sample.obj_ids.index(1)
    X_true = RigidTransform(RotationMatrix(sample.R_m2c[k]), sample.t_m2c_mm[k] / 1000.0)
    decode = detector_module.decode_detections
    monkeypatch.setattr(detector_module, "decode_detections",  # the detector misses the peg
                        lambda *a, **kw: [d for d in decode(*a, **kw) if d.obj_id != 1])
    config = load_scenario().perception.network
    config.depth_refine, config.threads = False, 1
    assert config.prior_only
    assert config.prior_box == ["peg"]
    off = X_true @ RigidTransform(RollPitchYaw(np.radians([1.0, -1.0, 0.0])), [0.004, -0.003, 0.005])
    far = X_true @ RigidTransform([0.15, 0.1, 0.0])
    # The prior's box stands in for the missed detection: the networks find the peg in it.
    boxed = PoseEstimatorPipeline.load_default(config=copy.deepcopy(config))
    peg = boxed.estimate(sample.rgb, None, sample.K, {1: off})[1]
    assert peg.ok and "prior-only" not in peg.source and peg.detection_score == config.prior_only_score, peg
    assert np.linalg.norm(peg.X_CO.translation() - X_true.translation()) < 0.006
    assert boxed.estimate(sample.rgb, None, sample.K, {1: far})[1].X_CO is None
    # Without it, the prior alone, when the edges confirm it.
    config.prior_box = []
    loop = PoseEstimatorPipeline.load_default(config=config)
    peg = loop.estimate(sample.rgb, None, sample.K, {1: off})[1]
    assert peg.ok and "prior-only" in peg.source and peg.from_prior, peg
    assert peg.edge_support >= config.min_verification
    assert np.linalg.norm(peg.X_CO.translation() - X_true.translation()) < 0.006
    assert peg.score <= config.prior_only_score
    # a prior far from the image's peg is not confirmed: no pose
    assert loop.estimate(sample.rgb, None, sample.K, {1: far})[1].X_CO is None
    config.prior_only = False
    assert loop.estimate(sample.rgb, None, sample.K, {1: off})[1].X_CO is None
