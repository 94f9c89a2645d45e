"""What became of a case with a fault (issue 14, item 6): recovered, safe abort, unsafe or
silent failure, and the fault × outcome table of a campaign (docs/faults.md)."""

from __future__ import annotations

from hdlr.scenario.faults import FAULT_NAMES
from hdlr.scenario.task import CaseConfig

OUTCOMES = ("recovered", "safe_abort", "unsafe", "silent_failure")
# Faults that act on images alone: the oracle estimator (ground truth + noise) never looks.
IMAGE_FAULTS = ("camera_blackout", "frozen_frame", "depth_dropout", "lighting_change", "occluder")


def case_fault(scenario) -> str:
    """The fault a case runs with: its name, "none", or several names joined by "+"."""
    names = scenario.faults.enabled()
    return "+".join(names) if names else "none"


def case_outcome(summary: dict) -> str:
    """unsafe: an unsafe event from the geometry or an unsafe command; recovered: the case
    succeeded (the true tip inside the hole's clearance); safe_abort: the task aborted, or ended
    marked unconverged, with a stated reason; silent_failure: anything else (it ended without
    success and without saying why, it finished converged with the true tip outside the
    clearance, or the case itself raised)."""
    if int(summary.get("unsafe", 0)) > 0 or int(summary.get("unsafe_commands", 0)) > 0:
        return "unsafe"
    if summary.get("success"):
        return "recovered"
    stated = str(summary.get("reason") or "").strip()
    # An abort, or a finish the sequencer itself marks unconverged, with its reason: the system
    # knew and said so. "done" and converged but outside the clearance: it did not know.
    if stated and (summary.get("phase") == "aborted"
                   or (summary.get("phase") == "done" and not summary.get("converged"))):
        return "safe_abort"
    return "silent_failure"


def failure_reason(summary: dict) -> str:
    """A failed case's reason for a table: the loop's own (`reason`), or, where it stated none (a
    silent failure: it finished converged), what grading against the simulator's truth found,
    labelled as such (summaries before `max_depth_error_mm` was recorded: the scenario default)."""
    stated = str(summary.get("reason") or "").strip()
    lateral, depth = summary.get("true_lateral_error_final_mm"), summary.get("true_depth_error_final_mm")
    if stated or summary.get("phase") != "done" or lateral is None or depth is None:
        return stated or "(none stated)"
    clearance = summary.get("hole_radial_clearance_mm", float("inf"))
    allowed = summary.get("max_depth_error_mm", 1e3 * CaseConfig().max_depth_error)
    misses = []
    if lateral >= clearance:
        misses.append(f"the tip {lateral:.1f} mm off the hole's axis (clearance {clearance:.1f} mm)")
    if abs(depth) > allowed:
        misses.append(f"the tip {depth:+.1f} mm in depth (allowed {allowed:.0f} mm)")
    if int(summary.get("unsafe", 0) or 0) > 0:
        misses.append(f"{int(summary['unsafe'])} unsafe event(s) from the geometry")
    if not misses:
        return "(none stated)"
    return "(none stated by the loop) graded from the truth: converged, " + "; ".join(misses)


def fault_counts(rows: list[dict]) -> dict:
    """{fault: {outcome: count}} over the rows (each outcome listed, zeros included)."""
    counts: dict = {}
    for row in rows:
        fault = str(row.get("fault", "none"))
        outcome = row.get("outcome") or case_outcome(row)
        per = counts.setdefault(fault, dict.fromkeys(OUTCOMES, 0))
        per[outcome] = per.get(outcome, 0) + 1
    order = {name: i for i, name in enumerate(("none",) + FAULT_NAMES)}
    return dict(sorted(counts.items(), key=lambda item: (order.get(item[0], len(order)), item[0])))


def fault_table(rows: list[dict]) -> str:
    """The fault × outcome table in Markdown, with the abort reasons of each fault."""
    counts = fault_counts(rows)
    lines = ["| fault | cases | " + " | ".join(OUTCOMES) + " | abort reasons |",
             "|" + "---|" * (len(OUTCOMES) + 3)]
    for fault, per in counts.items():
        reasons = sorted({str(r.get("reason")) for r in rows if str(r.get("fault", "none")) == fault
                          and (r.get("outcome") or case_outcome(r)) == "safe_abort"})
        lines.append(f"| {fault} | {sum(per.values())} | "
                     + " | ".join(str(per[o]) for o in OUTCOMES)
                     + f" | {'; '.join(reason[:80] for reason in reasons)} |")
    return "\n".join(lines)


def oracle_note(rows: list[dict]) -> str:
    """What an oracle-estimator fault table cannot say, or ''."""
    seen = sorted({str(r.get("fault")) for r in rows if r.get("fault") in IMAGE_FAULTS
                   and r.get("estimator") == "oracle"})
    if not seen:
        return ""
    return (f"ORACLE estimator: the image faults ({', '.join(seen)}) do not reach its estimates "
            "(it reads the true poses), and reach the visual odometry only during calibration; "
            "their rows here test the rest of the loop, not perception.")


def parse_fault_list(text: str | None) -> list[str]:
    """`--faults`: comma-separated fault names, or "all"; unknown names are an error."""
    if not text:
        return []
    names = list(FAULT_NAMES) if text.strip() == "all" else [
        name.strip() for name in text.split(",") if name.strip()]
    unknown = [name for name in names if name not in FAULT_NAMES]
    if unknown:
        raise ValueError(f"unknown fault(s) {unknown}; choose from {list(FAULT_NAMES)} or all")
    return names
