"""One vision-based positioning case (orientation → calibration → position), simulated through
the `simulate` harness and graded by the paper's image-based metrics (Tables 1–3) and by the
truth."""

from __future__ import annotations

import json
from pathlib import Path

from pydrake.systems.framework import DiagramBuilder

from hdlr.diagrams.pipeline import add_pipeline
from hdlr.experiments.loggers import (
    CASE_LOG_PERIOD_S,
    EstimateRecorder,
    RunLogs,
    add_case_loggers,
    capture_view,
    pose_view_K,
    read_case_poses,
)
from hdlr.experiments.metrics import summarize
from hdlr.experiments.plots import plot_case
from hdlr.experiments.report import print_summary, write_report
from hdlr.experiments.simulate import loopback_meshcat, simulate
from hdlr.scenario import Scenario

# Montage label of the view taken when the task enters a phase.
_VIEW_ON_ENTERING = {"calibration": "after orientation", "position": "after calibration"}


def run_case(scenario: Scenario, meshcat=None, progress: bool = False, montage: bool = True,
             estimator=None, add_calibrator=None, observer=None, on_build=None
             ) -> tuple[dict, RunLogs, str | None]:
    """Simulates one case to the end of the task plus its final hold (one second after an
    abort); returns (summary, logs, replay html or None without `meshcat`). `estimator` and
    `add_calibrator` replace the scenario's stages (see `hdlr.diagrams.pipeline`).
    ``observer(context, status)`` runs at the start and after every step with the sequencer's
    status, reading only (benchmarks/bench_closed_loop.py times the phases with it);
    ``on_build(pipeline)`` runs once the pipeline is built, so that an observer can read its
    systems (benchmarks/bench_look_errors.py)."""
    builder = DiagramBuilder()
    pipeline = add_pipeline(builder, scenario, meshcat, estimator, add_calibrator)
    if on_build is not None:
        on_build(pipeline)
    loggers = add_case_loggers(builder, pipeline)
    diagram = builder.Build()
    diagram.set_name("vision_based_positioning")

    # X_O2Hk is the CAD hole the perception aims at (the image-based errors); the truth's
    # rendered hole is pipeline.vision.scene.X_O2Hk_true (hdlr.experiments.metrics).
    logs = RunLogs(X_O2Hk=pipeline.X_O2Hk, depth_offset=scenario.sequencer.depth_offset,
                   K=pose_view_K(pipeline, scenario.camera.K()))
    sequencer = pipeline.sequencer
    record_estimates = EstimateRecorder(pipeline, logs)
    last_phase = [None]
    hold_end = [None]

    def status(context):
        return sequencer.status_output.Eval(sequencer.GetMyContextFromRoot(context))

    def on_step(context):
        record_estimates(context)
        if observer is not None:
            observer(context, status(context))
        if not montage:
            return
        current = status(context)
        if "initial" not in logs.images and (
                current.count("orientation") > 0 or current.phase != "orientation"):
            capture_view(pipeline, context, logs, "initial")  # the first look, before it moves
        if last_phase[0] is not None and current.phase != last_phase[0] \
                and current.phase in _VIEW_ON_ENTERING:
            capture_view(pipeline, context, logs, _VIEW_ON_ENTERING[current.phase])
        last_phase[0] = current.phase

    def end_time(context):
        current = status(context)
        if current.finished and hold_end[0] is None:
            hold = scenario.sequencer.final_hold_s if current.phase == "done" else 1.0
            hold_end[0] = context.get_time() + hold
        return hold_end[0] if hold_end[0] is not None else float("inf")

    def note(context):
        current = status(context)
        return f"{current.phase}: {current.step} {current.note[:50]}"

    run = simulate(diagram, scenario, pipeline.vision.control.station, end_time=end_time,
                   step_s=CASE_LOG_PERIOD_S, on_step=on_step, meshcat=meshcat,
                   progress=progress, label="run", progress_note=note)
    if montage:
        capture_view(pipeline, run.context, logs, "final")
    read_case_poses(logs, loggers, run.context)
    summary = summarize(scenario, pipeline, run.context, logs, run.wall_time_s)
    return summary, logs, run.replay


def run_case_and_report(scenario: Scenario, out: Path, replay: bool = True,
                        progress: bool = True) -> dict:
    """`hdlr run`: simulates the case and writes summary.json, the plots, report.md and (with
    `replay`) the Meshcat replay.html into `out`; prints the results table."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    meshcat = None
    if replay:
        meshcat = loopback_meshcat()
    summary, logs, html = run_case(scenario, meshcat, progress=progress)
    if html is not None:
        (out / "replay.html").write_text(html)
    (out / "summary.json").write_text(json.dumps(summary, indent=2) + "\n")
    files = plot_case(logs, summary, out)
    write_report(summary, files, out)
    print_summary(summary)
    print(f"wrote {out / 'summary.json'}, {out / 'report.md'} and {len(files)} plots"
          + (f", {out / 'replay.html'}" if html is not None else ""))
    return summary
