"""The servo's loop gain against the boom's bending, measured on the flexible crane (no camera).

In the servo mode every tracked frame asks for the goal g = x_kin(t_k) + R_BC p_C(t_k) (hdlr.servo):
for a camera that measures the true error, g = target − b(t_k), where b = x_true − x_kin is what the
rigid kinematics of the encoders get wrong — the boom's static bending and its dynamic deflection.
The reference is the low-passed goal, r = F·g, and the crane turns the reference into b = H_b·r, so
the only loop is L = −F·H_b. By the small-gain theorem it is stable when |F(f)|·|H_b(f)| < 1 at
every frequency; the gain margin is 1 / max_f |L(f)|.

H_b is measured here: the reference is streamed at the servo's rate (30 Hz, through the quintic /
resolved-rate / joint-control chain exactly as the servo streams it) as r(t) = r0 + A sin(2π f t)
along one direction of the base (or a turn about one axis of the tool), and b's component at f is
fitted after a warm-up (the norm of its three components' amplitudes, per unit of the driven one:
the bending answers a sideways motion with droop too). |F(f)| = 1 / sqrt(1 + (2π f τ)²) is the
servo's first-order filter. The quintic chain is inside H_b: each streamed goal plans a quintic of at
least trajectory.min_duration_s, which is what keeps the reference's energy off the bending mode.
Writes benchmarks/results/bench_servo_margin.json.

    .venv/bin/python benchmarks/bench_servo_margin.py [--amplitude-mm 5] [--cycles 4]
"""

import argparse
import json
import math
import time
from pathlib import Path

import numpy as np
from pydrake.common.eigen_geometry import AngleAxis
from pydrake.math import RigidTransform, RotationMatrix

from hdlr.diagrams.crane_control import make_control_diagram
from hdlr.experiments.simulate import initial_configuration, simulate
from hdlr.kinematics import so3_log
from hdlr.scenario import load_scenario

FREQUENCIES_HZ = [0.25, 0.5, 1.0, 1.5, 2.0, 2.5, 2.7, 2.9, 3.1, 3.5, 4.0, 5.0]
# (name, base direction of the translation or None, tool axis of the rotation or None)
AXES = [("x_B", [1.0, 0.0, 0.0], None), ("z_B", [0.0, 0.0, 1.0], None), ("turn_x_T", None, [1.0, 0.0, 0.0])]


def fit_amplitude(t, y, f):
    """Amplitude of y's component at f (least squares on sin, cos and a line)."""
    w = 2 * math.pi * f
    A = np.column_stack([np.sin(w * t), np.cos(w * t), np.ones_like(t), t])
    c = np.linalg.lstsq(A, y, rcond=None)[0]
    return float(math.hypot(c[0], c[1]))


