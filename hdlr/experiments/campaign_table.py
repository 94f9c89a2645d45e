"""The tables of a campaign (hdlr.experiments.campaign) and of several side by side (the ablations
of issue 11: ideal / realistic / harsh sensing, RGB-only / RGB-D pose estimation).

Means and maxima are over the successful cases only; the failures are counted and listed apart
with their outcome (hdlr.experiments.outcomes) and reason, so one aborted case's 473 mm does not
enter a mean. A case the sequencer ended "not converged" says so even when the true tip is inside
the clearance (a success)."""

from __future__ import annotations

import json
import math
import subprocess
from pathlib import Path

import numpy as np

from hdlr.experiments.outcomes import case_outcome, failure_reason

# (label, summary key path, index): the summary's keys (hdlr.experiments.metrics).
COLUMNS = [
    ("T1 X [deg]", "table1_orientation_error_deg", 0),
    ("T1 Y [deg]", "table1_orientation_error_deg", 1),
    ("T1 Z [deg]", "table1_orientation_error_deg", 2),
    ("T2 X [mm]", "table2_calibration.residual_mean_abs_mm", 0),
    ("T2 Y [mm]", "table2_calibration.residual_mean_abs_mm", 1),
    ("T2 Z [mm]", "table2_calibration.residual_mean_abs_mm", 2),
    ("T3 X [mm]", "table3_position_error_mm", 0),
    ("T3 Y [mm]", "table3_position_error_mm", 1),
    ("T3 Z [mm]", "table3_position_error_mm", 2),
    ("true lat [mm]", "true_lateral_error_mm", None),
    ("true depth [mm]", "true_depth_error_mm", None),
    ("true axis [deg]", "true_orientation_error_deg", None),
    # The calibrated camera rotation against the kinematic one with the true mount (issue 11).
    ("cal rot [deg]", "table2_calibration.camera_rotation_error_deg", None),
    # Simulated time until the task converged (issue 13: look-then-move against servo).
    ("task time [s]", "task_time_s", None),
    # Peak-to-peak sway of the true tool after convergence (issue 13's floor: < 0.5 mm).
    ("sway [mm]", "tool_oscillation_after_convergence_mm", None),
]
# Frame-to-frame jitter of the Table 3 error, shown beside T3 when the summaries hold it.
JITTER_COLUMNS = [(f"T3 jitter {axis} [mm]", "t3_jitter_mm", i) for i, axis in enumerate("XYZ")]
PAPER_MEAN = {"T1 X [deg]": 1.09, "T1 Y [deg]": 0.52, "T1 Z [deg]": 6.02, "T2 X [mm]": 0.99,
              "T2 Y [mm]": 0.33, "T2 Z [mm]": 2.05, "T3 X [mm]": 1.69, "T3 Y [mm]": 1.38,
              "T3 Z [mm]": 5.87}


def column_value(row: dict, path: str, index: int | None = None) -> float:
    """The number at `path` (dotted keys) of a summary, or NaN where the row has none."""
    value = row
    for key in path.split("."):
        value = value.get(key) if isinstance(value, dict) else None
    if index is not None:
        value = value[index] if isinstance(value, (list, tuple)) and len(value) > index else None
    try:
        return math.nan if value is None else float(value)
    except (TypeError, ValueError):
        return math.nan


def table_columns(rows: list[dict]) -> list[tuple]:
    """COLUMNS, with the jitter columns after T3 when any row holds `t3_jitter_mm`."""
    if not any("t3_jitter_mm" in r for r in rows):
        return list(COLUMNS)
    at = 1 + max(i for i, c in enumerate(COLUMNS) if c[0].startswith("T3"))
    return COLUMNS[:at] + JITTER_COLUMNS + COLUMNS[at:]


def _stat(values: list[list[float]], reduce) -> list[float]:
    """Per column, `reduce` over the finite values (NaN for a column without one)."""
    columns = np.array(values, float).T if values else []
    return [float(reduce(c[np.isfinite(c)])) if np.isfinite(c).any() else math.nan for c in columns]


def not_converged(row: dict) -> bool:
    """The sequencer finished the case without converging (its reason says why)."""
    return row.get("phase") == "done" and row.get("converged") is False


def unsafe_total(rows: list[dict]) -> int:
    """Unsafe events of all cases (a row without the count, an error row, adds none)."""
    return sum(int(r.get("unsafe", 0)) for r in rows)


