"""`hdlr train detector|pose`: train the detector or one object's pose network on BOP datasets.

Progress goes to stdout and `--out/<name>.log`, a checkpoint to `--out/<name>.ckpt` after every
epoch (`--resume` continues from it), the final weights to `--out/<name>.pt`; `--init` fine-tunes
from such a weights file. See hdlr.experiments.training.
"""

import argparse


def register(subparsers) -> argparse.ArgumentParser:
    parser = subparsers.add_parser(
        "train", help="train the detector or a pose network on a BOP dataset",
        description="Train the CenterNet-style detector or one object's ZebraPose-style pose network.",
    )
    parser.add_argument("network", choices=["detector", "pose"], help="what to train")
    parser.add_argument("--object", choices=["peg", "slab"], help="the pose network's object (pose only)")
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
    from hdlr.experiments.training import train_network
    from hdlr.perception.training import TrainingConfig

    config = TrainingConfig(epochs=args.epochs, batch_size=args.batch_size, learning_rate=args.learning_rate,
                            max_minutes=args.max_minutes, threads=args.threads, seed=args.seed)
    train_network(args.network, args.dataset, args.out, config, object_name=args.object, bits=args.bits,
                  resume=args.resume, init=args.init)
    return 0
