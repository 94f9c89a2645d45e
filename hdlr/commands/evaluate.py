"""`hdlr evaluate`: run the pose pipeline on a BOP dataset and score it (results CSV + metrics.json, which
names the split's sensing preset and the mode, RGB-only or RGB-D, so evaluations can be tabled side by side:
benchmarks/bench_perception.py --ablation)."""

import argparse
import json
from pathlib import Path


def register(subparsers) -> argparse.ArgumentParser:
    parser = subparsers.add_parser(
        "evaluate", help="evaluate the detector + pose estimators on a BOP dataset",
        description="Run one look per image of a BOP dataset, write results.csv (BOP format) and metrics.json.",
    )
    parser.add_argument("--dataset", required=True, help="BOP dataset folder (render a fresh one with `hdlr dataset`)")
    parser.add_argument("--out", required=True, help="output folder for results.csv and metrics.json")
    parser.add_argument("--split", default="train_pbr", help="split folder inside the dataset")
    parser.add_argument("--rgb-refine", action=argparse.BooleanOptionalAction, default=None,
                        help="refine the PnP poses on the image's edges (RGB only, before any depth refinement; "
                             "default: EstimatorConfig.rgb_refine)")
    parser.add_argument("--depth-refine", action="store_true", help="refine the RGB poses with the depth image")
    parser.add_argument("--depth-method", choices=["auto", "ray", "fit", "icp", "tilt", "none"], default="auto",
                        help="depth refinement for both objects: ray scaling only; then a plane (slab) / "
                             "cylinder (peg) fit; then point-to-plane ICP; the plane's normal only (tilt, "
                             "slab); none. auto (default): per object from --auto-methods")
    parser.add_argument("--auto-methods", default=None, metavar="PEG,SLAB",
                        help="the methods of --depth-method auto for the peg and the slab, e.g. 'icp,fit' "
                             "(the ideal world's best); default: DepthRefinementConfig.auto_methods "
                             "(none,fit)")
    parser.add_argument("--detection-candidates", type=int, default=None,
                        help="heatmap peaks tried per object while the pose is not verified "
                             "(default: EstimatorConfig.detection_candidates)")
    parser.add_argument("--detection-threshold", type=float, default=None,
                        help="the detector's score below which an object counts as not detected "
                             "(default: EstimatorConfig.detection_threshold)")
    parser.add_argument("--partner-bounds", action="store_true",
                        help="stop each edge sample's search halfway to the next model edge "
                             "(EdgeRefinementConfig.partner_bounds; off in the estimator by default)")
    parser.add_argument("--weights", default=None, help="weights folder (default: the shipped hdlr/models/weights)")
    parser.add_argument("--max-images", type=int, default=None, help="evaluate only the first N images")
    parser.add_argument("--threads", type=int, default=2, help="torch threads")
    parser.set_defaults(func=run)
    return parser


def run(args) -> int:
    from hdlr.experiments.dataset import CONFIG_FILE
    from hdlr.perception import bop
    from hdlr.perception.estimator import EstimatorConfig, PoseEstimatorPipeline
    from hdlr.perception.evaluation import evaluate_pipeline, pose_mode, sensing_of, write_results
    from hdlr.perception.weights import WEIGHTS_DIR

    config = EstimatorConfig(depth_refine=args.depth_refine, threads=args.threads)
    if args.rgb_refine is not None:
        config.rgb_refine = args.rgb_refine
    if args.partner_bounds:
        config.edges.partner_bounds = True
    config.depth.method = args.depth_method
    if args.detection_candidates is not None:
        config.detection_candidates = max(1, args.detection_candidates)
    if args.detection_threshold is not None:
        if not 0.0 < args.detection_threshold < 1.0:
            raise ValueError(f"--detection-threshold: a score in (0, 1), got {args.detection_threshold}")
        config.detection_threshold = args.detection_threshold
    if args.auto_methods:
        methods = [m.strip() for m in args.auto_methods.split(",")]
        if len(methods) != 2:
            raise SystemExit(f"--auto-methods: two methods, the peg's and the slab's, got {args.auto_methods!r}")
        config.depth.auto_methods = {"1": methods[0], "2": methods[1]}
    config.depth.validate()
    pipeline = PoseEstimatorPipeline.load(args.weights or WEIGHTS_DIR, config)
    result = evaluate_pipeline(pipeline, args.dataset, args.split, args.max_images,
                               progress=lambda m: print(f"evaluate: {m}", flush=True))
    config_path = Path(args.dataset) / CONFIG_FILE  # what the dataset generator rendered it with
    dataset_config = bop.read_json(config_path) if config_path.is_file() else {}
    extra = {"dataset": str(args.dataset), "split": args.split, "images": result.images,
             "sensing": sensing_of(dataset_config), "mode": pose_mode(config),
             "dataset_seed": dataset_config.get("seed"), "weights": str(args.weights or WEIGHTS_DIR),
             "rgb_refine": config.rgb_refine, "depth_refine": args.depth_refine,
             "partner_bounds": config.edges.partner_bounds,
             "detection_candidates": config.detection_candidates,
             "detection_threshold": config.detection_threshold,
             "depth_method": args.depth_method if args.depth_refine else None,
             "depth_auto_methods": dict(config.depth.auto_methods)
             if args.depth_refine and args.depth_method == "auto" else None,
             "estimator": "zebrapose-cpu (not the oracle)"}
    csv_path, metrics_path = write_results(result, args.out, extra)
    for name, m in result.metrics.items():
        print(f"evaluate: {name}: " + json.dumps({k: v for k, v in m.items() if not k.endswith("per_threshold")}))
    print(f"evaluate: {extra['mode']} on {extra['images']} images of sensing {extra['sensing']}; "
          f"wrote {csv_path} and {metrics_path}")
    return 0
