"""Scenario section `faults`: the faults injected into one case (issue 14, item 4).

Every fault is absent (None) by default and then adds nothing to the diagram. Giving a fault's
section, even empty, turns it on: ``hdlr run --scenario-text '{faults: {camera_blackout: {}}}'``.

When a fault strikes is counted from the start of a task phase (`phase`: "orientation",
"calibration" or "position"; "" counts from the simulation's start), because the phases start at
different times in every campaign case: "1 s into the position phase" lands mid-approach in every
case, where a fixed time would fall in a different phase from case to case. The defaults put each
fault where it matters (docs/faults.md lists the expected outcome of each). The image faults act on
the pose-estimation stream, and on the odometry stream too when their phase is calibration.
"""

import dataclasses
import math


@dataclasses.dataclass
class FaultTiming:
    # The task phase the start counts from ("" = the simulation's start).
    phase: str = "position"
    # Seconds after the phase starts (s).
    start_s: float = 1.0
    # How long the fault lasts (s); inf = to the end of the case.
    duration_s: float = 2.0


@dataclasses.dataclass
class CameraBlackout(FaultTiming):
    """The camera delivers black images with no depth (a cable or power glitch)."""


@dataclasses.dataclass
class FrozenFrame(FaultTiming):
    """The camera repeats the last frame before the fault (a hung driver)."""


@dataclasses.dataclass
class DepthDropout(FaultTiming):
    """The depth image has no returns (0 m) in a rectangle of the image."""

    duration_s: float = 3.0
    # The rectangle as fractions of the image: [u_low, v_low, u_high, v_high] (0..1); the
    # default covers the image centre, where the slab is.
    region: list[float] = dataclasses.field(default_factory=lambda: [0.25, 0.25, 0.75, 0.75])


@dataclasses.dataclass
class LightingChange(FaultTiming):
    """A sudden photometric step (a cloud, a floodlight switched): the colour images scaled by
    `gain` from the fault's start to its end."""

    duration_s: float = math.inf
    # Multiplies every colour channel (1 = unchanged); 0.35 is a drop to about a third.
    gain: float = 0.35


@dataclasses.dataclass
class Occluder(FaultTiming):
    """A board (real geometry in the scene, seen by every camera) crossing the view between the
    camera and the slab, from one side of the image to the other over `duration_s`."""

    # Distance of the board in front of the camera along its optical axis (m).
    distance_m: float = 0.6
    # Board size across and along the sweep, and thickness (m).
    size_m: list[float] = dataclasses.field(default_factory=lambda: [0.35, 0.6, 0.02])


@dataclasses.dataclass
class LatencySpike(FaultTiming):
    """Perception estimates arrive `extra_latency_s` later than usual during the fault."""

    # Extra delay of every estimate published during the fault (s).
    extra_latency_s: float = 2.0


@dataclasses.dataclass
class NanEstimate(FaultTiming):
    """Every pose the estimator publishes during the fault is NaN (a numerical failure)."""

    # One perception period (0.3 s): one or two NaN publications.
    duration_s: float = 0.35


@dataclasses.dataclass
class OdometryFailure(FaultTiming):
    """The odometry's input fails mid-calibration: garbage frames (uniform noise in colour and
    depth) on the visual odometry's stream, or, with the oracle odometry, its camera pose frozen
    (tracking lost)."""

    phase: str = "calibration"
    start_s: float = 1.0
    # 3 s of the ~9.6 s recording: about 30 % of the frames, more than the calibrator accepts
    # failed (calibration.max_vo_failure_fraction, 20 %).
    duration_s: float = 3.0
    # Seed offset of the garbage frames (combined with the scenario seed).
    seed: int = 11


@dataclasses.dataclass
class EncoderSpike(FaultTiming):
    """One joint's encoder reads `magnitude_deg` off for `duration_s` (an electrical spike)."""

    # A few encoder samples (s).
    duration_s: float = 0.02
    # Active joint index 0..5 (JOINT_NAMES order) and the size of the spike (deg).
    joint: int = 1
    magnitude_deg: float = 3.0


@dataclasses.dataclass
class ValveStuck(FaultTiming):
    """One valve's spool ignores its command during the fault: held at the command it had when
    the fault began ("stuck") or driven to `opening` ("saturated")."""

    # Active joint index 0..5 (JOINT_NAMES order).
    joint: int = 1
    # "stuck" or "saturated".
    mode: str = "stuck"
    # The normalized opening of a saturated spool (-1..1).
    opening: float = 1.0


@dataclasses.dataclass
class SlabBump(FaultTiming):
    """The slab is knocked `offset_m` along its own x axis (in its face plane) at the fault's
    start and stays there; nothing tells the controller, only the camera sees it."""

    duration_s: float = math.inf
    # Displacement along the slab's x axis (m): 20 mm.
    offset_m: float = 0.02


@dataclasses.dataclass
class FaultsConfig:
    camera_blackout: CameraBlackout | None = None
    frozen_frame: FrozenFrame | None = None
    depth_dropout: DepthDropout | None = None
    lighting_change: LightingChange | None = None
    occluder: Occluder | None = None
    latency_spike: LatencySpike | None = None
    nan_estimate: NanEstimate | None = None
    odometry_failure: OdometryFailure | None = None
    encoder_spike: EncoderSpike | None = None
    valve_stuck: ValveStuck | None = None
    slab_bump: SlabBump | None = None

    def enabled(self) -> list[str]:
        """Names of the faults that are on, in declaration order."""
        return [f.name for f in dataclasses.fields(self) if getattr(self, f.name) is not None]


FAULT_NAMES = tuple(f.name for f in dataclasses.fields(FaultsConfig))
FAULT_TYPES = {f.name: f.type.__args__[0] for f in dataclasses.fields(FaultsConfig)}
