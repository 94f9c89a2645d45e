"""`hdlr calibrate`: the motion-based calibration path in simulation, graded against the truth
(`hdlr.experiments.calibration`)."""

from pathlib import Path

from hdlr.calibration.matching import METHODS
from hdlr.commands.scenario_args import add_scenario_arguments, scenario_from_args
from hdlr.experiments.calibration import run_calibration_and_report


def calibrate_command(args) -> int:
    summary = run_calibration_and_report(
        scenario_from_args(args), Path(args.out), method=args.method,
        segment_durations=args.segment_durations, progress=not args.quiet)
    return 0 if summary["calibrated"] else 1


def register(subparsers) -> None:
    parser = subparsers.add_parser(
        "calibrate", help="simulate the motion-based camera-to-robot calibration path")
    parser.add_argument("--out", required=True, help="output folder")
    add_scenario_arguments(parser)
    parser.add_argument("--method", default=None, choices=sorted(METHODS),
                        help="matching method of the calibrator (default: the scenario's)")
    parser.add_argument("--segment-durations", type=float, nargs="+", default=None,
                        metavar="S", help="least time [s] per path segment (default: the "
                        "scenario's calibration.path.segment_durations)")
    parser.add_argument("--quiet", action="store_true", help="no progress bar")
    parser.set_defaults(func=calibrate_command)
