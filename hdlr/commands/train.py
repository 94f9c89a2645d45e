"""`hdlr train detector|pose`: train the detector or one object's pose network on a BOP dataset.

Progress goes to stdout, a checkpoint (model, optimiser, epoch, elapsed time) is written to
`--out/<name>.ckpt` after every epoch and `--resume` continues from it; the final weights (fp16,
with their configs) are `--out/<name>.pt`, the file `hdlr.perception.estimator` loads. `--init` starts
from such a weights file (e.g. the shipped one) with a fresh optimiser and schedule: fine-tuning.
Several `--dataset` folders are used together (each one's crops are cached separately in `--out`).
"""

import argparse
import json
import math
import sys
import time
from dataclasses import asdict
from pathlib import Path

OBJECTS = {"peg": 1, "slab": 2}


def register(subparsers) -> argparse.ArgumentParser:
    parser = subparsers.add_parser(
        "train", help="train the detector or a pose network on a BOP dataset",
        description="Train the CenterNet-style detector or one object's ZebraPose-style pose network.",
    )
    parser.add_argument("network", choices=["detector", "pose"], help="what to train")
    parser.add_argument("--object", choices=sorted(OBJECTS), help="the pose network's object (pose only)")
    parser.add_argument("--dataset", required=True, nargs="+",
                        help="BOP dataset folder(s) made by `hdlr dataset`, used together")
    parser.add_argument("--out", required=True, help="folder for the cache, checkpoints, log and weights")
    parser.add_argument("--epochs", type=int, default=30, help="epochs (the time limit may stop earlier)")
    parser.add_argument("--max-minutes", type=float, default=45.0, help="training time limit in minutes")
    parser.add_argument("--batch-size", type=int, default=32)
    parser.add_argument("--learning-rate", type=float, default=2e-3)
    parser.add_argument("--bits", type=int, default=12, help="surface code bits (pose only, >= 10)")
    parser.add_argument("--threads", type=int, default=1, help="torch threads (the machine is shared)")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--resume", action="store_true", help="continue from --out/<name>.ckpt")
    parser.add_argument("--init", default=None,
                        help="start from this weights file (.pt written by hdlr train; fine-tuning)")
    parser.set_defaults(func=run)
    return parser


def run(args) -> int:
    import torch

    from hdlr.perception.training import TrainingConfig

    if args.network == "pose" and not args.object:
        raise ValueError("train: pose needs --object peg|slab")
    args.dataset = [args.dataset] if isinstance(args.dataset, str) else list(args.dataset)
    for folder in args.dataset:
        if not Path(folder).is_dir():
            raise FileNotFoundError(f"train: dataset folder {folder} does not exist (make one with `hdlr dataset`)")
    if args.init and args.resume:
        raise ValueError("train: --init and --resume exclude each other")
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    torch.set_num_threads(max(1, args.threads))
    torch.manual_seed(args.seed)
    config = TrainingConfig(
        epochs=args.epochs, batch_size=args.batch_size, learning_rate=args.learning_rate,
        max_minutes=args.max_minutes, threads=args.threads, seed=args.seed,
    )
    name = "detector" if args.network == "detector" else f"pose_{args.object}"
    log_file = open(out / f"{name}.log", "a")

    def log(message):
        line = f"[{time.strftime('%H:%M:%S')}] {name}: {message}"
        print(line, flush=True)
        log_file.write(line + "\n")
        log_file.flush()

    log(f"command: hdlr train {' '.join(sys.argv[2:]) if len(sys.argv) > 2 else args.network}")
    if args.network == "detector":
        setup = _detector_setup(args, out, config, log)
    else:
        setup = _pose_setup(args, out, config, log)
    return _train(setup, args, out, name, config, log)


