"""`hdlr campaign`: N vision-based positioning cases with the slab moved around the workspace and
varied initial TCP poses; the paper's Tables 1-3 per case, their mean and max over the successful cases
and the failures apart (hdlr.experiments.campaign)."""

import json
from pathlib import Path

from hdlr.commands.scenario_args import add_scenario_arguments, scenario_from_args


def register(subparsers) -> None:
    parser = subparsers.add_parser("campaign", help="N vision-based positioning cases: tables")
    parser.add_argument("--cases", type=int, default=10, help="number of cases (default 10)")
    parser.add_argument("--seed", type=int, default=0, help="campaign seed")
    parser.add_argument("--out", required=True,
                        help="output folder: campaign.json, cases/case_NNN.json as each case finishes, then "
                             "cases.json (rewritten as each case finishes), summary.json, table.md and "
                             "table.json from all case files")
    again = parser.add_mutually_exclusive_group()
    again.add_argument("--resume", action="store_true",
                       help="finish the campaign in --out: run only its cases without a finished row "
                            "(same seed, cases and scenario, or refused)")
    again.add_argument("--extend", action="store_true",
                       help="grow the campaign in --out to --cases cases (same seed and scenario): its "
                            "finished cases are kept, the new ones run")
    again.add_argument("--overwrite", action="store_true", help="replace an earlier campaign in --out")
    add_scenario_arguments(parser, task=True)
    parser.add_argument("--workers", type=int, default=2, help="parallel processes (default 2; 1: in this process)")
    parser.add_argument("--ray-address", default=None,
                        help="run the cases as Ray tasks on this existing cluster ('host:port' or 'auto')")
    parser.add_argument("--faults", default=None,
                        help="inject one fault per case, cycled over this comma-separated list of "
                             "names (or 'all'); writes faults.json and faults.md (docs/faults.md)")
    parser.add_argument("--quiet", action="store_true")
    parser.set_defaults(func=run)


def run(args) -> int:
    from hdlr.experiments.campaign import campaign
    from hdlr.experiments.campaign_table import table_heading
    from hdlr.experiments.outcomes import fault_table, parse_fault_list

    faults = parse_fault_list(args.faults)
    rows, table, mean = campaign(scenario_from_args(args), args.cases, args.seed, args.out, args.workers,
                                 args.ray_address, progress=not args.quiet, overwrite=args.overwrite,
                                 resume=args.resume, faults=faults, extend=args.extend)
    print(table)
    if faults:
        print(fault_table(rows))
    header = json.loads((Path(args.out) / "summary.json").read_text())["header"]
    print(f"{mean['success']} succeeded, {mean['unsafe']} unsafe; {table_heading(header)}; wrote "
          f"{args.out}/table.md, table.json, cases.json")
    return 0
