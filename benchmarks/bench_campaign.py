"""Campaign benchmark: N cases of the default scenario through `campaign()` (each case written as
it finishes, so a long run that stops is finished with --resume), accuracy against the issue-6
floors, success, failure reasons and unsafe motions against the issue-14 floors, and wall time;
writes benchmarks/results/campaign.json.

    .venv/bin/python benchmarks/bench_campaign.py [--cases 10] [--workers 2] [--estimator auto]
        [--ray-address HOST:PORT] [--resume | --overwrite]

Issue 14's floor is a 200-case campaign: --cases 200 (hours on one machine; --ray-address for a
cluster).
"""

import argparse
import json
from pathlib import Path

from hdlr.experiments.campaign import campaign
from hdlr.scenario import load_scenario

RESULTS = Path(__file__).parent / "results"
FLOORS = {"T3 X [mm]": 1.5, "T3 Y [mm]": 1.5, "T3 Z [mm]": 5.0, "true lat [mm]": 2.0,
          "T1 X [deg]": 1.0, "T1 Y [deg]": 1.0}
MIN_SUCCESS_RATE = 0.99  # issue 14: >= 99 % success, a stated reason for every failure, 0 unsafe


def main():
    parser = argparse.ArgumentParser()
    parser.add_argument("--cases", type=int, default=10)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--estimator", default=None)
    parser.add_argument("--ray-address", default=None)
    parser.add_argument("--campaign-dir", default=None,
                        help="the campaign's folder (default results/bench_campaign_seedS_N)")
    again = parser.add_mutually_exclusive_group()
    again.add_argument("--resume", action="store_true", help="finish the campaign in --campaign-dir")
    again.add_argument("--overwrite", action="store_true", help="replace the campaign in --campaign-dir")
    parser.add_argument("--out", default=str(RESULTS / "campaign.json"))
    args = parser.parse_args()
    base = load_scenario()
    if args.estimator:
        base.perception.estimator = args.estimator
    folder = Path(args.campaign_dir or RESULTS / f"bench_campaign_seed{args.seed}_{args.cases}")
    rows, table, mean = campaign(base, args.cases, args.seed, folder, args.workers, args.ray_address,
                                 progress=True, overwrite=args.overwrite, resume=args.resume)
    summary = json.loads((folder / "summary.json").read_text())
    ran = len(rows) - len(summary["resumed_cases"])
    successes = sum(bool(r.get("success")) for r in rows)
    unexplained = [r["case"] for r in rows if not r.get("success") and not r.get("reason")]
    floors = {k: {"floor": v, "measured": mean[k], "met": mean[k] <= v} for k, v in FLOORS.items()}
    floors["success"] = {"floor": f">= {MIN_SUCCESS_RATE:.0%}", "measured": mean["success"],
                         "met": successes >= MIN_SUCCESS_RATE * len(rows)}
    floors["failures_with_a_reason"] = {"floor": "all", "unexplained_cases": unexplained, "met": not unexplained}
    floors["unsafe"] = {"floor": 0, "measured": mean["unsafe"], "met": mean["unsafe"] == 0}
    result = {"estimator": sorted({str(r.get("estimator")) for r in rows}), "cases": len(rows),
              "seed": args.seed, "workers": args.workers, "ray": args.ray_address is not None,
              "campaign_dir": str(folder), "resumed_cases": len(summary["resumed_cases"]),
              "retried_cases": summary["retried_cases"],
              # Wall time of this run only (a resumed campaign's earlier cases are not in it).
              "wall_time_s": summary["wall_time_s"],
              "wall_per_case_s": summary["wall_time_s"] / ran if ran else None,
              "sim_time_s": sum(float(r.get("sim_time_s", 0.0)) for r in rows),
              "mean": mean, "floors": floors}
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    Path(args.out).write_text(json.dumps(result, indent=2) + "\n")
    print(table)
    print(json.dumps(floors, indent=2))


if __name__ == "__main__":
    main()