def _commands(row: dict) -> str:
    phases = row.get("phases", {})
    return "/".join(str(phases.get(p, {}).get("commands", 0)) for p in ("orientation", "calibration", "position"))


def _cell(x: float, bold: bool = False) -> str:
    text = "" if math.isnan(x) else f"{x:.2f}"
    return f"**{text}**" if bold and text else text


def _tries(row: dict) -> str:
    return f" (try {row['attempts']}, after {row.get('retried_after')})" if row.get("attempts", 1) > 1 else ""


def campaign_table(rows: list[dict], header: dict | None = None) -> tuple[str, dict]:
    """The Markdown table of a campaign (the successful cases, their mean and max, the paper's
    mean, then the failures apart) and the same as a dict: `header`, `columns`, `mean` (the mean
    row: a value per column, `success` "k/n", `unsafe` the total of all cases, `failed`), `max`,
    `failures` [{case, outcome, phase, reason, ...}] and `not_converged` [{case, reason}]."""
    columns = table_columns(rows)
    labels = [c[0] for c in columns]
    successes = [r for r in rows if r.get("success")]
    failures = [r for r in rows if not r.get("success")]
    lines = ["| case | " + " | ".join(labels) + " | cmds o/c/p | unsafe | success |",
             "|" + "---|" * (len(columns) + 4)]
    values = []
    for r in successes:
        v = [column_value(r, path, i) for _, path, i in columns]
        values.append(v)
        outcome = "yes" + (f", NOT CONVERGED: {r.get('reason')}" if not_converged(r) else "") + _tries(r)
        lines.append(f"| {r['case']} | " + " | ".join(_cell(x) for x in v)
                     + f" | {_commands(r)} | {r.get('unsafe', '?')} | {outcome} |")
    mean, largest = _stat(values, np.mean), _stat(values, np.max)
    if not values:
        mean = largest = [math.nan] * len(columns)
    unsafe = unsafe_total(rows)
    success = f"{len(successes)}/{len(rows)}"
    lines.append("| **mean** | " + " | ".join(_cell(x, True) for x in mean)
                 + f" | | **{unsafe}** (total) | **{success}** |")
    lines.append("| max | " + " | ".join(_cell(x) for x in largest) + " | | | |")
    lines.append("| paper | " + " | ".join(_cell(PAPER_MEAN.get(label, math.nan)) for label in labels)
                 + " | | | 10/10 |")
    failure_rows = [{"case": r["case"], "outcome": r.get("outcome") or case_outcome(r), "phase": r.get("phase"),
                     "reason": failure_reason(r), "unsafe": r.get("unsafe"),
                     "true_lateral_error_mm": column_value(r, "true_lateral_error_mm"),
                     **({"attempts": r["attempts"], "retried_after": r.get("retried_after")}
                        if r.get("attempts", 1) > 1 else {})} for r in failures]
    lines += ["", f"Failures: {len(failures)} of {len(rows)} (not in the mean or max)."]
    if failures:
        lines += ["", "| case | outcome | phase | reason | true lat [mm] | unsafe |", "|---|---|---|---|---|---|"]
        lines += [f"| {f['case']} | {f['outcome']} | {f['phase']} | {f['reason'] or '(none stated)'}{_tries(r)} "
                  f"| {_cell(f['true_lateral_error_mm'])} | {'?' if f['unsafe'] is None else f['unsafe']} |"
                  for f, r in zip(failure_rows, failures)]
    unconverged = [{"case": r["case"], "reason": r.get("reason") or ""} for r in successes if not_converged(r)]
    mean_row = {label: x for label, x in zip(labels, mean)}
    mean_row.update(success=success, unsafe=unsafe, failed=len(failures))
    return "\n".join(lines), {
        "header": dict(header or {}), "cases": len(rows), "successes": len(successes), "columns": labels,
        "mean": mean_row, "max": {label: x for label, x in zip(labels, largest)},
        "failures": failure_rows, "not_converged": unconverged}


