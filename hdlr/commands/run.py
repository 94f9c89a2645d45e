"""`hdlr run`: one full vision-based positioning case (orientation → calibration → position),
graded by the paper's image-based metrics (Tables 1–3) and by the truth
(`hdlr.experiments.positioning`)."""

from pathlib import Path

from hdlr.commands.scenario_args import add_scenario_arguments, scenario_from_args
from hdlr.experiments.positioning import run_case_and_report


def run_command(args) -> int:
    run_case_and_report(scenario_from_args(args), Path(args.out), replay=not args.no_replay,
                        progress=not args.quiet)
    return 0


def register(subparsers) -> None:
    parser = subparsers.add_parser(
        "run", help="one full vision-based positioning case (orientation, calibration, position)")
    parser.add_argument("--out", required=True, help="output folder")
    add_scenario_arguments(parser, task=True)
    parser.add_argument("--no-replay", action="store_true", help="skip the Meshcat replay")
    parser.add_argument("--quiet", action="store_true", help="no progress display")
    parser.set_defaults(func=run_command)
