"""`hdlr train` (hdlr.experiments.training) and `hdlr evaluate` end to end on a tiny rendered dataset (smoke: files,
resume, errors)."""

import csv
import json

import pytest

from hdlr.cli import main
from hdlr.experiments.dataset import generate_dataset
from hdlr.perception.dataset_config import DatasetConfig


@pytest.fixture(scope="module")
def tiny_dataset(tmp_path_factory):
    out = tmp_path_factory.mktemp("train_cmd") / "ds"
    generate_dataset(DatasetConfig(images=4, seed=21, width=320, height=240, images_per_chunk=4), out,
                     workers=1, progress=False)
    return out


@pytest.fixture(scope="module")
def trained(tiny_dataset, tmp_path_factory):
    out = tmp_path_factory.mktemp("weights")
    common = ["--dataset", str(tiny_dataset), "--out", str(out), "--epochs", "1", "--batch-size", "4"]
    assert main(["train", "detector", *common]) == 0
    for name in ("peg", "slab"):
        assert main(["train", "pose", "--object", name, "--bits", "10", *common]) == 0
    return out


def test_train_writes_weights_checkpoints_and_resumes(trained, tiny_dataset, capsys):
    for name in ("detector", "pose_peg", "pose_slab"):
        assert (trained / f"{name}.pt").is_file() and (trained / f"{name}.ckpt").is_file()
    assert main(["train", "pose", "--object", "peg", "--bits", "10", "--dataset", str(tiny_dataset),
                 "--out", str(trained), "--epochs", "2", "--batch-size", "4", "--resume"]) == 0
    assert "resumed at epoch 1" in capsys.readouterr().out
    history = json.loads((trained / "pose_peg_history.json").read_text())
    assert [h["epoch"] for h in history] == [1, 2]


def test_evaluate_writes_bop_csv_and_metrics(trained, tiny_dataset, tmp_path):
    out = tmp_path / "eval"
    assert main(["evaluate", "--dataset", str(tiny_dataset), "--out", str(out), "--weights", str(trained),
                 "--max-images", "2", "--depth-refine", "--threads", "1"]) == 0
    with open(out / "results.csv") as f:
        assert next(csv.reader(f)) == ["scene_id", "im_id", "obj_id", "score", "R", "t", "time"]
    metrics = json.loads((out / "metrics.json").read_text())
    assert metrics["depth_refine"] is True and "oracle" not in metrics["estimator"].replace("not the oracle", "")
    # What the split was rendered with (its dataset_config.json) and the mode, for side-by-side tables.
    assert metrics["sensing"] == DatasetConfig().sensing and metrics["mode"] == "RGB-D"
    assert metrics["images"] == 2 and metrics["dataset_seed"] == 21
    for name in ("peg", "slab"):
        m = metrics["objects"][name]
        assert m["targets"] == 2 and {"mssd_recall", "mspd_recall", "detection_ap50", "time_per_image_s"} <= set(m)


def test_evaluate_no_rgb_refine_scores_raw_pnp(trained, tiny_dataset, tmp_path):
    # The networks' PnP poses as they are (issue 12's raw-PnP stage): no pose goes through the edge refinement.
    out = tmp_path / "pnp"
    assert main(["evaluate", "--dataset", str(tiny_dataset), "--out", str(out), "--weights", str(trained),
                 "--max-images", "2", "--no-rgb-refine", "--threads", "1"]) == 0
    metrics = json.loads((out / "metrics.json").read_text())
    assert metrics["rgb_refine"] is False and metrics["depth_refine"] is False
    assert all(metrics["objects"][name]["edge_refined"] == 0 for name in ("peg", "slab"))


def test_evaluate_takes_the_detection_threshold(trained, tiny_dataset, tmp_path, capsys):
    # A threshold no detection reaches leaves every object undetected (evaluate gives no priors).
    out = tmp_path / "strict"
    assert main(["evaluate", "--dataset", str(tiny_dataset), "--out", str(out), "--weights", str(trained),
                 "--max-images", "1", "--detection-threshold", "0.999", "--threads", "1"]) == 0
    metrics = json.loads((out / "metrics.json").read_text())
    assert metrics["detection_threshold"] == 0.999
    assert all(metrics["objects"][name]["estimates"] == 0 for name in ("peg", "slab"))
    assert main(["evaluate", "--dataset", str(tiny_dataset), "--out", str(tmp_path / "bad"), "--weights",
                 str(trained), "--detection-threshold", "1.5"]) == 2
    assert "--detection-threshold" in capsys.readouterr().err


def test_bad_arguments_are_one_line_errors(tmp_path, capsys):
    assert main(["train", "pose", "--dataset", str(tmp_path), "--out", str(tmp_path / "o")]) == 2
    assert "--object" in capsys.readouterr().err
    assert main(["train", "detector", "--dataset", str(tmp_path / "none"), "--out", str(tmp_path / "o")]) == 2
    assert "hdlr dataset" in capsys.readouterr().err
    assert main(["evaluate", "--dataset", str(tmp_path), "--out", str(tmp_path / "o"), "--weights", str(tmp_path)]) == 2
    assert "detector.pt" in capsys.readouterr().err


def test_fine_tuning_from_weights_on_several_datasets(trained, tiny_dataset, tmp_path, capsys):
    import torch

    second = tmp_path / "ds2"
    generate_dataset(DatasetConfig(images=2, seed=22, width=320, height=240, images_per_chunk=2,
                                   approach_probability=1.0), second, workers=1, progress=False)
    out = tmp_path / "ft"
    assert main(["train", "detector", "--dataset", str(tiny_dataset), str(second), "--out", str(out),
                 "--epochs", "1", "--batch-size", "4", "--init", str(trained / "detector.pt")]) == 0
    log = capsys.readouterr().out
    assert "initialised from" in log and "5 training / 1 validation images" in log
    # One cache per dataset folder, and the weights moved from where they started.
    assert len(list(out.glob("detector_data_*.npz"))) == 2
    start = torch.load(trained / "detector.pt", weights_only=False)["state_dict"]
    tuned = torch.load(out / "detector.pt", weights_only=False)["state_dict"]
    assert any(not torch.equal(start[k], tuned[k]) for k in start if start[k].is_floating_point())
    assert main(["train", "detector", "--dataset", str(tiny_dataset), "--out", str(out), "--resume",
                 "--init", str(trained / "detector.pt")]) == 2
    assert "exclude each other" in capsys.readouterr().err