def _detector_setup(args, out, config, log):
    from hdlr.perception.detector import DetectorConfig, detector_loss, make_detector
    from hdlr.perception.training import detector_batches, load_or_prepare, prepare_detector_data, split_indices

    net_config = DetectorConfig()
    data = _prepare_all(args.dataset, out, "detector_data", load_or_prepare,
                        lambda folder: prepare_detector_data(folder, net_config.obj_ids, net_config.focal_px, log))
    train_idx, val_idx = split_indices(len(data["image"]), config.validation_fraction, config.seed)
    log(f"{len(train_idx)} training / {len(val_idx)} validation images of {data['image'].shape[1:3]}")
    return {
        "model": make_detector(net_config), "net_config": net_config, "loss": lambda o, *t: detector_loss(o, *t),
        "batches": lambda idx, gen, aug: detector_batches(data, idx, config.batch_size, net_config, gen, aug),
        "train_idx": train_idx, "val_idx": val_idx, "extra": {"kind": "detector"},
    }


def _pose_setup(args, out, config, log):
    import numpy as np

    from hdlr.perception import bop
    from hdlr.perception.pose_network import PoseNetworkConfig, make_pose_network, zebrapose_loss
    from hdlr.perception.surface_codes import SurfaceCodeConfig, build_surface_codes
    from hdlr.perception.training import load_or_prepare, pose_batches, prepare_pose_data, split_indices

    obj_id = OBJECTS[args.object]
    code_config = SurfaceCodeConfig(bits=args.bits)
    vertices, faces = bop.load_model(args.dataset[0], obj_id)
    codes = build_surface_codes(vertices, faces, code_config)
    net_config = PoseNetworkConfig(bits=args.bits)
    data = _prepare_all(
        args.dataset, out, f"pose_{args.object}_b{args.bits}_data", load_or_prepare,
        lambda folder: prepare_pose_data(folder, obj_id, codes, net_config.crop_size, net_config.output_size, config, log),
        index_key="image_index")
    images = np.unique(data["image_index"])
    train_img, val_img = split_indices(len(images), config.validation_fraction, config.seed)
    val_set = set(images[val_img].tolist())
    is_val = np.array([i in val_set for i in data["image_index"]])
    train_idx, val_idx = np.flatnonzero(~is_val), np.flatnonzero(is_val)
    log(f"{len(train_idx)} training / {len(val_idx)} validation crops, {args.bits} bits")
    info = bop.load_models_info(args.dataset[0])[obj_id]
    return {
        "model": make_pose_network(net_config), "net_config": net_config,
        "loss": lambda o, *t: zebrapose_loss(*o, *t),
        "batches": lambda idx, gen, aug: pose_batches(data, idx, config.batch_size, args.bits, gen, aug),
        "train_idx": train_idx, "val_idx": val_idx,
        "extra": {"kind": "pose", "obj_id": obj_id, "code_config": asdict(code_config),
                  "leaf_centroids": codes.leaf_centroids.astype(np.float32), "model_info": info},
    }


