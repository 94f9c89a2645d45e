"""A campaign (`hdlr campaign`): N vision-based positioning cases with the slab moved around the
workspace and varied initial joint angles; per-case rows and the mean in the format of the
paper's Tables 1-3, plus the truth from the simulator and the unsafe motions it counted
(hdlr.experiments.safety).

The cases run through the job pool (hdlr.experiments.job_pool: here, in local processes or on a
Ray cluster). A case that raises, or whose worker process or Ray task dies, is tried once more,
and its row says so (`attempts`, `retried_after`). Each case's row is written to
`out/cases/case_NNN.json` the moment it finishes (beside, then renamed into place), so a campaign
that stops midway keeps every case it finished, and `out/cases.json` (every case's row, the
keys of `hdlr run`'s summary.json) is rewritten from the case files after each one.
`out/campaign.json` names the campaign (seed, number of cases, the base scenario's hash; the
base scenario itself is `base_scenario.json`): `resume=True` runs only the cases without a
finished row of that campaign and refuses a folder of another campaign; `extend=True` also grows a
campaign to more cases (the first N cases of a seed are the same whatever the count, so the
finished ones are kept; the manifest's `extends` lists the ids of the smaller campaigns). `summary.json`,
`table.md` and `table.json` (hdlr.experiments.campaign_table: means over the successful cases,
failures apart) are rebuilt at the end from every case file.
"""

from __future__ import annotations

import copy
import dataclasses
import hashlib
import json
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np

from hdlr.diagrams.virtual_display import ensure_display
from hdlr.experiments.campaign_table import campaign_table, code_version, json_ready, not_converged, table_heading
from hdlr.experiments.job_pool import run_jobs
from hdlr.experiments.outcomes import case_fault, fault_counts, fault_table, oracle_note
from hdlr.experiments.positioning import run_case
from hdlr.scenario import Scenario

CASES_DIR = "cases"
MANIFEST = "campaign.json"
BASE_SCENARIO = "base_scenario.json"
# What a campaign writes at its end, rebuilt from the case files.
RESULT_FILES = ("cases.json", "summary.json", "table.md", "table.json", "faults.json", "faults.md")
# Issue 11, item 5: campaign seeds below this are development seeds, the ones fixes are tuned on
# (0, and 1: its first run at e98a58f was a test, but its failures are what the fixes since are
# made against); seeds from it on are test seeds, reported from their first run after the last
# change (each row records the commit it ran at, `code`).
FIRST_TEST_SEED = 100


def seed_role(seed: int) -> str:
    return "test" if seed >= FIRST_TEST_SEED else "development"


def _initial_view_ok(scenario: Scenario, margin_px: float) -> bool:
    """The slab centre is in the initial view (rigid kinematics; the paper's assumption)."""
    from hdlr.diagrams.scene import transform_from
    from hdlr.kinematics import hiab033_kinematics

    kinematics = hiab033_kinematics()
    if not kinematics.within_limits(np.radians(scenario.crane.initial_joint_angles_deg)):
        return False
    X_BT = kinematics.X_BT(np.radians(scenario.crane.initial_joint_angles_deg))
    objects = scenario.scene.objects
    p_C = X_BT.inverse() @ transform_from(objects.p_WO2, objects.rpy_WO2_deg).translation()
    if p_C[2] <= 0.3:
        return False
    u, v = (scenario.camera.K() @ (p_C / p_C[2]))[:2]
    c = scenario.camera
    return margin_px <= u <= c.width - margin_px and margin_px <= v <= c.height - margin_px


def make_cases(base: Scenario, n: int, seed: int) -> list[Scenario]:
    """N scenarios: the slab placed uniformly within the case ranges (upright, turned about
    world z) and the initial joints perturbed, redrawn until the slab is in the first view."""
    rng = np.random.default_rng(seed)
    c = base.case
    cases = []
    for i in range(n):
        for _ in range(100):
            s = copy.deepcopy(base)
            s.random_seed = int(seed * 1000 + i)
            o = s.scene.objects
            o.p_WO2 = [float(rng.uniform(*c.slab_x_range)), float(rng.uniform(*c.slab_y_range)),
                       float(rng.uniform(*c.slab_z_range))]
            o.rpy_WO2_deg = [o.rpy_WO2_deg[0], o.rpy_WO2_deg[1],
                             o.rpy_WO2_deg[2] + float(rng.uniform(*c.slab_yaw_range_deg))]
            q = np.asarray(base.crane.initial_joint_angles_deg, float)
            q = q + rng.uniform(-1, 1, 6) * np.asarray(c.joint_perturbation_deg, float)
            s.crane.initial_joint_angles_deg = [float(v) for v in q]
            if _initial_view_ok(s, c.view_margin_px):
                break
        else:
            raise ValueError("campaign: could not place the slab in view; widen case ranges")
        cases.append(s)
    return cases


