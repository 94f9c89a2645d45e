"""`hdlr dataset`: render a BOP-format synthetic training set (hdlr.experiments.dataset)."""

import argparse
import sys

from hdlr.perception.appearance import APPEARANCE_FAMILIES, RENDERERS
from hdlr.perception.sensor_model import SENSOR_PRESETS, SensorModelConfig, sensor_preset


def register(subparsers) -> argparse.ArgumentParser:
    parser = subparsers.add_parser(
        "dataset",
        help="render a BOP-format synthetic dataset of the peg and the slab",
        description="Render a BOP-format synthetic dataset (domain-randomised) with Drake.",
    )
    parser.add_argument("--out", required=True, help="output folder (must be empty unless --resume / --overwrite)")
    parser.add_argument("--images", type=int, required=True, help="number of images")
    parser.add_argument("--seed", type=int, default=0, help="seed: the same seed gives the same dataset")
    parser.add_argument("--workers", type=int, default=None, help="parallel local processes (default: CPUs, at most 4)")
    parser.add_argument("--ray-address", default=None,
                        help="run chunks as Ray tasks on this existing cluster ('host:port', 'ray://host:10001' "
                             "or 'auto'); --out must be storage every node can write")
    group = parser.add_mutually_exclusive_group()
    group.add_argument("--resume", action="store_true", help="keep finished chunks of an interrupted run")
    group.add_argument("--overwrite", action="store_true", help="delete an existing dataset in --out first")
    parser.add_argument("--width", type=int, default=1280,
                        help="image width (1280x720 and 640x480 are the camera's streams)")
    parser.add_argument("--height", type=int, default=720, help="image height")
    parser.add_argument("--images-per-chunk", type=int, default=50, help="images per scene folder / task")
    parser.add_argument("--retries", type=int, default=1, help="times a failed chunk is tried again")
    parser.add_argument("--no-progress", action="store_true", help="no progress bar")
    parser.add_argument("--approach-probability", type=float, default=None,
                        help="fraction of approach views: the slab right behind the peg tip, as while "
                             "aligning positions (default: DatasetConfig's)")
    parser.add_argument("--sensing", choices=SENSOR_PRESETS, default="realistic",
                        help="camera sensor model preset the images go through (docs/sensing.md; default realistic)")
    parser.add_argument("--sensor-config", default=None, metavar="YAML",
                        help="a SensorModelConfig YAML whose keys replace the --sensing preset's (yaml_load_typed: "
                             "an unknown key is an error)")
    parser.add_argument("--label-intrinsics", choices=("calibrated", "true"), default="calibrated",
                        help="cam_K of the annotations: each image's calibrated K (default; the true poses then "
                             "carry the calibration residual, as in the loop) or the true K (docs/dataset.md)")
    parser.add_argument("--appearance", choices=APPEARANCE_FAMILIES, default="train",
                        help="appearance family (docs/appearance.md): train (default) or unseen (other lights, "
                             "PBR aluminium slab, glossy peg, other textures, occluders; evaluation splits only)")
    parser.add_argument("--renderer", choices=RENDERERS, default="vtk",
                        help="Drake render engine: vtk (RenderEngineVtk, default) or gl (RenderEngineGl; a "
                             "virtual X display is started where DISPLAY is unset)")
    parser.set_defaults(func=run)
    return parser


def run(args) -> int:
    from hdlr.experiments.dataset import generate_dataset
    from hdlr.perception.dataset_config import DatasetConfig

    config = DatasetConfig(images=args.images, seed=args.seed, width=args.width, height=args.height,
                           images_per_chunk=args.images_per_chunk, sensing=args.sensing,
                           label_intrinsics=args.label_intrinsics, appearance=args.appearance,
                           renderer=args.renderer)
    if args.sensor_config is not None:
        from pydrake.common.yaml import yaml_load_typed

        config.sensor_model = yaml_load_typed(schema=SensorModelConfig, filename=args.sensor_config,
                                              defaults=sensor_preset(args.sensing))
    if args.approach_probability is not None:
        config.approach_probability = args.approach_probability
    report = generate_dataset(config, args.out, workers=args.workers, ray_address=args.ray_address,
                              resume=args.resume, overwrite=args.overwrite, retries=args.retries,
                              progress=not args.no_progress)
    rendered = sum(config.chunk_sizes()[i] for i in report.chunks_rendered)
    print(
        f"dataset: {args.out}: {report.chunks_total} chunks, {len(report.chunks_kept)} kept, "
        f"{len(report.chunks_rendered)} rendered ({rendered} images in {report.seconds:.1f} s, sensing "
        f"{config.sensing}{' + ' + args.sensor_config if args.sensor_config else ''}, appearance "
        f"{config.appearance}, renderer {config.renderer}), "
        f"{len(report.chunks_retried)} retried, {len(report.chunks_failed)} failed"
    )
    if report.chunks_failed:
        for chunk, error in sorted(report.chunks_failed.items()):
            print(f"dataset: chunk {chunk} failed: {error}", file=sys.stderr)
        print("dataset: run again with --resume to render the failed chunks", file=sys.stderr)
        return 1
    return 0
