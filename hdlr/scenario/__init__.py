"""Scenario dataclasses: one YAML file describes one simulated case.

Loaded with `pydrake.common.yaml.yaml_load_typed`, so a misspelled key is an error that names
the key, and everything left out keeps the default written here. Angles in YAML are degrees
where the field name says `_deg`; everything else is SI.
"""


import dataclasses
from collections.abc import Sequence
from pathlib import Path

from pydrake.common.yaml import yaml_dump_typed, yaml_load_typed

from hdlr.consistency import ConsistencyConfig
from hdlr.gma import GmaConfig
from hdlr.scenario.crane import (
    CraneConfig,
    EncoderConfig,
    HydraulicsConfig,
    JointControlConfig,
    MoveConfig,
    ResolvedRateConfig,
    TrajectoryConfig,
    VisualizationConfig,
)
from hdlr.scenario.faults import FaultsConfig
from hdlr.scenario.sensing import SensingConfig, sensing_preset
from hdlr.scenario.task import CalibrationSection, CaseConfig, PerceptionConfig
from hdlr.scenario.vision import CameraConfig, SceneConfig, odometry_camera
from hdlr.sequencing import SequencerConfig

SCENARIOS_DIR = Path(__file__).resolve().parent.parent / "scenarios"
DEFAULT_SCENARIO = SCENARIOS_DIR / "default.yaml"


@dataclasses.dataclass
class Scenario:
    random_seed: int = 0
    crane: CraneConfig = dataclasses.field(default_factory=CraneConfig)
    hydraulics: HydraulicsConfig = dataclasses.field(default_factory=HydraulicsConfig)
    joint_control: JointControlConfig = dataclasses.field(default_factory=JointControlConfig)
    resolved_rate: ResolvedRateConfig = dataclasses.field(default_factory=ResolvedRateConfig)
    trajectory: TrajectoryConfig = dataclasses.field(default_factory=TrajectoryConfig)
    encoder: EncoderConfig = dataclasses.field(default_factory=EncoderConfig)
    move: MoveConfig = dataclasses.field(default_factory=MoveConfig)
    visualization: VisualizationConfig = dataclasses.field(default_factory=VisualizationConfig)
    # The eye-in-hand RGB-D camera: the 1280x720 stream for detection and pose estimation,
    # and the 640x480 stream for visual odometry, both at the crane's `tcp` frame.
    camera: CameraConfig = dataclasses.field(default_factory=CameraConfig)
    odometry_camera: CameraConfig = dataclasses.field(default_factory=odometry_camera)
    # Room, lights, the slab's placement and the peg's mount on the wrist flange.
    scene: SceneConfig = dataclasses.field(default_factory=SceneConfig)
    # What the real camera makes of the renders (noise, lens, timing) and its mounting error on
    # the wrist (hdlr/scenario/sensing.py, docs/sensing.md): preset ideal | realistic | harsh.
    sensing: SensingConfig = dataclasses.field(default_factory=SensingConfig)
    # Motion-based camera-to-robot calibration: the path, its execution, the visual odometry
    # and the matching.
    calibration: CalibrationSection = dataclasses.field(default_factory=CalibrationSection)
    # The vision-based positioning task (hdlr/scenario/task.py): the pose
    # estimator and its period and latency, the consistency checks, the GMA filter, the task
    # sequencer's tolerances and limits, and how `hdlr campaign` varies the cases.
    perception: PerceptionConfig = dataclasses.field(default_factory=PerceptionConfig)
    consistency: ConsistencyConfig = dataclasses.field(default_factory=ConsistencyConfig)
    gma: GmaConfig = dataclasses.field(default_factory=GmaConfig)
    sequencer: SequencerConfig = dataclasses.field(default_factory=SequencerConfig)
    case: CaseConfig = dataclasses.field(default_factory=CaseConfig)
    # Faults injected into the case (hdlr/scenario/faults.py, docs/faults.md); none by default.
    faults: FaultsConfig = dataclasses.field(default_factory=FaultsConfig)


