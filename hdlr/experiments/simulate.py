"""The one simulation harness every experiment runs through (move, calibration, positioning).

`simulate` does what drake's ``examples/hardware_sim`` run function does, plus what a user of a
long case needs: it creates the context, samples every random element from the scenario's seed
(``diagram.SetRandomContext``), puts the crane at rest at its initial joint angles, frames and
records the Meshcat replay, and advances in steps, calling back after each one (loggers) until an
end time or a stop condition, showing its progress. It returns the context at the end and the
replay as a self-contained HTML page.
"""

from __future__ import annotations

import dataclasses
import math
import sys
import time
from collections.abc import Callable, Iterable

import numpy as np
from pydrake.common import RandomGenerator
from pydrake.multibody.tree import BodyIndex
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import Context, Diagram

from hdlr.diagrams.crane_station import BASE_BODY, CraneStation, set_crane_configuration
from hdlr.scenario import Scenario

# Meshcat's default perspective camera (three.js): vertical field of view, degrees.
MESHCAT_FIELD_OF_VIEW_DEG = 75.0


@dataclasses.dataclass
class Simulation:
    """What `simulate` leaves behind."""

    simulator: Simulator
    context: Context  # the diagram's root context at the end time
    sim_time_s: float
    wall_time_s: float  # wall time of the stepping alone (not the set-up or the replay)
    replay: str | None  # Meshcat StaticHtml of the recording; None without a meshcat


class Progress:
    """How far a simulation has come, readable wherever stderr goes: a tqdm bar on a terminal;
    otherwise (a log file, a pipe, a campaign worker) one plain line every `interval_s` of wall
    time and one at the end, never thousands of carriage-return updates."""

    def __init__(self, label: str, end_time: float = math.inf, stream=None,
                 interval_s: float = 5.0, clock: Callable[[], float] = time.perf_counter):
        self.label = label
        self.end_time = end_time
        self.stream = stream if stream is not None else sys.stderr
        self.interval_s = interval_s
        self.clock = clock
        self.start = clock()
        self.last_line = self.start
        self.bar = None
        isatty = getattr(self.stream, "isatty", None)
        if isatty is not None and isatty():
            from tqdm import tqdm

            total = round(end_time, 1) if math.isfinite(end_time) else None
            self.bar = tqdm(total=total, desc=label, unit="sim s", file=self.stream,
                            bar_format="{desc}: {n:.1f}" + ("/{total:.1f}" if total else "")
                            + " sim s [{elapsed}] {postfix}")

    def update(self, sim_time: float, note: str = "") -> None:
        if self.bar is not None:
            self.bar.n = round(sim_time, 1)
            self.bar.set_postfix_str(note[:60], refresh=False)
            self.bar.refresh()
            return
        now = self.clock()
        if now - self.last_line >= self.interval_s:
            self.last_line = now
            self._line(sim_time, now, note)

    def close(self, sim_time: float, note: str = "") -> None:
        if self.bar is not None:
            self.update(sim_time, note)
            self.bar.close()
            return
        self._line(sim_time, self.clock(), "finished" + (f" ({note.strip()})" if note else ""))

    def _line(self, sim_time: float, now: float, note: str) -> None:
        wall = now - self.start
        total = f"/{self.end_time:.1f}" if math.isfinite(self.end_time) else ""
        rate = f", {sim_time / wall:.2f}x realtime" if wall > 0 else ""
        print(f"{self.label}: {sim_time:.1f}{total} sim s, {wall:.0f} s wall{rate}"
              + (f"; {note.strip()}" if note else ""), file=self.stream, flush=True)


def loopback_meshcat():
    """A Meshcat server listening on localhost only (Drake's default listens on every interface):
    the replay recorder of `hdlr move`, `hdlr run`, the tests and the notebooks."""
    from pydrake.geometry import Meshcat, MeshcatParams

    return Meshcat(MeshcatParams(host="localhost"))


def initial_configuration(scenario: Scenario, station: CraneStation) -> np.ndarray:
    """The active joint angles the case starts at (rad), checked against the joint limits."""
    q0 = np.radians(scenario.crane.initial_joint_angles_deg)
    if not station.kinematics.within_limits(q0):
        raise ValueError("crane.initial_joint_angles_deg is outside the joint limits: "
                         f"{list(scenario.crane.initial_joint_angles_deg)}")
    return q0


def scene_points_W(station: CraneStation, context: Context) -> np.ndarray:
    """Points a replay view must hold (N×3, in W), the crane base first: the origin of every
    body of the plant (the crane's links out to the wrist, the peg and the slab where the diagram
    has them) and the tcp frame, where the camera is, at the configuration in `context`."""
    plant = station.plant
    plant_context = plant.GetMyContextFromRoot(context)
    base = plant.GetBodyByName(BASE_BODY, station.model)
    bodies = [base] + [plant.get_body(BodyIndex(i)) for i in range(1, plant.num_bodies())
                       if BodyIndex(i) != base.index()]
    points = [plant.EvalBodyPoseInWorld(plant_context, body).translation() for body in bodies]
    points.append(plant.EvalBodyPoseInWorld(plant_context, base).multiply(
        station.tcp_probe.X_AF_output.Eval(station.tcp_probe.GetMyContextFromRoot(context))
    ).translation())
    return np.asarray(points, dtype=float)


