"""Campaign benchmark: N cases of the default scenario, accuracy against the issue-6 floors and
wall time; writes benchmarks/results/campaign.json.

    .venv/bin/python benchmarks/bench_campaign.py [--cases 10] [--workers 2] [--estimator auto]
"""

import argparse
import json
import time
from pathlib import Path

from hdlr.experiments.campaign import campaign_table, make_cases, run_campaign
from hdlr.scenario import load_scenario

FLOORS = {"T3 X [mm]": 1.5, "T3 Y [mm]": 1.5, "T3 Z [mm]": 5.0, "true lat [mm]": 2.0,
          "T1 X [deg]": 1.0, "T1 Y [deg]": 1.0}


def main():
    parser = argparse.ArgumentParser()
    parser.add_argument("--cases", type=int, default=10)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--estimator", default=None)
    parser.add_argument("--out", default=str(Path(__file__).parent / "results" / "campaign.json"))
    args = parser.parse_args()
    base = load_scenario()
    if args.estimator:
        base.perception.estimator = args.estimator
    start = time.perf_counter()
    rows = run_campaign(make_cases(base, args.cases, args.seed), workers=args.workers)
    wall = time.perf_counter() - start
    table, mean = campaign_table(rows)
    successes = sum(bool(r.get("success")) for r in rows)
    floors = {k: {"floor": v, "measured": mean[k], "met": mean[k] <= v} for k, v in FLOORS.items()}
    floors["success"] = {"floor": f"{len(rows)}/{len(rows)}", "measured": mean["success"],
                         "met": successes == len(rows)}
    result = {"estimator": sorted({str(r.get("estimator")) for r in rows}), "cases": len(rows),
              "seed": args.seed, "workers": args.workers, "wall_time_s": wall,
              "wall_per_case_s": wall / max(1, len(rows)), "mean": mean, "floors": floors}
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    Path(args.out).write_text(json.dumps(result, indent=2) + "\n")
    print(table)
    print(json.dumps(floors, indent=2))


if __name__ == "__main__":
    main()