def load_scenario(filename: str | Path | None = None, *,
                  data: str | Sequence[str] | None = None) -> Scenario:
    """The scenario of a YAML file (default: hdlr/scenarios/default.yaml) with the YAML
    overrides in `data` applied on top, in order (like drake's hardware_sim `--scenario_text`):
    ``load_scenario(data="sequencer: {hole_index: 2}")`` is the default scenario with hole 2.

    Raises FileNotFoundError for a missing file and ValueError naming the offending key for a
    key the schema does not know.
    """
    path = Path(filename) if filename is not None else DEFAULT_SCENARIO
    if not path.is_file():
        raise FileNotFoundError(f"scenario file not found: {path}")
    texts = [(str(path), path.read_text())]
    if data is not None:
        texts += [("override", data)] if isinstance(data, str) else [
            ("override", text) for text in data]
    scenario = Scenario()
    for name, text in texts:
        preset = _sensing_preset_of(text)
        if preset is not None:  # the preset resets the whole section, then the layer's keys apply
            try:
                scenario.sensing = sensing_preset(preset)
            except ValueError as error:
                raise ValueError(f"invalid scenario ({name}): {error}") from None
        try:
            scenario = yaml_load_typed(schema=Scenario, data=text, defaults=scenario)
        except RuntimeError as error:
            raise ValueError(f"invalid scenario ({name}): {error}") from None
    validate_scenario(scenario)
    return scenario


def _sensing_preset_of(text: str):
    """The `sensing.preset` a YAML layer sets, or None."""
    import yaml

    try:
        tree = yaml.safe_load(text)
    except yaml.YAMLError:
        return None  # yaml_load_typed reports it with its position
    sensing = tree.get("sensing") if isinstance(tree, dict) else None
    preset = sensing.get("preset") if isinstance(sensing, dict) else None
    return str(preset) if preset is not None else None


def scenario_text(scenario: Scenario) -> str:
    """The scenario as YAML (every field), loadable again with `load_scenario(data=...)`."""
    return yaml_dump_typed(scenario)


def validate_scenario(scenario: Scenario) -> None:
    """Check the sizes and signs that the YAML schema cannot express."""
    six_vectors = {
        "crane.initial_joint_angles_deg": scenario.crane.initial_joint_angles_deg,
        "hydraulics.valve_time_constant_s": scenario.hydraulics.valve_time_constant_s,
        "hydraulics.max_velocity_rad_s": scenario.hydraulics.max_velocity_rad_s,
        "hydraulics.cylinder_stiffness": scenario.hydraulics.cylinder_stiffness,
        "hydraulics.cylinder_damping": scenario.hydraulics.cylinder_damping,
        "joint_control.gain": scenario.joint_control.gain,
        "joint_control.time_constant_s": scenario.joint_control.time_constant_s,
    }
    for name, values in six_vectors.items():
        if len(values) != 6:
            raise ValueError(f"{name} needs 6 values (one per active joint), got {len(values)}")
    positive = {
        "crane.time_step": scenario.crane.time_step,
        "trajectory.max_linear_velocity": scenario.trajectory.max_linear_velocity,
        "trajectory.max_linear_acceleration": scenario.trajectory.max_linear_acceleration,
        "trajectory.max_angular_velocity": scenario.trajectory.max_angular_velocity,
        "trajectory.max_angular_acceleration": scenario.trajectory.max_angular_acceleration,
        "encoder.resolution_rad": scenario.encoder.resolution_rad,
    }
    for name, value in positive.items():
        if not value > 0.0:
            raise ValueError(f"{name} must be positive, got {value}")
    if min(scenario.hydraulics.max_velocity_rad_s) <= 0.0:
        raise ValueError("hydraulics.max_velocity_rad_s must be positive")
    if min(scenario.hydraulics.valve_time_constant_s) < 0.0:
        raise ValueError("hydraulics.valve_time_constant_s must not be negative")
    if min(scenario.joint_control.time_constant_s) < 0.0:
        raise ValueError("joint_control.time_constant_s must not be negative")
    scenario.sensing.validate()
    scenario.scene.validate()
    if scenario.encoder.noise_std_rad < 0.0:
        raise ValueError("encoder.noise_std_rad must not be negative")