def json_ready(value):
    """`value` with every NaN as None (null in JSON: a column without a value, not a number)."""
    if isinstance(value, float) and math.isnan(value):
        return None
    if isinstance(value, dict):
        return {k: json_ready(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [json_ready(v) for v in value]
    return value


def table_heading(header: dict) -> str:
    """One line naming what a campaign ran with: sensing, pose mode, estimator, odometry, seed."""
    seed = header.get("seed")
    role = f" ({header['seed_role']} seed)" if header.get("seed_role") else ""
    return (f"sensing {header.get('sensing', '?')}, pose estimation {header.get('pose_mode', '?')}, "
            f"estimator {', '.join(header.get('estimator') or ['?'])}, odometry {header.get('odometry', '?')}, "
            f"seed {seed}{role}")


def code_version(repo: Path | None = None) -> dict:
    """The commit the code ran at and whether hdlr/ had uncommitted changes (None: not a git
    checkout), so a figure can be shown to be the first run after the last change."""
    repo = Path(repo or Path(__file__).resolve().parents[2])

    def git(*args):
        done = subprocess.run(["git", "-C", str(repo), *args], capture_output=True, text=True, timeout=30)
        return done.stdout.strip() if done.returncode == 0 else None

    try:
        commit = git("rev-parse", "HEAD")
        status = git("status", "--porcelain", "--untracked-files=no", "--", "hdlr")
    except (OSError, subprocess.SubprocessError):
        return {"commit": None, "hdlr_modified": None}
    return {"commit": commit, "hdlr_modified": None if status is None else bool(status)}


def read_campaign(folder) -> tuple[list[dict], dict]:
    """A campaign folder's rows (cases.json, else its case files) and its header (summary.json's,
    else what the rows say)."""
    folder = Path(folder)
    if (folder / "cases.json").is_file():
        rows = json.loads((folder / "cases.json").read_text())
    else:
        rows = [json.loads(p.read_text()) for p in sorted((folder / "cases").glob("case_*.json"))]
    if not rows:
        raise ValueError(f"campaign table: {folder} holds no cases (cases.json or cases/case_NNN.json)")
    for r in rows:  # rows from before `task_time_s`: the same definition, from their phases
        position = (r.get("phases") or {}).get("position") or {}
        if "task_time_s" not in r and r.get("converged") and "end_s" in position:
            r["task_time_s"] = position["end_s"]
    summary = json.loads((folder / "summary.json").read_text()) if (folder / "summary.json").is_file() else {}
    header = dict(summary.get("header") or {})
    header.setdefault("sensing", ", ".join(sorted({str(r.get("sensing", "legacy")) for r in rows})))
    header.setdefault("estimator", sorted({str(r.get("estimator", "?")) for r in rows}))
    header.setdefault("odometry", summary.get("odometry") or ", ".join(sorted({str(r.get("odometry", "?"))
                                                                                 for r in rows})))
    header.setdefault("seed", summary.get("seed", (summary.get("campaign") or {}).get("seed")))
    header.setdefault("mode", ", ".join(sorted({str(r.get("mode", "look_then_move")) for r in rows})))
    if "pose_mode" not in header:  # a campaign from before the header: its base scenario says
        base = folder / "base_scenario.json"
        perception = json.loads(base.read_text()).get("perception", {}) if base.is_file() else {}
        rgbd = (perception.get("network") or {}).get("depth_refine")
        header["pose_mode"] = ("oracle" if header["estimator"] == ["oracle"] else
                               "?" if rgbd is None else "RGB-D" if rgbd else "RGB-only")
    return sorted(rows, key=lambda r: r["case"]), header


# The side-by-side table's quantities: (label, column of the campaign table, statistic over the
# successful cases). The T3 jitter rows appear when a campaign's summaries hold the jitter.
ABLATION_ROWS = [
    *[(f"T{n} {axis} mean [{unit}]", f"T{n} {axis} [{unit}]", "mean")
      for n, unit in ((1, "deg"), (2, "mm"), (3, "mm")) for axis in "XYZ"],
    *[(f"T3 jitter {axis} mean [mm]", f"T3 jitter {axis} [mm]", "mean") for axis in "XYZ"],
    ("true lateral mean [mm]", "true lat [mm]", "mean"),
    ("true lateral max [mm]", "true lat [mm]", "max"),
    ("true depth mean [mm]", "true depth [mm]", "mean"),
    ("true axis mean [deg]", "true axis [deg]", "mean"),
    ("true axis max [deg]", "true axis [deg]", "max"),
    ("calibration rotation mean [deg]", "cal rot [deg]", "mean"),
    ("calibration rotation max [deg]", "cal rot [deg]", "max"),
    ("task time mean [s]", "task time [s]", "mean"),
    ("task time max [s]", "task time [s]", "max"),
    ("tool sway after convergence max [mm]", "sway [mm]", "max"),
]


def changed_since(commit: str | None, repo: Path | None = None) -> bool | None:
    """Whether hdlr/ differs between `commit` and the checkout now (None: unknown)."""
    if not commit:
        return None
    repo = Path(repo or Path(__file__).resolve().parents[2])
    try:
        done = subprocess.run(["git", "-C", str(repo), "diff", "--quiet", commit, "--", "hdlr"],
                              capture_output=True, timeout=30)
    except (OSError, subprocess.SubprocessError):
        return None
    return {0: False, 1: True}.get(done.returncode)


def ablation_table(folders, names=None) -> tuple[str, dict]:
    """Several campaign folders side by side, one column each: what each ran with (sensing, pose
    mode, estimator, odometry, seed, commit), success, unsafe, the means and maxima over its
    successful cases, then every failure with its outcome and reason."""
    campaigns = []
    for k, folder in enumerate(folders):
        rows, header = read_campaign(folder)
        _, table = campaign_table(rows, header)
        stats = {"mean": table["mean"], "max": table["max"]}
        mounts = [column_value(r, "camera_mount_error_deg") for r in rows]
        code = header.get("code") or {}
        campaigns.append({
            "name": names[k] if names else Path(folder).name, "folder": str(folder), "header": header,
            "cases": table["cases"], "successes": table["successes"], "success": table["mean"]["success"],
            "unsafe": table["mean"]["unsafe"], "not_converged": table["not_converged"],
            "failures": table["failures"], "code_changed_since": changed_since(code.get("commit")),
            "camera_mount_error_mean_deg": _stat([[m] for m in mounts], np.mean)[0],
            "values": {label: stats[stat].get(column, math.nan) for label, column, stat in ABLATION_ROWS}})
    names = [c["name"] for c in campaigns]
    lines = ["| | " + " | ".join(names) + " | paper |", "|" + "---|" * (len(names) + 2)]

    def row(label, cells, paper=""):
        lines.append(f"| {label} | " + " | ".join(str(c) for c in cells) + f" | {paper} |")

    for key in ("mode", "sensing", "pose_mode", "estimator", "odometry"):
        row(key.replace("_", " "), [", ".join(v) if isinstance(v := c["header"].get(key, "?"), list) else v
                                    for c in campaigns])
    row("seed", [f"{c['header'].get('seed')}" + (f" ({c['header']['seed_role']})" if c["header"].get("seed_role")
                                                 else "") for c in campaigns])
    row("commit", [_commit_cell(c) for c in campaigns])
    row("**success**", [f"**{c['success']}**" for c in campaigns], "10/10")
    row("unsafe (total)", [c["unsafe"] for c in campaigns])
    row("not converged (successes)", [len(c["not_converged"]) for c in campaigns])
    row("camera mount error mean [deg]", [_cell(c["camera_mount_error_mean_deg"]) for c in campaigns])
    for label, column, stat in ABLATION_ROWS:
        if all(math.isnan(c["values"][label]) for c in campaigns) and "jitter" in label:
            continue
        row(label, [_cell(c["values"][label]) for c in campaigns],
            _cell(PAPER_MEAN.get(column, math.nan)) if stat == "mean" else "")
    lines += ["", "Means and maxima over each campaign's successful cases; failures listed apart.", "",
              "| campaign | case | outcome | phase | reason |", "|---|---|---|---|---|"]
    failures = [(c["name"], f) for c in campaigns for f in c["failures"]]
    failures += [(c["name"], {**f, "outcome": "success, NOT CONVERGED", "phase": "done"})
                 for c in campaigns for f in c["not_converged"]]
    lines += [f"| {name} | {f['case']} | {f['outcome']} | {f['phase']} | {f['reason'] or '(none stated)'} |"
              for name, f in failures] or ["| (none) | | | | |"]
    return "\n".join(lines), {"quantities": [r[0] for r in ABLATION_ROWS], "paper": PAPER_MEAN,
                              "campaigns": campaigns}


def _commit_cell(campaign: dict) -> str:
    code = campaign["header"].get("code") or {}
    if code.get("mixed"):  # resumed after a commit: every commit its rows ran at
        return " + ".join(commit[:7] for commit in code["mixed"]) + " (rows apart: cases.json)"
    if not code.get("commit"):
        return "?"
    text = code["commit"][:7] + (" +modified hdlr/" if code.get("hdlr_modified") else "")
    changed = campaign["code_changed_since"]
    return text + {True: " (hdlr/ changed since)", False: " (current)", None: ""}[changed]
