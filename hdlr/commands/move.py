"""`hdlr move`: one point-to-point TCP move of the flexible crane, graded against the truth
(`hdlr.experiments.move`)."""

from pathlib import Path

from hdlr.commands.scenario_args import add_scenario_arguments, scenario_from_args
from hdlr.experiments.move import run_move_and_report


def move_command(args) -> int:
    run_move_and_report(scenario_from_args(args), Path(args.out), replay=not args.no_replay,
                        progress=not args.quiet)
    return 0


def register(subparsers) -> None:
    parser = subparsers.add_parser(
        "move", help="simulate one point-to-point TCP move of the flexible crane"
    )
    parser.add_argument("--out", required=True, help="output folder")
    add_scenario_arguments(parser)
    parser.add_argument("--no-replay", action="store_true", help="skip the Meshcat replay")
    parser.add_argument("--quiet", action="store_true", help="no progress bar")
    parser.set_defaults(func=move_command)