def measure(scenario, f, axis, amplitude_m, amplitude_rad, cycles, warmup_s):
    """|H_b(f)| along one axis: fitted amplitude of the kinematic model's error over the streamed one."""
    name, direction, tool_axis = axis
    diagram, control = make_control_diagram(scenario)
    station = control.station
    X0 = station.kinematics.X_BT(initial_configuration(scenario, station))
    port = diagram.GetInputPort("X_BT_ref")
    period = scenario.sequencer.servo.period_s
    end = warmup_s + cycles / f
    samples = []

    def reference(t):
        s = math.sin(2 * math.pi * f * t)
        if direction is not None:
            return RigidTransform(X0.rotation(), X0.translation() + amplitude_m * s * np.asarray(direction))
        turn = RotationMatrix(AngleAxis(amplitude_rad * s, np.asarray(tool_axis, float)))
        return RigidTransform(X0.rotation() @ turn, X0.translation())

    times = np.arange(0.0, end, period)
    events = [(t, lambda context, t=t: port.FixValue(context, reference(t))) for t in times]

    def on_step(context):
        # Copies: Eval returns the cache's value, which the next step overwrites.
        X_true = RigidTransform(diagram.GetOutputPort("X_BT_true").Eval(context))
        X_kin = RigidTransform(diagram.GetOutputPort("X_BT_measured").Eval(context))
        samples.append((context.get_time(), X_true, X_kin))

    simulate(diagram, scenario, station, end_time=end, step_s=0.01, events=events,
             prepare=lambda context: port.FixValue(context, X0), on_step=on_step)
    t = np.array([s[0] for s in samples])
    keep = t >= warmup_s
    # b in all three components (the bending answers a sideways motion with droop too): the norm of
    # the per-component amplitudes at f; the tracking along the driven direction only.
    if direction is not None:
        u = np.asarray(direction)
        b = np.array([Xt.translation() - Xk.translation() for _, Xt, Xk in samples])
        y = np.array([(Xk.translation() - X0.translation()) @ u for _, _, Xk in samples])
        scale = amplitude_m
    else:
        u = np.asarray(tool_axis)
        b = np.array([so3_log(Xk.rotation().matrix().T @ Xt.rotation().matrix()) for _, Xt, Xk in samples])
        y = np.array([so3_log(X0.rotation().matrix().T @ Xk.rotation().matrix()) @ u for _, _, Xk in samples])
        scale = amplitude_rad
    h_b = math.sqrt(sum(fit_amplitude(t[keep], b[keep, i], f) ** 2 for i in range(3)))
    return h_b / scale, fit_amplitude(t[keep], y[keep], f) / scale


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--amplitude-mm", type=float, default=5.0)
    parser.add_argument("--amplitude-deg", type=float, default=0.3)
    parser.add_argument("--cycles", type=int, default=4)
    parser.add_argument("--warmup-s", type=float, default=2.0)
    parser.add_argument("--out", default="benchmarks/results/bench_servo_margin.json")
    args = parser.parse_args()
    scenario = load_scenario(data=["{sequencer: {mode: servo}}"])
    tau = scenario.sequencer.servo.filter_time_constant_s
    start = time.perf_counter()
    rows = []
    for axis in AXES:
        for f in FREQUENCIES_HZ:
            h_b, h_y = measure(scenario, f, axis, 1e-3 * args.amplitude_mm, math.radians(args.amplitude_deg),
                               args.cycles, args.warmup_s)
            F = 1.0 / math.sqrt(1.0 + (2 * math.pi * f * tau) ** 2)
            rows.append({"axis": axis[0], "frequency_hz": f, "H_b": h_b, "H_tracking": h_y, "F": F,
                         "loop_gain": F * h_b})
            print(f"{axis[0]:9s} {f:4.2f} Hz  |H_b| {h_b:7.4f}  |tracking| {h_y:6.3f}  |F| {F:6.3f}  "
                  f"|L| {F * h_b:7.4f}", flush=True)
    worst = max(rows, key=lambda r: r["loop_gain"])
    result = {
        "filter_time_constant_s": tau,
        "servo_period_s": scenario.sequencer.servo.period_s,
        "amplitude_mm": args.amplitude_mm, "amplitude_deg": args.amplitude_deg,
        "max_loop_gain": worst["loop_gain"], "at": {"axis": worst["axis"], "frequency_hz": worst["frequency_hz"]},
        "gain_margin": 1.0 / worst["loop_gain"] if worst["loop_gain"] > 0 else math.inf,
        "gain_margin_db": 20 * math.log10(1.0 / worst["loop_gain"]) if worst["loop_gain"] > 0 else math.inf,
        "rows": rows,
        "wall_s": time.perf_counter() - start,
        "command": "python benchmarks/bench_servo_margin.py",
    }
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    Path(args.out).write_text(json.dumps(result, indent=1) + "\n")
    print(f"max |L| {worst['loop_gain']:.4f} ({worst['axis']}, {worst['frequency_hz']} Hz): gain margin "
          f"{result['gain_margin']:.1f} ({result['gain_margin_db']:.1f} dB); wrote {args.out}")


if __name__ == "__main__":
    main()
