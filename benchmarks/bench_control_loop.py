"""Realtime factor of the crane control diagram (no camera) over 30 s of simulated time.

The crane runs a sequence of point-to-point moves (the default move, then back, then a
sideways move) so that the trajectory, the resolved-rate loop and the hydraulics all work.
Writes benchmarks/results/bench_control_loop.json.

    .venv/bin/python benchmarks/bench_control_loop.py [--sim-time 30] [--repeats 3]
"""

import argparse
import json
import os
import platform
import time
from pathlib import Path

import numpy as np
from pydrake.math import RigidTransform, RotationMatrix

from hdlr.diagrams.crane_control import make_control_diagram
from hdlr.experiments.simulate import initial_configuration, simulate
from hdlr.scenario import load_scenario


def run_once(scenario, sim_time):
    """(realtime factor on the wall clock, on the CPU clock) of one run through the harness."""
    diagram, control = make_control_diagram(scenario)
    X0 = control.station.kinematics.X_BT(initial_configuration(scenario, control.station))
    goals = [
        RigidTransform(X0.rotation() @ RotationMatrix.MakeZRotation(np.radians(10)),
                       X0.translation() + [0.3, 0.0, -0.2]),
        X0,
        RigidTransform(X0.rotation(), X0.translation() + [0.0, 0.3, 0.1]),
    ]
    port = diagram.GetInputPort("X_BT_ref")
    events = [(t, lambda context, goal=goal: port.FixValue(context, goal))
              for t, goal in zip(np.linspace(0.0, sim_time, len(goals) + 1)[:-1], goals)]
    cpu = time.process_time()  # includes the context set-up, small against the stepping
    run = simulate(diagram, scenario, control.station, end_time=sim_time, step_s=sim_time,
                   events=events, prepare=lambda context: port.FixValue(context, X0))
    cpu = time.process_time() - cpu
    return sim_time / run.wall_time_s, sim_time / cpu


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--sim-time", type=float, default=30.0)
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--out", default=str(Path(__file__).parent / "results" / "bench_control_loop.json"))
    args = parser.parse_args()
    scenario = load_scenario()
    run_once(scenario, 1.0)  # warm up: numba cache, VTK-free but imports and allocations
    factors = [run_once(scenario, args.sim_time) for _ in range(args.repeats)]
    wall = [f[0] for f in factors]
    cpu = [f[1] for f in factors]
    result = {
        "benchmark": "control_loop",
        "sim_time_s": args.sim_time,
        "repeats": args.repeats,
        "realtime_factor_median": float(np.median(wall)),
        "realtime_factor_all": wall,
        "realtime_factor_cpu_time_median": float(np.median(cpu)),
        "time_step_s": scenario.crane.time_step,
        "machine": {"cpus": os.cpu_count(), "platform": platform.platform(),
                    "load_average_1min": os.getloadavg()[0]},
    }
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    Path(args.out).write_text(json.dumps(result, indent=2) + "\n")
    print(f"control loop: {result['realtime_factor_median']:.2f}x realtime (median of {args.repeats}, "
          f"{args.sim_time:.0f} s simulated, load {result['machine']['load_average_1min']:.2f})")


if __name__ == "__main__":
    main()