def run_one(case: int, scenario: Scenario) -> dict:
    """One case (a job of the pool, in any worker): its summary. The default `job` of a
    campaign; another job (tests) takes the same arguments and returns a row."""
    start = time.perf_counter()
    summary, _, _ = run_case(scenario, meshcat=None, progress=False, montage=False)
    summary["case"] = case
    summary["worker_wall_s"] = time.perf_counter() - start
    return summary


def case_file(out: Path, case: int) -> Path:
    return Path(out) / CASES_DIR / f"case_{case:03d}.json"


def _write_text(path: Path, text: str) -> None:
    """Written beside, then renamed into place: a reader never sees half a file."""
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(text)
    tmp.replace(path)


def _write_json(path: Path, data) -> None:
    _write_text(path, json.dumps(data, indent=2, default=float) + "\n")


def scenario_json(scenario: Scenario) -> str:
    """The scenario's every field as JSON, keys sorted: one text per scenario."""
    return json.dumps(dataclasses.asdict(scenario), sort_keys=True, indent=1) + "\n"


def campaign_manifest(base: Scenario, cases: int, seed: int, faults=()) -> dict:
    """What makes two campaigns the same: the seed, the number of cases, the base scenario and
    the faults cycled over the cases (listed only when there are any)."""
    manifest = {"seed": int(seed), "cases": int(cases),
                "base_scenario_sha256": hashlib.sha256(scenario_json(base).encode()).hexdigest()}
    if faults:
        manifest["faults"] = list(faults)
    return manifest


def assign_faults(cases: list[Scenario], faults) -> None:
    """Case k (from 1) gets the fault faults[(k - 1) % len(faults)] alone, cycled over the
    list (so `--cases 55 --faults all` runs each of the 11 faults in 5 cases), with the base
    scenario's parameters of that fault if it has them, else its defaults."""
    from hdlr.scenario.faults import FAULT_TYPES, FaultsConfig

    for k, scenario in enumerate(cases, start=1):
        if not faults:
            return
        name = faults[(k - 1) % len(faults)]
        section = getattr(scenario.faults, name) or FAULT_TYPES[name]()
        scenario.faults = FaultsConfig(**{name: section})


# The manifest's list of the smaller campaigns an extended one grew from (their ids): not part of
# what makes the campaign, so an extended campaign has the id of one run at its size at once.
EXTENDS = "extends"


def _campaign_id(manifest: dict) -> str:
    manifest = {k: v for k, v in manifest.items() if k != EXTENDS}
    return hashlib.sha256(json.dumps(manifest, sort_keys=True).encode()).hexdigest()[:16]


def finished_row(out: Path, case: int, campaign_ids) -> dict | None:
    """The case's row in out/cases, or None unless it is a finished case of this campaign (a
    readable row of this case and one of the campaign's ids, not an error row of the pool)."""
    row = _read_row(case_file(out, case))
    if row is None or row.get("case") != case or row.get("campaign") not in campaign_ids:
        return None
    return None if row.get("phase") == "error" else row


def write_cases_json(out: Path, campaign_ids=None) -> list[dict]:
    """Rewrites out/cases.json from every readable row in out/cases (of the campaign's ids when
    given), in case order, so it always holds every case finished so far."""
    rows = [row for path in sorted((Path(out) / CASES_DIR).glob("case_*.json"))
            if (row := _read_row(path)) is not None and "case" in row
            and (campaign_ids is None or row.get("campaign") in campaign_ids)]
    rows.sort(key=lambda r: r["case"])
    _write_json(Path(out) / "cases.json", rows)
    return rows


def _read_row(path: Path) -> dict | None:
    try:
        row = json.loads(path.read_text())
    except (OSError, ValueError):
        return None
    return row if isinstance(row, dict) else None


