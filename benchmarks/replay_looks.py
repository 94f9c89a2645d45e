"""Runs the networks' estimator on looks captured from closed-loop cases (benchmarks/capture_looks.py)
and grades each estimate against the recorded truth: an A/B of estimator settings on the same images.

Each capture file holds the case's scenario; the estimator is built as the loop builds it
(hdlr.diagrams.pipeline.network_config: the case's perception settings, the peg's nominal mount as
its prior with the widened gate), plus `--scenario-text` overrides. The loop's predicted priors
(the held peg's filtered pose, the slab's carried one) are replayed only with `--loop-priors`
(captures that recorded them); otherwise every look is graded as a first look.

    .venv/bin/python benchmarks/replay_looks.py LOOKS.npz... --out benchmarks/results/look_replays/NAME.json \
        [--scenario-text '{perception: {network: {unoccluded: []}}}'] [--rgb-only] [--loop-priors] [--held]

With `--held` the held peg's looks are refined on the earlier captured looks too (one kept per
`perception.network.held.interval_s`, as the loop's PoseEstimator keeps them); without it every
look is its own image's (the held refinement gets no earlier images).

Writes per-look rows (object, score, source, translation error along camera x / y / z in mm,
rotation error in degrees: for the peg the angle between the symmetry axes) and per-object
counts and medians, and prints them.
"""

from __future__ import annotations

import argparse
import json
import math
import time
from pathlib import Path

import numpy as np
from pydrake.math import RigidTransform

from hdlr.diagrams.pipeline import network_config
from hdlr.kinematics import direction_angle
from hdlr.perception.estimator import OBJECT_NAMES, PoseEstimatorPipeline
from hdlr.perception.held_refinement import keep_frame
from hdlr.scenario import load_scenario

# An estimate farther from the truth than this counts as wrong (mm): the peg-mount and track checks
# of the loop accept offsets of about this size.
WRONG_MM = 15.0


def case_scenario(capture, overrides: list[str]):
    texts = [str(t) for t in capture["scenario_text"]] + list(overrides)
    scenario = load_scenario(None, data=texts)
    case = str(capture["campaign_case"])
    if case:
        from hdlr.experiments.campaign import make_cases

        seed, number = (int(v) for v in case.split(":"))
        scenario = make_cases(scenario, number, seed)[number - 1]
    return scenario


def loop_priors(capture, i: int, priors: dict) -> dict:
    """The fixed priors joined (and overridden) by the ones the loop gave look i, as the loop does."""
    from hdlr.perception.priors import GatedPrior

    if "prior_X_CO1" not in capture:
        raise SystemExit("--loop-priors: this capture has no loop priors (captured before they were recorded)")
    out = dict(priors)
    for obj_id in (1, 2):
        pose = capture[f"prior_X_CO{obj_id}"][i]
        if not np.all(np.isfinite(pose)):
            continue
        gate = capture[f"prior_gate{obj_id}"][i]
        X = RigidTransform(pose)
        out[obj_id] = GatedPrior(X, float(gate[0]), float(gate[1])) if np.all(np.isfinite(gate)) else X
    return out


def replay(path: Path, overrides: list[str], rgb_only: bool, with_loop_priors: bool = False,
           held: bool = False) -> list[dict]:
    capture = np.load(path)
    scenario = case_scenario(capture, overrides)
    config, priors = network_config(scenario, RigidTransform(capture["X_CO1_nominal"]))
    if rgb_only:
        config.depth_refine = False
    estimator = PoseEstimatorPipeline.load_default(config=config)
    rows, frames = [], ()
    for i, t in enumerate(capture["t"]):
        depth = capture["depth"][i] if config.depth_refine else None
        start = time.perf_counter()
        look_priors = loop_priors(capture, i, priors) if with_loop_priors else priors
        earlier = {1: [frame for _, frame in frames]} if held else None
        out = estimator.estimate(capture["color"][i], depth, capture["K"], look_priors, earlier)
        seconds = time.perf_counter() - start
        if held and estimator.uses_earlier_images and out[1].ok:  # as the loop's PoseEstimator keeps them
            frames = keep_frame(frames, float(t), estimator.held_frame(1, capture["color"][i], capture["K"],
                                                                       out[1].X_CO), config.held)
        for obj_id, estimate in out.items():
            truth = RigidTransform(capture[f"X_CO{obj_id}"][i])
            row = dict(capture=path.name, t=float(t), phase=str(capture["phase"][i]), object=OBJECT_NAMES[obj_id],
                       seconds=seconds, score=float(estimate.score), source=estimate.source, reason=estimate.reason)
            if estimate.X_CO is not None:
                dt = 1000.0 * (estimate.X_CO.translation() - truth.translation())
                R, R_true = estimate.X_CO.rotation().matrix(), truth.rotation().matrix()
                row.update(dt_mm=[float(v) for v in dt], norm_mm=float(np.linalg.norm(dt)),
                           axis_deg=math.degrees(direction_angle(R[:, 2], R_true[:, 2])))
            rows.append(row)
    return rows


def summary(rows: list[dict]) -> dict:
    out = {}
    for name in OBJECT_NAMES.values():
        mine = [r for r in rows if r["object"] == name]
        posed = [r for r in mine if "norm_mm" in r]
        out[name] = dict(
            looks=len(mine), posed=len(posed), wrong=sum(r["norm_mm"] > WRONG_MM for r in posed),
            median_abs_mm=[float(np.median([abs(r["dt_mm"][k]) for r in posed])) if posed else math.nan
                           for k in range(3)],
            median_axis_deg=float(np.median([r["axis_deg"] for r in posed])) if posed else math.nan,
            mean_axis_deg=float(np.mean([r["axis_deg"] for r in posed])) if posed else math.nan,
            max_norm_mm=max((r["norm_mm"] for r in posed), default=math.nan))
    return out


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("captures", type=Path, nargs="+", help="npz files from benchmarks/capture_looks.py")
    parser.add_argument("--out", type=Path, required=True)
    parser.add_argument("--scenario-text", action="append", default=[], help="YAML overrides (repeatable)")
    parser.add_argument("--rgb-only", action="store_true", help="no depth refinement")
    parser.add_argument("--loop-priors", action="store_true", help="the priors the loop gave each look")
    parser.add_argument("--held", action="store_true",
                        help="refine the held peg on the earlier captured looks too, kept as the loop keeps them "
                             "(perception.network.held; RGB only)")
    args = parser.parse_args()
    rows = [row for path in args.captures
            for row in replay(path, args.scenario_text, args.rgb_only, args.loop_priors, args.held)]
    result = dict(captures=[str(p) for p in args.captures], scenario_text=args.scenario_text,
                  rgb_only=args.rgb_only, loop_priors=args.loop_priors, held=args.held, summary=summary(rows),
                  looks=rows)
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(result, indent=1) + "\n")
    for row in rows:
        err = f"{np.round(row['dt_mm'], 1)} mm, axis {row['axis_deg']:.2f} deg" if "dt_mm" in row else row["reason"]
        print(f"{row['capture']} t={row['t']:5.1f} {row['object']:4s} {row['score']:.3f} {row['source']:34s} {err}")
    print(json.dumps(result["summary"], indent=1))
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
