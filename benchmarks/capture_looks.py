"""Captures the frames the pose estimator reads in one closed-loop case, with the truth, for
looking into a campaign failure offline.

Runs one case of `hdlr run` (or `--campaign-case SEED:CASE` of `hdlr campaign --seed SEED`, as
benchmarks/bench_look_errors.py does) up to the last of `--times`, and at each time stores the
pose stream's rectified colour and depth images (what the estimator is given), its calibrated
intrinsics, the nominal-mount peg prior the estimator starts from, the priors the loop gives the
estimator at that time (the held peg's filtered pose with its gate, the slab's carried by the
kinematics; NaN where there is none), and the true camera-frame poses of the peg and the slab
(truth: evaluation side only). The case is stopped after the last capture.

    .venv/bin/python benchmarks/capture_looks.py --out /tmp/looks.npz --campaign-case 706:4 --times 1.0 3.0

benchmarks/replay_looks.py then runs the estimator on them (settings A/B) and grades it.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np
from bench_look_errors import TruthRecorder

from hdlr.experiments.positioning import run_case
from hdlr.scenario import load_scenario


class _Done(Exception):
    pass


class LookCapture(TruthRecorder):
    """Records the truth like TruthRecorder and grabs the pose stream's frames at given times."""

    def __init__(self, times):
        super().__init__()
        self.times = sorted(times)
        self.frames = []

    def __call__(self, context, status):
        super().__call__(context, status)
        if len(self.frames) >= len(self.times) or context.get_time() + 1e-9 < self.times[len(self.frames)]:
            return
        stream = self.pipeline.vision.pose_stream
        system = stream.rectifier
        sub = system.GetMyContextFromRoot(context)
        color = np.array(stream.color_output.Eval(sub).data)
        depth = np.array(stream.depth_output.Eval(sub).data)
        if color.size == 0:  # a dropped frame: the next one is captured instead
            return
        X_WC = self.X_WC[-1]
        estimator = self.pipeline.pose_estimator
        priors = estimator.current_priors(estimator.GetMyContextFromRoot(context))
        loop_priors = {}
        for obj_id in (1, 2):
            prior = priors.get(obj_id)
            pose = np.full((4, 4), np.nan) if prior is None else np.asarray(
                getattr(prior, "X_CO", prior).GetAsMatrix4())
            loop_priors[f"prior_X_CO{obj_id}"] = pose
            loop_priors[f"prior_gate{obj_id}"] = np.array(
                [getattr(prior, "gate_mm", np.nan), getattr(prior, "gate_deg", np.nan)])
        self.frames.append(dict(**loop_priors,
            t=context.get_time(), phase=status.phase, color=color[..., :3], depth=depth[..., 0],
            X_CO1=(X_WC.inverse() @ self.X_WO1[-1]).GetAsMatrix4(),
            X_CO2=(X_WC.inverse() @ self.X_WO2[-1]).GetAsMatrix4()))
        if len(self.frames) == len(self.times):
            raise _Done


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, required=True, help="npz to write")
    parser.add_argument("--times", type=float, nargs="+", required=True, help="simulated seconds")
    parser.add_argument("--scenario", type=Path, default=None)
    parser.add_argument("--scenario-text", action="append", default=[])
    parser.add_argument("--campaign-case", default=None, metavar="SEED:CASE")
    args = parser.parse_args()
    scenario = load_scenario(args.scenario, data=args.scenario_text)
    if args.campaign_case:
        from hdlr.experiments.campaign import make_cases

        seed, case = (int(v) for v in args.campaign_case.split(":"))
        scenario = make_cases(scenario, case, seed)[case - 1]
    capture = LookCapture(args.times)
    pipeline = []

    def bind(p):
        pipeline.append(p)
        capture.bind(p)

    try:
        run_case(scenario, montage=False, observer=capture, on_build=bind)
    except _Done:
        pass
    vision = pipeline[0].vision
    frames = capture.frames
    data = dict(K=np.asarray(vision.pose_stream.K), t=np.array([f["t"] for f in frames]),
                phase=np.array([f["phase"] for f in frames]),
                color=np.stack([f["color"] for f in frames]), depth=np.stack([f["depth"] for f in frames]),
                X_CO1=np.stack([f["X_CO1"] for f in frames]), X_CO2=np.stack([f["X_CO2"] for f in frames]),
                **{key: np.stack([f[key] for f in frames]) for key in ("prior_X_CO1", "prior_X_CO2",
                                                                       "prior_gate1", "prior_gate2")})
    data["X_CO1_nominal"] = pipeline[0].X_CO1_nominal.GetAsMatrix4()
    # The case, for benchmarks/replay_looks.py to build its estimator.
    data["scenario_text"] = np.array(args.scenario_text, dtype=str)
    data["campaign_case"] = np.array(args.campaign_case or "")
    args.out.parent.mkdir(parents=True, exist_ok=True)
    np.savez_compressed(args.out, **data)
    print(f"wrote {len(frames)} frames at t = {data['t']} to {args.out}")


if __name__ == "__main__":
    main()