def run_campaign(cases: list[Scenario], out=None, workers: int = 1, ray_address: str | None = None,
                 progress: bool = False, *, todo: list[int] | None = None,
                 job: Callable[[int, Scenario], dict] = run_one, stamp: dict | None = None,
                 notes: dict[int, dict] | None = None, total: int | None = None) -> list[dict]:
    """Runs the cases (numbered from 1; only the numbers in `todo` if given) and returns their
    rows in case order. A case that raises, or whose worker dies, is tried once more; its row
    then holds `attempts` and `retried_after` (the first try's error). One that fails again gets
    a row with phase "error" and the error as its reason. Each row gets the keys of `stamp` and
    of `notes[case]`; with `out`, it is written to out/cases/case_NNN.json as soon as its case
    finishes, and out/cases.json is rewritten with it."""
    if out is not None:
        (Path(out) / CASES_DIR).mkdir(parents=True, exist_ok=True)
    numbers = list(range(1, len(cases) + 1)) if todo is None else list(todo)
    jobs = {k: (k, cases[k - 1]) for k in numbers}
    first_errors = {}
    if workers > 1 and ray_address is None and any(cases[k - 1].scene.renderer == "gl" for k in numbers):
        ensure_display()  # one virtual display for all the workers, which inherit DISPLAY

    def on_retry(key, error, attempt):
        first_errors.setdefault(key, error)

    rows = []
    for result in run_jobs(job, jobs, workers=workers, ray_address=ray_address, attempts=2,
                           on_retry=on_retry):
        if result.ok:
            row = dict(result.value)
        else:
            row = {"case": result.key, "success": False, "phase": "error", "reason": result.error}
        if result.attempts > 1:
            row["attempts"] = result.attempts
            row["retried_after"] = first_errors.get(result.key)
        row.update({k: v for k, v in (stamp or {}).items() if k != EXTENDS})
        row.update((notes or {}).get(result.key, {}))
        if out is not None:
            _write_json(case_file(out, result.key), row)
            write_cases_json(out, [(stamp or {}).get("campaign"), *((stamp or {}).get(EXTENDS) or ())])
        rows.append(row)
        if progress:
            _print_progress(row, total or len(cases))
    return sorted(rows, key=lambda r: r["case"])


def _print_progress(r: dict, total: int) -> None:
    notes = [f"{r['unsafe']} unsafe"] if r.get("unsafe") else []
    if not_converged(r):
        notes.append("NOT CONVERGED")
    if r.get("fault", "none") != "none":
        notes.append(f"fault {r['fault']}: {r.get('outcome')}")
    if r.get("attempts", 1) > 1:
        notes.append(f"retried after {r.get('retried_after')}")
    print(f"  case {r['case']}/{total}: {'ok' if r.get('success') else 'FAIL'} "
          f"({r.get('phase')}{': ' + r['reason'] if r.get('reason') else ''}) "
          f"{r.get('worker_wall_s', 0):.0f} s" + "".join(f"; {n}" for n in notes), flush=True)


def _grown(previous: dict, manifest: dict) -> bool:
    """`manifest` is `previous` with more cases and nothing else changed."""
    strip = lambda m: {k: v for k, v in m.items() if k not in ("cases", EXTENDS)}  # noqa: E731
    return strip(previous) == strip(manifest) and int(previous.get("cases", 0)) < int(manifest["cases"])


