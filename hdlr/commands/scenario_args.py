"""The scenario options every simulating command takes: a file, YAML overrides, and shorthands."""

import argparse

from hdlr.perception.appearance import APPEARANCE_FAMILIES, RENDERERS
from hdlr.perception.sensor_model import SENSOR_PRESETS
from hdlr.scenario import Scenario, load_scenario


def add_scenario_arguments(parser: argparse.ArgumentParser, *, task: bool = False) -> None:
    """``--scenario FILE``, ``--scenario-text YAML`` (repeatable, applied in order) and the
    ``--sensing``, ``--renderer`` and ``--appearance`` shorthands; with `task`, also the ``--hole``,
    ``--estimator``, ``--odometry`` and ``--rgb-only`` shorthands of the vision-based positioning task."""
    parser.add_argument("--scenario", default=None,
                        help="scenario YAML (default: hdlr/scenarios/default.yaml)")
    parser.add_argument("--scenario-text", action="append", default=[], metavar="YAML",
                        help="YAML applied on top of the scenario, e.g. "
                             "'{sequencer: {hole_index: 2}}' (repeatable)")
    parser.add_argument("--sensing", choices=SENSOR_PRESETS, default=None,
                        help="sensing.preset: the cameras' sensor models and mounting error "
                             "(docs/sensing.md; the scenario's default is realistic)")
    parser.add_argument("--renderer", choices=RENDERERS, default=None,
                        help="scene.renderer: the Drake render engine, vtk (default) or gl (a virtual X "
                             "display is started where DISPLAY is unset)")
    parser.add_argument("--appearance", choices=APPEARANCE_FAMILIES, default=None,
                        help="scene.appearance: train (default) or unseen (evaluation: other lights, "
                             "materials, textures and occluders, docs/appearance.md)")
    if task:
        parser.add_argument("--hole", type=int, default=None,
                            help="hole index k (sequencer.hole_index)")
        parser.add_argument("--estimator", choices=("auto", "oracle", "network"), default=None,
                            help="perception.estimator: network (the trained networks), oracle "
                                 "(truth + noise, labelled), auto (network if present)")
        parser.add_argument("--odometry", choices=("visual", "oracle"), default=None,
                            help="perception.odometry: visual (VisualOdometry) or oracle (truth "
                                 "+ noise, labelled)")
        parser.add_argument("--rgb-only", action="store_true",
                            help="pose estimation from colour alone, the paper's mode "
                                 "(perception.network.depth_refine: false; the odometry still reads depth)")


def scenario_from_args(args: argparse.Namespace) -> Scenario:
    """The scenario the options describe; the shorthands are applied last."""
    overrides = list(args.scenario_text)
    if getattr(args, "hole", None) is not None:
        overrides.append(f"sequencer: {{hole_index: {int(args.hole)}}}")
    if getattr(args, "estimator", None) is not None:
        overrides.append(f"perception: {{estimator: {args.estimator}}}")
    if getattr(args, "odometry", None) is not None:
        overrides.append(f"perception: {{odometry: {args.odometry}}}")
    if getattr(args, "sensing", None) is not None:
        overrides.append(f"sensing: {{preset: {args.sensing}}}")
    if getattr(args, "renderer", None) is not None:
        overrides.append(f"scene: {{renderer: {args.renderer}}}")
    if getattr(args, "appearance", None) is not None:
        overrides.append(f"scene: {{appearance: {args.appearance}}}")
    if getattr(args, "rgb_only", False):
        overrides.append("perception: {network: {depth_refine: false}}")
    return load_scenario(args.scenario, data=overrides)
