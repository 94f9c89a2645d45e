"""Training the detector or one object's pose network on BOP datasets (`hdlr train`).

The steps are the pure functions of hdlr.perception.training (prepare the arrays, draw batches,
`train_one_epoch`, `evaluate`); this driver chains them: data cached per dataset folder, a
checkpoint (model, optimiser, epoch, elapsed time) after every epoch that `resume` continues,
`init` starting from a weights file with a fresh optimiser and schedule (fine-tuning), and the
final weights (fp16, with their configs) in `out/<name>.pt`, the file hdlr.perception.weights loads.
"""

import json
import math
import time
from dataclasses import asdict, dataclass
from pathlib import Path

from hdlr.perception.training import TrainingConfig

OBJECTS = {"peg": 1, "slab": 2}


@dataclass
class _Setup:
    """One network's training problem."""

    model: object
    net_config: object
    loss: object  # loss(outputs, *targets) -> (loss, parts)
    batches: object  # batches(indices, generator, augment) -> iterator
    train_idx: object
    val_idx: object
    payload: dict  # written next to the weights: what the estimator needs to use them


def train_network(network: str, datasets, out, config: TrainingConfig, object_name: str | None = None,
                  bits: int = 12, resume: bool = False, init=None) -> Path:
    """Trains `network` ("detector" or "pose" of `object_name`) on the `datasets` folders (used
    together) and returns the weights file; progress goes to stdout and out/<name>.log."""
    import torch

    if network not in ("detector", "pose"):
        raise ValueError(f"train: network must be detector or pose, got {network!r}")
    if network == "pose" and object_name not in OBJECTS:
        raise ValueError(f"train: pose needs --object {'|'.join(sorted(OBJECTS))}")
    datasets = [Path(folder) for folder in ([datasets] if isinstance(datasets, (str, Path)) else datasets)]
    for folder in datasets:
        if not folder.is_dir():
            raise FileNotFoundError(f"train: dataset folder {folder} does not exist (make one with `hdlr dataset`)")
        refuse_unseen_appearance(folder)
    if init and resume:
        raise ValueError("train: --init and --resume exclude each other")
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    torch.set_num_threads(max(1, config.threads))
    torch.manual_seed(config.seed)
    name = "detector" if network == "detector" else f"pose_{object_name}"
    with open(out / f"{name}.log", "a") as log_file:
        def log(message):
            line = f"[{time.strftime('%H:%M:%S')}] {name}: {message}"
            print(line, flush=True)
            log_file.write(line + "\n")
            log_file.flush()

        log(f"train {network}{' ' + object_name if object_name else ''} on {', '.join(map(str, datasets))}"
            f"{' (resume)' if resume else ''}{f' from {init}' if init else ''}: {asdict(config)}")
        if network == "detector":
            setup = _detector_setup(datasets, out, config, log)
        else:
            setup = _pose_setup(datasets, out, object_name, bits, config, log)
        return _train(setup, out, name, config, resume, init, log)


def refuse_unseen_appearance(folder: Path) -> None:
    """The unseen appearance family is for evaluation only (docs/appearance.md): a dataset rendered
    in it (its dataset_config.json says so) is refused as training data."""
    record = Path(folder) / "dataset_config.json"
    appearance = json.loads(record.read_text()).get("appearance", "train") if record.is_file() else "train"
    if appearance != "train":
        raise ValueError(f"train: {folder} was rendered in the {appearance!r} appearance family, which is for "
                         f"evaluation only; train on datasets of the 'train' family")