def _train(setup, args, out, name, config, log) -> int:
    import numpy as np
    import torch

    from hdlr.perception.training import evaluate, train_one_epoch

    model = setup["model"]
    optimizer = torch.optim.AdamW(model.parameters(), lr=config.learning_rate, weight_decay=config.weight_decay)
    steps_per_epoch = math.ceil(len(setup["train_idx"]) / config.batch_size)
    total_steps = steps_per_epoch * config.epochs
    state = {"epoch": 0, "step": 0, "elapsed": 0.0, "history": []}
    ckpt_path = out / f"{name}.ckpt"
    if args.resume:
        if not ckpt_path.is_file():
            raise FileNotFoundError(f"train: --resume but no checkpoint {ckpt_path}")
        ckpt = torch.load(ckpt_path, map_location="cpu", weights_only=False)
        model.load_state_dict(ckpt["model"])
        optimizer.load_state_dict(ckpt["optimizer"])
        state = ckpt["state"]
        log(f"resumed at epoch {state['epoch']}, {state['elapsed'] / 60:.1f} min trained")
    elif args.init:
        from hdlr.perception.weights import load_weights

        payload = load_weights(Path(args.init))
        if payload.get("network_config") != asdict(setup["net_config"]):
            raise ValueError(f"train: --init {args.init} has network config {payload.get('network_config')}, "
                             f"this training builds {asdict(setup['net_config'])}")
        model.load_state_dict({k: v.float() if v.is_floating_point() else v
                               for k, v in payload["state_dict"].items()})
        log(f"initialised from {args.init} ({payload.get('training', {}).get('epochs', '?')} epochs trained)")
    budget = config.max_minutes * 60.0
    start = time.monotonic() - state["elapsed"]

    def set_lr():
        state["step"] += 1
        fraction = min(1.0, max(state["step"] / total_steps, (time.monotonic() - start) / budget))
        warm = min(1.0, state["step"] / 100)
        for group in optimizer.param_groups:
            group["lr"] = config.learning_rate * warm * (0.02 + 0.98 * 0.5 * (1 + math.cos(math.pi * fraction)))

    params = sum(p.numel() for p in model.parameters())
    log(f"{params / 1e6:.2f} M parameters, {steps_per_epoch} steps per epoch, budget {config.max_minutes} min")
    while state["epoch"] < config.epochs and time.monotonic() - start < budget:
        generator = np.random.default_rng([config.seed, state["epoch"]])
        t0 = time.monotonic()
        train = train_one_epoch(model, setup["loss"], setup["batches"](setup["train_idx"], generator, True),
                                optimizer, set_lr, log=log, deadline=start + budget)
        val = evaluate(model, setup["loss"], setup["batches"](setup["val_idx"], generator, False))
        state["epoch"] += 1
        state["elapsed"] = time.monotonic() - start
        state["history"].append({"epoch": state["epoch"], "train": train, "val": val})
        log(f"epoch {state['epoch']}/{config.epochs} ({time.monotonic() - t0:.0f} s, {state['elapsed'] / 60:.1f} min) "
            f"train {_fmt(train)} | val {_fmt(val)}")
        torch.save({"model": model.state_dict(), "optimizer": optimizer.state_dict(), "state": state},
                   ckpt_path.with_suffix(".ckpt.tmp"))
        ckpt_path.with_suffix(".ckpt.tmp").replace(ckpt_path)
        _save_weights(out / f"{name}.pt", model, setup, state, config)
    log(f"done: {state['epoch']} epochs in {state['elapsed'] / 60:.1f} min -> {out / (name + '.pt')}")
    (out / f"{name}_history.json").write_text(json.dumps(state["history"], indent=1))
    return 0


def _prepare_all(folders, out, stem, load_or_prepare, prepare, index_key=None) -> dict:
    """The prepared arrays of every dataset folder (each cached as <stem>[_<folder>].npz in
    `out`), concatenated; `index_key` (image numbers) is offset so images stay distinct."""
    import numpy as np

    parts = []
    for i, folder in enumerate(folders):
        name = stem if i == 0 and len(folders) == 1 else f"{stem}_{Path(folder).resolve().name}"
        parts.append(load_or_prepare(out / f"{name}.npz", lambda folder=folder: prepare(folder)))
    if len(parts) == 1:
        return parts[0]
    offset = 0
    for part in parts:
        if index_key is not None:
            part[index_key] = part[index_key] + offset
            offset = int(part[index_key].max()) + 1
    return {key: np.concatenate([part[key] for part in parts]) for key in parts[0]}


def _save_weights(path, model, setup, state, config):
    import torch

    half = {k: (v.half() if v.is_floating_point() else v) for k, v in model.state_dict().items()}
    payload = {"format": "hdlr-weights-1", "network_config": asdict(setup["net_config"]), "state_dict": half,
               "training": {"epochs": state["epoch"], "minutes": state["elapsed"] / 60, **asdict(config)},
               **setup["extra"]}
    tmp = Path(str(path) + ".tmp")
    torch.save(payload, tmp)
    tmp.replace(path)


def _fmt(values: dict) -> str:
    return " ".join(f"{k}={v:.4f}" for k, v in values.items())


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(prog="hdlr")
    register(parser.add_subparsers(dest="command", required=True))
    args = parser.parse_args(["train", *(argv if argv is not None else sys.argv[1:])])
    return args.func(args)


if __name__ == "__main__":
    sys.exit(main())
