"""The shipped network weights: where they live, how `hdlr train` writes them, how they load.

A missing, corrupt or mismatched file is a `WeightsError` that names the file and the command
that trains it; nothing downloads weights.
"""

from pathlib import Path

WEIGHTS_DIR = Path(__file__).resolve().parents[1] / "models" / "weights"
TRAIN_COMMANDS = {
    "detector.pt": "hdlr train detector --dataset DIR --out DIR",
    "pose_peg.pt": "hdlr train pose --object peg --dataset DIR --out DIR",
    "pose_slab.pt": "hdlr train pose --object slab --dataset DIR --out DIR",
}


class WeightsError(RuntimeError):
    """Weights are missing or unreadable; the message names the file and the command that trains it."""


def load_weights(path: Path) -> dict:
    """The payload written by `hdlr train`, or WeightsError naming the file and the training command."""
    import torch

    path = Path(path)
    command = TRAIN_COMMANDS.get(path.name, "hdlr train ...")
    if not path.is_file():
        raise WeightsError(f"weights file {path} is missing; train it with `{command}` "
                           "(see hdlr/models/weights/README.md)")
    try:
        payload = torch.load(path, map_location="cpu", weights_only=False)
    except Exception as error:  # noqa: BLE001 - any unpickling failure means a corrupt file
        raise WeightsError(f"weights file {path} is corrupt ({type(error).__name__}: {error}); "
                           f"retrain it with `{command}`") from None
    if not isinstance(payload, dict) or payload.get("format") != "hdlr-weights-1" or "state_dict" not in payload:
        raise WeightsError(f"weights file {path} is not an hdlr weights file; retrain it with `{command}`")
    return payload


def build_network(payload: dict, path: Path):
    """The detector or pose network a weights payload describes, weights loaded, in eval mode."""
    from hdlr.perception.detector import DetectorConfig, make_detector
    from hdlr.perception.pose_network import PoseNetworkConfig, make_pose_network

    if payload.get("kind") == "detector":
        model = make_detector(DetectorConfig(**payload["network_config"]))
    else:
        model = make_pose_network(PoseNetworkConfig(**payload["network_config"]))
    try:
        model.load_state_dict({k: v.float() if v.is_floating_point() else v for k, v in payload["state_dict"].items()})
    except RuntimeError as error:
        raise WeightsError(f"weights file {path} does not fit its network ({error}); retrain it with "
                           f"`{TRAIN_COMMANDS.get(Path(path).name, 'hdlr train ...')}`") from None
    return fuse_batch_norms(model.eval())


def fuse_batch_norms(model):
    """Folds every BatchNorm that follows a convolution into it (inference only: same outputs, faster)."""
    from torch import nn
    from torch.nn.utils.fusion import fuse_conv_bn_eval

    for module in model.modules():
        if isinstance(module, nn.Sequential):
            layers = list(module)
            for i in range(len(layers) - 1):
                if isinstance(layers[i], nn.Conv2d) and isinstance(layers[i + 1], nn.BatchNorm2d):
                    module[i] = fuse_conv_bn_eval(layers[i], layers[i + 1])
                    module[i + 1] = nn.Identity()
    return model