def _prepare_out(out: Path, manifest: dict, resume: bool, overwrite: bool, extend: bool = False) -> dict:
    """Refuses a folder of an earlier campaign unless `overwrite` (then clears it) or, for the
    same campaign, `resume` (or `extend`: the same campaign with fewer cases); writes the manifest
    and returns it (with `extends`, the ids of the smaller campaigns its finished rows may be of)."""
    if (resume or extend) and overwrite:
        raise ValueError("campaign: choose either --resume / --extend or --overwrite, not both")
    resume = resume or extend
    if out.exists() and not out.is_dir():
        raise ValueError(f"campaign: {out} exists and is not a folder")
    cases_dir = out / CASES_DIR
    earlier = sorted(cases_dir.glob("case_*.json")) if cases_dir.is_dir() else []
    cut_short = sorted(cases_dir.glob("*.tmp")) if cases_dir.is_dir() else []
    manifest_path = out / MANIFEST
    previous = None
    if manifest_path.exists():
        try:
            previous = json.loads(manifest_path.read_text())
        except ValueError as error:
            raise ValueError(f"campaign: {manifest_path} is unreadable ({error})") from error
    if resume:
        if earlier and previous is None:
            raise ValueError(f"campaign: {cases_dir} holds cases but {out} no {MANIFEST}: not a "
                             "campaign that can be resumed")
        same = previous is not None and _campaign_id(previous) == _campaign_id(manifest)
        if previous is not None and not same and not (extend and _grown(previous, manifest)):
            changed = ", ".join(f"{k} {previous.get(k)} -> {manifest.get(k)}"
                                for k in sorted(set(previous) | set(manifest) - {EXTENDS})
                                if previous.get(k) != manifest.get(k))
            grow = " (--extend grows a campaign to more cases)" if changed.startswith("cases ") and not extend else ""
            raise ValueError(f"campaign: {out} holds another campaign ({changed}){grow}; resume it with "
                             "its own settings, or choose another --out")
        if previous is not None:
            extends = list(previous.get(EXTENDS, ())) + ([] if same else [_campaign_id(previous)])
            manifest = {**manifest, EXTENDS: extends} if extends else manifest
        for path in cut_short:
            path.unlink()  # a write that was cut short: its case has no row and runs again
    elif earlier or previous is not None:
        if not overwrite:
            raise ValueError(f"campaign: {out} holds an earlier campaign ({len(earlier)} cases in "
                             f"{cases_dir}); pass --resume to finish it, --overwrite to replace it, "
                             "or choose another --out")
        for path in earlier + cut_short + [out / name for name in (MANIFEST, BASE_SCENARIO, *RESULT_FILES)]:
            path.unlink(missing_ok=True)
    (out / CASES_DIR).mkdir(parents=True, exist_ok=True)
    _write_json(manifest_path, manifest)
    return manifest