def replay_camera_pose(points_W: np.ndarray, margin: float = 0.3, azimuth_deg: float = 145.0,
                       elevation_deg: float = 30.0) -> tuple[np.ndarray, np.ndarray]:
    """(p_W camera, p_W target) of a perspective view that holds every point, the first being
    the crane base: aimed at the centre of their bounding box, from `azimuth_deg` about Wz off
    the base-to-centre direction and `elevation_deg` above it, far enough for their bounding
    sphere (plus `margin` m for the bodies around their origins) to fit Meshcat's field of view.
    The default looks from behind the base and off to its side, over the boom to the work: the
    room's walls enclose the work side, so a view from there would see a wall."""
    points_W = np.asarray(points_W, dtype=float).reshape(-1, 3)
    target = (points_W.min(axis=0) + points_W.max(axis=0)) / 2
    radius = float(np.max(np.linalg.norm(points_W - target, axis=1))) + margin
    reach = target[:2] - points_W[0, :2]
    heading = math.atan2(reach[1], reach[0]) if np.linalg.norm(reach) > 1e-6 else 0.0
    azimuth = heading + math.radians(azimuth_deg)
    elevation = math.radians(elevation_deg)
    distance = radius / math.sin(math.radians(MESHCAT_FIELD_OF_VIEW_DEG) / 2)
    direction = np.array([math.cos(elevation) * math.cos(azimuth),
                          math.cos(elevation) * math.sin(azimuth), math.sin(elevation)])
    return target + distance * direction, target


def simulate(diagram: Diagram, scenario: Scenario, station: CraneStation, *,
             end_time: float | Callable[[Context], float] = math.inf,
             stop: Callable[[Context], bool] | None = None,
             step_s: float = 0.1,
             events: Iterable[tuple[float, Callable[[Context], None]]] = (),
             on_step: Callable[[Context], None] | None = None,
             prepare: Callable[[Context], None] | None = None,
             meshcat=None,
             progress: bool = False,
             label: str = "simulate",
             progress_note: Callable[[Context], str] | None = None,
             progress_stream=None,
             progress_interval_s: float = 5.0) -> Simulation:
    """Simulates `diagram` (which holds the crane `station`) from the scenario's initial state.

    Set-up: a default context, every random element drawn from ``scenario.random_seed``
    (``SetRandomContext``: encoder noise, odometry noise, …), the crane at rest at
    ``crane.initial_joint_angles_deg`` (ValueError outside the joint limits), then
    ``prepare(context)`` (fix inputs, refuse a goal), then ``Simulator.Initialize``.

    Stepping: ``on_step(context)`` runs at the start and after every step of at most `step_s`;
    each ``(time, action)`` in `events` runs once when the simulation reaches that time (steps
    stop exactly there). It ends when ``stop(context)`` is true or the time reaches `end_time`,
    a number or ``end_time(context)`` re-evaluated after each step (e.g. infinite until the task
    finishes, then its finish time plus a hold); steps never pass it.

    With `meshcat` (and the station's visualizer) the view is framed on the scene before the
    replay is recorded, so the saved page opens on the crane, the camera and the work piece.
    With `progress`, a `Progress` display on `progress_stream` (stderr), noted by
    ``progress_note(context)``.
    """
    context = diagram.CreateDefaultContext()
    diagram.SetRandomContext(context, RandomGenerator(scenario.random_seed))
    set_crane_configuration(station, context, initial_configuration(scenario, station))
    if prepare is not None:
        prepare(context)
    simulator = Simulator(diagram, context)
    simulator.Initialize()
    visualizer = station.visualizer if meshcat is not None else None
    if visualizer is not None:
        meshcat.SetCameraPose(*replay_camera_pose(scene_points_W(station, context)))
        visualizer.StartRecording(False)

    pending: list[tuple[float, Callable]] = sorted(events, key=lambda event: event[0])

    def current_end() -> float:
        return end_time(context) if callable(end_time) else end_time

    display = None
    if progress:
        display = Progress(label, end_time if not callable(end_time) else math.inf,
                           progress_stream, progress_interval_s)
    wall_start = time.perf_counter()
    while True:
        while pending and pending[0][0] <= context.get_time() + 1e-12:
            pending.pop(0)[1](context)
        if on_step is not None:
            on_step(context)
        t = context.get_time()
        end = current_end()
        if (stop is not None and stop(context)) or t >= end - 1e-9:
            break
        target = min(t + step_s, end, pending[0][0] if pending else math.inf)
        simulator.AdvanceTo(target)
        if display is not None:
            display.update(context.get_time(), progress_note(context) if progress_note else "")
    wall = time.perf_counter() - wall_start
    if display is not None:
        display.close(context.get_time(), progress_note(context) if progress_note else "")

    replay = None
    if visualizer is not None:
        visualizer.StopRecording()
        visualizer.PublishRecording()
        replay = meshcat.StaticHtml()
    return Simulation(simulator, context, context.get_time(), wall, replay)

