"""Realtime factor of the whole closed loop of one positioning case, per phase.

The case is `hdlr run`'s (hdlr.experiments.positioning.run_case with the montage, without the
Meshcat replay): the trained networks on the rendered 1280x720 stream, the real visual odometry
on the 640x480 stream, the plant at 1 ms. Every step's wall and CPU time is charged to the
phase the task was in when the step began (orientation, calibration, position, hold: after the
task finished). CPU time is the process's (all its threads: OpenCV and the software renderer
use two). Other work on the machine slows the wall clock down: the load average is recorded
before and after. Writes benchmarks/results/bench_closed_loop.json (--quick: ..._quick.json).

    .venv/bin/python benchmarks/bench_closed_loop.py [--quick] [--scenario-text YAML] [--summary F]
"""

import argparse
import json
import os
import platform
import time
from pathlib import Path

from hdlr.experiments.positioning import run_case
from hdlr.scenario import load_scenario

# --quick: fewer images per look and shorter waits, every phase still run (about 35 s simulated).
QUICK = """
sequencer:
  samples_per_look: 6
  settle_time_s: 0.6
  final_hold_s: 1.0
"""
PHASES = ("orientation", "calibration", "position", "hold")


class PhaseTimer:
    """The `observer` of run_case: wall, CPU and simulated time per phase."""

    def __init__(self):
        self.totals = {phase: {"sim_s": 0.0, "wall_s": 0.0, "cpu_s": 0.0} for phase in PHASES}
        self.last = None  # (phase, sim time, wall, cpu) at the previous call

    def __call__(self, context, status):
        now = (context.get_time(), time.perf_counter(), time.process_time())
        if self.last is not None:
            phase, *before = self.last
            for key, start, end in zip(("sim_s", "wall_s", "cpu_s"), before, now):
                self.totals[phase][key] += end - start
        phase = "hold" if status.finished else status.phase
        self.last = (phase if phase in self.totals else "hold", *now)


def ratios(entry: dict) -> dict:
    sim = entry["sim_s"]
    return dict(entry, wall_per_sim=entry["wall_s"] / sim if sim else None,
                cpu_per_sim=entry["cpu_s"] / sim if sim else None,
                realtime_factor=sim / entry["wall_s"] if entry["wall_s"] else None)


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="the shortened case (QUICK)")
    parser.add_argument("--scenario-text", action="append", default=[],
                        help="YAML overrides of the default scenario (after --quick's)")
    parser.add_argument("--out", default=None)
    parser.add_argument("--summary", default=None,
                        help="also write the case's summary.json here (to compare runs)")
    args = parser.parse_args()
    overrides = ([QUICK] if args.quick else []) + args.scenario_text
    scenario = load_scenario(data=overrides or None)
    load_before = os.getloadavg()
    timer = PhaseTimer()
    start_wall, start_cpu = time.perf_counter(), time.process_time()
    summary, logs, _ = run_case(scenario, observer=timer)
    total_wall, total_cpu = time.perf_counter() - start_wall, time.process_time() - start_cpu
    load_after = os.getloadavg()

    phases = {phase: ratios(entry) for phase, entry in timer.totals.items() if entry["sim_s"] > 0}
    stepping = {key: sum(entry[key] for entry in timer.totals.values())
                for key in ("sim_s", "wall_s", "cpu_s")}
    result = {
        "benchmark": "closed_loop",
        "case": "quick" if args.quick else "default",
        "scenario_overrides": overrides,
        "success": summary["success"],
        "phase_reached": summary["phase"],
        "sim_time_s": summary["sim_time_s"],
        "stepping": ratios(stepping),  # the simulation loop alone (summary's wall_time_s)
        "phases": phases,
        # Building the diagram (geometry, networks) and writing the summary, once per case.
        "setup_and_summary_wall_s": total_wall - stepping["wall_s"],
        "total_wall_s": total_wall,
        "total_cpu_s": total_cpu,
        "perception_images": len(logs.raw),  # estimates published, one 1280x720 colour + depth each
        "load_average_before": list(load_before),
        "load_average_after": list(load_after),
        "machine": {
            "cpus": os.cpu_count(),
            "platform": platform.platform(),
            "python": platform.python_version(),
            "note": "shared machine: other processes may use the cores (see the load averages)",
        },
        "date": time.strftime("%Y-%m-%d %H:%M"),
    }
    if args.summary:
        Path(args.summary).write_text(json.dumps(summary, indent=2) + "\n")
    name = "bench_closed_loop_quick.json" if args.quick else "bench_closed_loop.json"
    out = Path(args.out) if args.out else Path(__file__).parent / "results" / name
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(result, indent=2) + "\n")

    print(f"closed loop ({result['case']}): {summary['sim_time_s']:.1f} s simulated, "
          f"{stepping['wall_s']:.1f} s wall ({result['stepping']['realtime_factor']:.2f}x "
          f"realtime), {stepping['cpu_s']:.1f} s CPU; load {load_before[0]:.2f} -> "
          f"{load_after[0]:.2f}; {summary['phase']}, success {summary['success']}")
    for phase, entry in phases.items():
        print(f"  {phase:12s} {entry['sim_s']:6.1f} s sim  {entry['wall_s']:6.1f} s wall  "
              f"{entry['cpu_s']:6.1f} s CPU  wall/sim {entry['wall_per_sim']:.2f}  "
              f"CPU/sim {entry['cpu_per_sim']:.2f}")
    print(f"wrote {out}")


if __name__ == "__main__":
    main()