def _detector_setup(datasets, out, config, log) -> _Setup:
    from hdlr.perception.detector import DetectorConfig, detector_loss, make_detector
    from hdlr.perception.training import detector_batches, prepare_detector_data, split_indices

    net_config = DetectorConfig()
    data = _prepare_all(datasets, out, "detector_data",
                        lambda folder: prepare_detector_data(folder, net_config.obj_ids, net_config.focal_px, log))
    train_idx, val_idx = split_indices(len(data["image"]), config.validation_fraction, config.seed)
    log(f"{len(train_idx)} training / {len(val_idx)} validation images of {data['image'].shape[1:3]}")
    return _Setup(
        make_detector(net_config), net_config, lambda o, *t: detector_loss(o, *t),
        lambda idx, gen, aug: detector_batches(data, idx, config.batch_size, net_config, gen, aug),
        train_idx, val_idx, {"kind": "detector"},
    )


def _pose_setup(datasets, out, object_name, bits, config, log) -> _Setup:
    import numpy as np

    from hdlr.perception import bop
    from hdlr.perception.pose_network import PoseNetworkConfig, make_pose_network, zebrapose_loss
    from hdlr.perception.surface_codes import SurfaceCodeConfig, build_surface_codes
    from hdlr.perception.training import pose_batches, prepare_pose_data, split_indices

    obj_id = OBJECTS[object_name]
    code_config = SurfaceCodeConfig(bits=bits)
    codes = build_surface_codes(*bop.load_model(datasets[0], obj_id), code_config)
    net_config = PoseNetworkConfig(bits=bits)
    data = _prepare_all(
        datasets, out, f"pose_{object_name}_b{bits}_data",
        lambda folder: prepare_pose_data(folder, obj_id, codes, net_config.crop_size, net_config.output_size,
                                         config, log),
        index_key="image_index")
    # Split by image, not by crop: an image's crops are either all training or all validation.
    images = np.unique(data["image_index"])
    _, val_img = split_indices(len(images), config.validation_fraction, config.seed)
    is_val = np.isin(data["image_index"], images[val_img])
    train_idx, val_idx = np.flatnonzero(~is_val), np.flatnonzero(is_val)
    log(f"{len(train_idx)} training / {len(val_idx)} validation crops, {bits} bits")
    payload = {"kind": "pose", "obj_id": obj_id, "code_config": asdict(code_config),
               "leaf_centroids": codes.leaf_centroids.astype(np.float32),
               "model_info": bop.load_models_info(datasets[0])[obj_id]}
    return _Setup(
        make_pose_network(net_config), net_config, lambda o, *t: zebrapose_loss(*o, *t),
        lambda idx, gen, aug: pose_batches(data, idx, config.batch_size, bits, gen, aug),
        train_idx, val_idx, payload,
    )