def campaign(base: Scenario, cases: int, seed: int, out, workers: int = 2, ray_address: str | None = None,
             progress: bool = True, overwrite: bool = False, resume: bool = False,
             job: Callable[[int, Scenario], dict] = run_one, faults=(), extend: bool = False
             ) -> tuple[list[dict], str, dict]:
    """`hdlr campaign`: makes and runs the cases, writes cases/case_NNN.json (and cases.json) as
    each finishes, then rebuilds cases.json, summary.json, table.md and table.json from all case
    files; returns (rows, Markdown table, mean row over the successful cases, with `success`
    "k/n", `unsafe` the total and `failed`).

    Refuses an `out` that holds an earlier campaign unless `overwrite` (finished cases are
    never overwritten by accident) or `resume`: then only the cases without a finished row are
    run (an error row is run again, its error kept as `earlier_error`), and `out` must hold
    the same campaign (seed, cases, base scenario); `extend` also takes a folder of the same
    campaign with fewer cases and runs the cases it lacks. `job(case, scenario) -> row` runs one case
    (default `run_one`; tests pass another module-level function). With `faults` (names from
    hdlr.scenario.faults), case k runs with fault k cycled over the list (`assign_faults`), and
    faults.json (fault -> outcome counts) and faults.md (the fault x outcome table) are written."""
    out = Path(out)
    faults = list(faults)
    manifest = _prepare_out(out, campaign_manifest(base, cases, seed, faults), resume, overwrite, extend)
    _write_text(out / BASE_SCENARIO, scenario_json(base))
    stamp = {"campaign": _campaign_id(manifest), "code": code_version(), EXTENDS: manifest.get(EXTENDS, [])}
    ids = {stamp["campaign"], *stamp[EXTENDS]}
    scenarios = make_cases(base, cases, seed)
    assign_faults(scenarios, faults)
    kept = [k for k in range(1, cases + 1) if finished_row(out, k, ids) is not None]
    todo = [k for k in range(1, cases + 1) if k not in kept]
    notes = {k: {"earlier_error": row.get("reason")} for k in todo
             if (row := _read_row(case_file(out, k))) is not None and row.get("phase") == "error"}
    if faults:  # an error row, too, says which fault its case ran with
        for k in todo:
            notes.setdefault(k, {})["fault"] = case_fault(scenarios[k - 1])
    if progress and kept:
        grown = f" (extended from {len(stamp[EXTENDS])} smaller campaign(s))" if stamp[EXTENDS] else ""
        print(f"  resuming: {len(kept)} of {cases} cases already finished, {len(todo)} to run{grown}", flush=True)
    start = time.perf_counter()
    if todo:
        run_campaign(scenarios, out, workers, ray_address, progress=progress, todo=todo, job=job,
                     stamp=stamp, notes=notes, total=cases)
    wall = time.perf_counter() - start
    rows = []
    for k in range(1, cases + 1):
        row = json.loads(case_file(out, k).read_text())
        if row.get("campaign") not in ids:
            raise RuntimeError(f"campaign: {case_file(out, k)} is not a row of this campaign")
        rows.append(row)
    header = campaign_header(base, rows, seed)
    estimators, odometry = header["estimator"], header["odometry"]
    table, table_json = campaign_table(rows, header)
    mean = table_json["mean"]
    _write_json(out / "cases.json", rows)
    _write_json(out / "table.json", json_ready(table_json))
    _write_json(out / "summary.json", json_ready({
        "cases": len(rows), "seed": seed, "sensing": header["sensing"], "pose_mode": header["pose_mode"],
        "estimator": estimators, "odometry": odometry, "header": header,
        "mean": mean, "max": table_json["max"], "unsafe": mean["unsafe"],
        "campaign": {**manifest, "id": stamp["campaign"]},
        "resumed_cases": kept, "retried_cases": [r["case"] for r in rows if r.get("attempts", 1) > 1],
        "failed_cases": [r["case"] for r in rows if not r.get("success")],
        "failures": table_json["failures"], "not_converged": table_json["not_converged"], "wall_time_s": wall}))
    note = ("ORACLE estimator: ground truth + configured noise, not a perception result. "
            if "oracle" in estimators else "")
    if odometry == "oracle":
        note += "ORACLE odometry: true camera pose + noise, not visual odometry. "
    _write_text(out / "table.md",
                f"# hdlr campaign: {len(rows)} cases; {table_heading(header)}\n\n{note}Means and "
                "maxima over the successful cases; failures listed apart. T1 = the paper's Table 1 "
                "(|Euler XYZ| orientation error, last 5 s), T2 = Table 2 (calibration matching "
                "residual, mean), T3 = Table 3 (|position error| in the camera frame, last 5 s); "
                "cal rot = calibrated camera rotation against the kinematic one with the true mount; "
                "true = peg tip to hole centre in the hole frame and peg axis to hole normal, from "
                "the simulator; unsafe = unsafe motions counted from the logged references and the "
                "true geometry (hdlr.experiments.safety), "
                f"{mean['unsafe']} in all.\n\n" + table + "\n")
    if faults:
        _write_json(out / "faults.json", fault_counts(rows))
        _write_text(out / "faults.md", f"# hdlr campaign faults: {len(rows)} cases, seed {seed}, "
                    f"estimator {', '.join(estimators)}, odometry {odometry}\n\n{note}One fault "
                    "per case, cycled over the list; outcomes as in docs/faults.md. "
                    + oracle_note(rows) + "\n\n" + fault_table(rows) + "\n")
    return rows, table, mean


def campaign_header(base: Scenario, rows: list[dict], seed: int) -> dict:
    """What a campaign ran with, for its table and the side-by-side one: the sensing preset (the
    rows' `sensing`, else the base scenario's), the pose estimation mode, estimator, odometry,
    renderer and appearance family, seed and its role, and the commit(s) the rows ran at."""
    estimators = sorted({str(r.get("estimator", "?")) for r in rows})
    sensing = sorted({str(r["sensing"]) for r in rows if r.get("sensing")}) or [base.sensing.preset]
    rgbd = base.perception.network.depth_refine
    codes = {json.dumps(r["code"], sort_keys=True) for r in rows if r.get("code")}
    code = json.loads(codes.pop()) if len(codes) == 1 else {"commit": None, "hdlr_modified": None}
    if len(codes) > 1:  # a campaign resumed after a change: each row names its own commit
        code["mixed"] = sorted(str(json.loads(c).get("commit")) for c in codes)
    return {"sensing": ", ".join(sensing),
            "pose_mode": "oracle" if estimators == ["oracle"] else ("RGB-D" if rgbd else "RGB-only"),
            "estimator": estimators, "odometry": base.perception.odometry, "renderer": base.scene.renderer,
            "appearance": base.scene.appearance, "seed": int(seed),
            "seed_role": seed_role(seed), "code": code, "mode": base.sequencer.mode}