def _train(setup: _Setup, out: Path, name: str, config: TrainingConfig, resume: bool, init, log) -> Path:
    import numpy as np
    import torch

    from hdlr.perception.training import evaluate, train_one_epoch

    model = setup.model
    optimizer = torch.optim.AdamW(model.parameters(), lr=config.learning_rate, weight_decay=config.weight_decay)
    steps_per_epoch = math.ceil(len(setup.train_idx) / config.batch_size)
    total_steps = steps_per_epoch * config.epochs
    state = {"epoch": 0, "step": 0, "elapsed": 0.0, "history": []}
    ckpt_path = out / f"{name}.ckpt"
    if resume:
        if not ckpt_path.is_file():
            raise FileNotFoundError(f"train: --resume but no checkpoint {ckpt_path}")
        ckpt = torch.load(ckpt_path, map_location="cpu", weights_only=False)
        model.load_state_dict(ckpt["model"])
        optimizer.load_state_dict(ckpt["optimizer"])
        state = ckpt["state"]
        log(f"resumed at epoch {state['epoch']}, {state['elapsed'] / 60:.1f} min trained")
    elif init:
        from hdlr.perception.weights import load_weights

        payload = load_weights(Path(init))
        if payload.get("network_config") != asdict(setup.net_config):
            raise ValueError(f"train: --init {init} has network config {payload.get('network_config')}, "
                             f"this training builds {asdict(setup.net_config)}")
        model.load_state_dict({k: v.float() if v.is_floating_point() else v
                               for k, v in payload["state_dict"].items()})
        log(f"initialised from {init} ({payload.get('training', {}).get('epochs', '?')} epochs trained)")
    budget = config.max_minutes * 60.0
    start = time.monotonic() - state["elapsed"]

    def set_lr():
        # Linear warm-up over 100 steps, then cosine down to 2 %, following whichever of the
        # epochs or the time budget runs out first.
        state["step"] += 1
        fraction = min(1.0, max(state["step"] / total_steps, (time.monotonic() - start) / budget))
        warm = min(1.0, state["step"] / 100)
        for group in optimizer.param_groups:
            group["lr"] = config.learning_rate * warm * (0.02 + 0.98 * 0.5 * (1 + math.cos(math.pi * fraction)))

    params = sum(p.numel() for p in model.parameters())
    log(f"{params / 1e6:.2f} M parameters, {steps_per_epoch} steps per epoch, budget {config.max_minutes} min")
    weights_path = out / f"{name}.pt"
    while state["epoch"] < config.epochs and time.monotonic() - start < budget:
        generator = np.random.default_rng([config.seed, state["epoch"]])
        t0 = time.monotonic()
        train = train_one_epoch(model, setup.loss, setup.batches(setup.train_idx, generator, True),
                                optimizer, set_lr, log=log, deadline=start + budget)
        val = evaluate(model, setup.loss, setup.batches(setup.val_idx, generator, False))
        state["epoch"] += 1
        state["elapsed"] = time.monotonic() - start
        state["history"].append({"epoch": state["epoch"], "train": train, "val": val})
        log(f"epoch {state['epoch']}/{config.epochs} ({time.monotonic() - t0:.0f} s, {state['elapsed'] / 60:.1f} min) "
            f"train {_fmt(train)} | val {_fmt(val)}")
        torch.save({"model": model.state_dict(), "optimizer": optimizer.state_dict(), "state": state},
                   ckpt_path.with_suffix(".ckpt.tmp"))
        ckpt_path.with_suffix(".ckpt.tmp").replace(ckpt_path)
        _save_weights(weights_path, model, setup, state, config)
    log(f"done: {state['epoch']} epochs in {state['elapsed'] / 60:.1f} min -> {weights_path}")
    (out / f"{name}_history.json").write_text(json.dumps(state["history"], indent=1))
    return weights_path


def _prepare_all(folders, out, stem, prepare, index_key=None) -> dict:
    """The prepared arrays of every dataset folder (each cached as <stem>[_<folder>].npz in
    `out`), concatenated; `index_key` (image numbers) is offset so images stay distinct."""
    import numpy as np

    from hdlr.perception.training import load_or_prepare

    parts = []
    for folder in folders:
        name = stem if len(folders) == 1 else f"{stem}_{Path(folder).resolve().name}"
        parts.append(load_or_prepare(out / f"{name}.npz", lambda folder=folder: prepare(folder)))
    if len(parts) == 1:
        return parts[0]
    offset = 0
    for part in parts:
        if index_key is not None:
            part[index_key] = part[index_key] + offset
            offset = int(part[index_key].max()) + 1
    from hdlr.perception.training import stack_padded

    return {key: (stack_padded([image for part in parts for image in part[key]]) if key == "image"
                  else np.concatenate([part[key] for part in parts])) for key in parts[0]}


def _save_weights(path: Path, model, setup: _Setup, state: dict, config: TrainingConfig) -> None:
    import torch

    half = {k: (v.half() if v.is_floating_point() else v) for k, v in model.state_dict().items()}
    payload = {"format": "hdlr-weights-1", "network_config": asdict(setup.net_config), "state_dict": half,
               "training": {"epochs": state["epoch"], "minutes": state["elapsed"] / 60, **asdict(config)},
               **setup.payload}
    tmp = Path(str(path) + ".tmp")
    torch.save(payload, tmp)
    tmp.replace(path)


def _fmt(values: dict) -> str:
    return " ".join(f"{k}={v:.4f}" for k, v in values.items())
