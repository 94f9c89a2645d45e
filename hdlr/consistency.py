"""Physical plausibility checks on the raw pose estimates before they may reach the controller.

Each check returns '' when the estimate passes, else why not; `check_estimates` is the
ConsistencyChecker's step over one published set. Estimates are the `ObjectEstimate` /
`EstimateSet` messages of hdlr.systems.messages, read by attribute and changed with
`dataclasses.replace` (this layer cannot import them).
"""

import dataclasses
import math

import numpy as np
from pydrake.math import RigidTransform, RotationMatrix

from hdlr.alignment import is_finite_pose
from hdlr.kinematics import axis_offset, direction_angle, rotation_angle, so3_exp
from hdlr.models.objects import SlabGeometry
from hdlr.perception.pattern_aliases import alias_miss_mm, grid_pitches_mm

_SLAB_PITCHES_MM = grid_pitches_mm(SlabGeometry().hole_centres_xy)  # the hole grid's aliases of a slab pose

# A scenario section, read by yaml_load_typed: its field types must stay real types here (no
# `from __future__ import annotations` in this module).
@dataclasses.dataclass
class ConsistencyConfig:
    """Physical plausibility checks on each estimate before it may reach the controller."""

    # The slab stands upright: its 'up' axis (-y of O2) within this angle of base +z (deg).
    upright_max_angle_deg: float = 20.0
    # The slab faces the camera: its normal (+z of O2) within this angle of the optical axis (deg).
    facing_max_angle_deg: float = 60.0
    # Slab distance from the camera (m).
    slab_distance_range: list[float] = dataclasses.field(default_factory=lambda: [0.3, 3.0])
    # Largest change between consecutive accepted estimates of one object (m, deg).
    max_jump: float = 0.10
    max_jump_angle_deg: float = 15.0
    # ... checked only against an accepted look at most this old (s): a stale or outlying last
    # estimate would otherwise reject every later one (measured: a campaign case locked out).
    jump_max_age_s: float = 1.0
    # The peg rides on the wrist: its estimate must lie this close to the nominal mount (m, deg).
    peg_mount_tolerance: float = 0.03
    peg_mount_tolerance_deg: float = 8.0
    # ... and its distance from the camera this close to the nominal's (m): the camera's mounting
    # error widens it by its translation only (a rotation about the camera keeps the distance),
    # the whole offset also by its rotation. A peg seen nearly along its axis slides along it on
    # its contour (a campaign case: every estimate 51-62 mm too far, inside the whole offset's 61 mm).
    peg_mount_range_tolerance: float = 0.03
    # Distance between the two objects (m).
    object_distance_range: list[float] = dataclasses.field(default_factory=lambda: [0.0, 2.5])
    # The slab stands still in the world: its position in the crane base (the estimate put on the
    # rigid kinematics, camera at the nominal tcp) may differ from the last accepted one by at most
    # this much, however long ago that was (m; 0 turns the check off). The kinematic error of the
    # bending boom, the camera's mount error and a bumped slab stay well inside it; a clutter box
    # mistaken for the slab after a move does not (measured under realistic sensing: a box 2.4 m
    # away won every look after the first orientation command, and the crane followed it).
    max_target_shift: float = 0.15
    # ... and its normal (+z of O2) in the base within this angle of the remembered one's (deg; 0
    # turns the check off). What is remembered is the slab's track in the base: the robust mean
    # (median position, median normal) of the last `target_track_window` accepted slabs, so that a
    # slowly drifting wrong fit cannot walk it away. Measured on an RGB-only test case (seed 701,
    # case 5): during the calibration path the RGB slab pose slid, look by look, into a mode 7 deg
    # tilted and 36 mm short (inside the shift check), the first position command followed it, and
    # later fits walked the last accepted slab 0.3 m away in steps under 0.15 m each. Views of one
    # case differ by under 1.5 deg here (the camera's mount error seen through the crane's turns).
    max_target_turn_deg: float = 3.0
    target_track_window: int = 30
    # The first slab position the check remembers must be confirmed: this many slab estimates (each
    # passing the other checks) among the last `target_candidate_window` that agree with each other
    # as the track check demands afterwards (within max_target_shift, normals within
    # max_target_turn_deg); until then each is rejected ("awaiting confirmation"). One outlying
    # first look then cannot lock out every later, correct one (measured: 4 of 20 seed-100 campaign
    # cases under realistic sensing). Not only consecutive ones, and the normal too: a realistic
    # test case (seed 710, case 12) alternated look by look between the slab and a fit 160 mm off
    # with its normal 30-55 deg off; consecutive estimates never agreed until two of the wrong mode
    # did (within 150 mm, 17 deg apart), and that track then refused the slab for 6 s.
    target_confirmations: int = 2
    target_candidate_window: int = 6
    # A track is re-confirmed from later views: `target_reconfirmations` slab estimates among the
    # last `target_candidate_window` that the track refuses only for their normal (their position
    # within max_target_shift, their normal within target_reconfirm_turn_deg of the track's), and
    # that agree with each other as the first confirmation demands, restart the track (0 turns it
    # off). An RGB-only test case (seed 712, case 8): the track was confirmed from the first, far
    # views; after the orientation command every look saw the normal 4.0 deg from it (RGB normals
    # are 1.5-4 deg off, differently from each view) and the case aborted, "vision lost for 6 s".
    # The wrong mode of seed 701 case 5 (7 deg tilted) stays outside the bound, and the looks that
    # agree with the track clear the re-confirming ones.
    target_reconfirmations: int = 3
    target_reconfirm_turn_deg: float = 6.0
    # ... without that turn bound while the track is young (fewer than this many accepted looks, and
    # its window not full; 0: always bounded): a track of a few first views is no better supported
    # than the rival run that re-confirms. An RGB-only test case (seed 713, case 3): the far slab came
    # in two modes 7 deg apart (each ~3.7 deg off the truth); the track was confirmed from the first
    # three looks, then 18 of the next 20 saw the other mode, beyond the bound, and the case aborted
    # in its orientation phase, "vision lost for 6 s". (Rerun with this: the track took the other
    # mode, the case calibrated and then aborted in position, its near views 9 deg from that track.)
    target_young_track_looks: int = 6
    # ... and past max_target_shift where the looks lie one hole-grid pitch from the track (within this,
    # m; 0: never). RGB-D test case 718:19: far looks confirmed the slab one 180 mm pitch sideways.
    target_alias_tolerance: float = 0.03
    # The peg rides with the camera: its pose in C is constant. Once `peg_confirmations` consecutive
    # peg estimates (each passing the other checks) agree within peg_track_tolerance (m; deg between
    # their symmetry axes, the spin about which no image shows), the peg has a track: the robust mean
    # (median position, median symmetry axis) of the last `peg_track_window` accepted peg estimates.
    # Until then each is rejected ("awaiting confirmation"), and afterwards one farther than that
    # from the track is (0 turns the check off). Measured on a realistic test-campaign case (seed
    # 600, case 4): in some views the RGB peg pose flipped between the truth and a pose 43 mm short
    # and 3.8 deg tilted, well inside the mount check, and the latter sent the first position command
    # through the approach standoff onto the hole's rim. The RGB range error varies with the view
    # (seed 700, case 12: accepted estimates from -6.9 to +9.0 mm in camera z), so the track is the
    # mean over views rather than one look, which a view ~20 mm off would otherwise lock out.
    peg_track_tolerance: float = 0.015
    peg_track_tolerance_deg: float = 2.5
    peg_confirmations: int = 2
    peg_track_window: int = 30
    # With a track, a peg estimate that is rejected, missing or non-finite is replaced by the track
    # (a valid estimate whose note says so): the peg is rigidly held, so its track is its pose in C,
    # and a still look whose every peg estimate is refused no longer ends in "vision lost" (seed 700,
    # case 12).
    peg_track_stand_in: bool = True


def check_slab(X_CO2: RigidTransform, R_BC: RotationMatrix, config: ConsistencyConfig) -> str:
    """Checks of the target alone: upright in the base, facing the camera, within range."""
    if not is_finite_pose(X_CO2):
        return "non-finite pose"
    R = X_CO2.rotation().matrix()
    up_B = R_BC.matrix() @ (-R[:, 1])  # O2 +y points down on an upright slab
    tilt = math.degrees(direction_angle(up_B, [0.0, 0.0, 1.0]))
    if tilt > config.upright_max_angle_deg:
        return f"not upright: {tilt:.1f} deg from vertical > {config.upright_max_angle_deg:g}"
    facing = math.degrees(direction_angle(R[:, 2], [0.0, 0.0, 1.0]))
    if facing > config.facing_max_angle_deg:
        return f"not facing the camera: normal {facing:.1f} deg off the optical axis"
    distance = float(np.linalg.norm(X_CO2.translation()))
    low, high = config.slab_distance_range
    if not low <= distance <= high:
        return f"distance {distance:.2f} m outside [{low:g}, {high:g}] m"
    return ""


def check_peg(X_CO1: RigidTransform, X_CO1_nominal: RigidTransform,
              config: ConsistencyConfig) -> str:
    """The peg is held by the wrist: its estimate must stay near the nominal mount."""
    if not is_finite_pose(X_CO1):
        return "non-finite pose"
    offset = float(np.linalg.norm(X_CO1.translation() - X_CO1_nominal.translation()))
    if offset > config.peg_mount_tolerance:
        return f"{1e3 * offset:.0f} mm from its known mount > {1e3 * config.peg_mount_tolerance:.0f} mm"
    d_range = float(np.linalg.norm(X_CO1.translation()) - np.linalg.norm(X_CO1_nominal.translation()))
    if abs(d_range) > config.peg_mount_range_tolerance:
        return (f"{1e3 * d_range:+.0f} mm in range from its known mount, beyond "
                f"{1e3 * config.peg_mount_range_tolerance:.0f} mm")
    angle = math.degrees(rotation_angle(X_CO1.rotation(), X_CO1_nominal.rotation()))
    if angle > config.peg_mount_tolerance_deg:
        return f"{angle:.1f} deg from its known mount > {config.peg_mount_tolerance_deg:g} deg"
    return ""


def check_jump(X_new: RigidTransform, X_previous: RigidTransform | None,
               config: ConsistencyConfig) -> str:
    """The largest change allowed between consecutive accepted estimates of one object."""
    if X_previous is None:
        return ""
    jump = float(np.linalg.norm(X_new.translation() - X_previous.translation()))
    if jump > config.max_jump:
        return f"jumped {1e3 * jump:.0f} mm since the last look > {1e3 * config.max_jump:.0f} mm"
    angle = math.degrees(rotation_angle(X_previous.rotation(), X_new.rotation()))
    if angle > config.max_jump_angle_deg:
        return f"turned {angle:.1f} deg since the last look > {config.max_jump_angle_deg:g} deg"
    return ""


# The key of `previous` (check_estimates) under which the slab's track in the base is kept ((X_BO2,
# stamp of the last accepted)), the one of the accepted slab poses it is the mean of, and the one
# under which the unconfirmed slab positions before it are (a tuple of X_BO2).
TARGET_IN_BASE = "slab_in_base"
TARGET_ACCEPTED = "slab_accepted"
TARGET_CANDIDATES = "slab_candidates"
TARGET_RECANDIDATES = "slab_reconfirming"
# ... and those of the peg's track in C (an X_CO1), the accepted peg estimates it is the mean of, and
# the agreeing peg estimates before it was confirmed.
PEG_TRACK = "peg_track"
PEG_ACCEPTED = "peg_accepted"
PEG_CANDIDATES = "peg_candidates"


def _agreeing_run(X_BO2: RigidTransform, candidates: tuple, needed: int, config: ConsistencyConfig
                  ) -> tuple[int, tuple, tuple]:
    """(how many looks agree, this one included; the recent candidates to keep, () once `needed`
    agree; the candidates that agree with this one, () until `needed` do)."""
    agreeing = tuple(X for X in candidates if not target_disagreement(X_BO2, X, config))
    if len(agreeing) + 1 >= needed:
        return len(agreeing) + 1, (), agreeing
    return len(agreeing) + 1, (candidates + (X_BO2,))[-max(1, int(config.target_candidate_window)):], ()


def confirm_target(X_BO2: RigidTransform, candidates: tuple, config: ConsistencyConfig
                   ) -> tuple[str, tuple, tuple]:
    """Before any slab position is remembered: ('' when this one and enough of the recent
    unconfirmed ones agree (`target_confirmations` in all), else why not yet; the recent unconfirmed
    positions to keep; the ones that agreed with this one, which confirm it)."""
    needed = max(1, int(config.target_confirmations))
    count, kept, agreeing = _agreeing_run(X_BO2, candidates, needed, config)
    if count >= needed:
        return "", kept, agreeing
    return f"awaiting confirmation ({count} of {needed} looks agree)", kept, agreeing


def reconfirm_target(X_BO2: RigidTransform, X_track: RigidTransform, why: str, candidates: tuple,
                     config: ConsistencyConfig, track_looks: int | None = None) -> tuple[str, tuple | None, tuple]:
    """A slab pose the track (of `track_looks` accepted looks; None: a mature one) refused (`why`):
    ('' when it and enough recent refused ones re-confirm a new track, else why not; the refused
    positions to keep (None: unchanged); the agreeing ones, which restart the track with it)."""
    needed = int(config.target_reconfirmations)
    shift, turn = axis_offset(X_BO2.translation(), X_BO2.rotation().matrix(), X_track.translation(),
                              X_track.rotation().matrix())
    young = track_looks is not None and track_looks < min(config.target_young_track_looks,
                                                          config.target_track_window)
    far = shift > config.max_target_shift and not (1e3 * config.target_alias_tolerance >= alias_miss_mm(
        1e3 * X_BO2.translation(), 1e3 * X_track.translation(), X_track.rotation().matrix(), _SLAB_PITCHES_MM))
    if needed < 1 or far or (turn > config.target_reconfirm_turn_deg and not young):
        return why, None, ()
    count, kept, agreeing = _agreeing_run(X_BO2, candidates, needed, config)
    if count >= needed:
        return "", kept, agreeing
    return f"{why} (re-confirming: {count} of {needed} looks agree)", kept, agreeing


def peg_track_offset(X_CO1: RigidTransform, X_track: RigidTransform) -> tuple[float, float]:
    """(distance m, angle deg between the symmetry axes) of a peg pose from the peg's track."""
    return axis_offset(X_CO1.translation(), X_CO1.rotation().matrix(), X_track.translation(),
                       X_track.rotation().matrix())


def check_peg_track(X_CO1: RigidTransform, previous: dict, config: ConsistencyConfig) -> tuple[str, tuple | None]:
    """The peg against its track in C: ('' or why not, the new candidate run or None when unchanged).
    Before the track exists this is the confirmation of `peg_confirmations` agreeing estimates."""
    if not config.peg_track_tolerance > 0:
        return "", None
    track = previous.get(PEG_TRACK)
    if track is not None:
        distance, angle = peg_track_offset(X_CO1, track)
        if distance > config.peg_track_tolerance or angle > config.peg_track_tolerance_deg:
            return (f"{1e3 * distance:.0f} mm, {angle:.1f} deg from its confirmed pose in the camera > "
                    f"{1e3 * config.peg_track_tolerance:.0f} mm, {config.peg_track_tolerance_deg:g} deg"), None
        return "", None
    candidates = previous.get(PEG_CANDIDATES, ())
    agrees = candidates and all(
        d <= config.peg_track_tolerance and a <= config.peg_track_tolerance_deg
        for d, a in (peg_track_offset(X_CO1, X) for X in candidates))
    candidates = candidates + (X_CO1,) if agrees else (X_CO1,)
    needed = max(1, int(config.peg_confirmations))
    if len(candidates) >= needed:
        return "", ()
    return f"awaiting confirmation ({len(candidates)} of {needed} looks agree)", candidates


def robust_mean_pose(accepted: tuple) -> RigidTransform:
    """The robust mean of accepted poses (the peg's in C, the slab's in B): their median position,
    and the latest one's rotation turned (least rotation) so that its z axis (the peg's symmetry
    axis, the slab's normal) is their median z axis."""
    p = np.median([X.translation() for X in accepted], axis=0)
    R_last = accepted[-1].rotation().matrix()
    axis = np.median([X.rotation().matrix()[:, 2] for X in accepted], axis=0)
    axis = axis / np.linalg.norm(axis) if np.linalg.norm(axis) > 1e-9 else R_last[:, 2]
    turn = np.cross(R_last[:, 2], axis)
    angle = math.atan2(np.linalg.norm(turn), float(np.dot(R_last[:, 2], axis)))
    R_turn = so3_exp(turn / np.linalg.norm(turn) * angle) if np.linalg.norm(turn) > 1e-12 else np.eye(3)
    return RigidTransform(RotationMatrix(R_turn @ R_last), p)


def _track_update(previous: dict, key: str, X: RigidTransform, confirming: tuple, window: int) -> RigidTransform:
    """Appends an accepted pose to the window under `key` (started from the looks that confirmed
    it), keeps the last `window`, and returns their robust mean."""
    accepted = (previous.get(key, confirming) + (X,))[-max(1, int(window)):]
    previous[key] = accepted
    return robust_mean_pose(accepted)


def track_stand_in(estimate, track: RigidTransform):
    """The peg's track in place of an estimate that cannot be used (its note says why)."""
    why = estimate.reason or "non-finite pose"
    return dataclasses.replace(estimate, X_CO=RigidTransform(track), reason="", note=f"peg track stand-in ({why})")


def check_target_shift(X_BO2: RigidTransform, track, config: ConsistencyConfig) -> str:
    """The slab's base-frame pose against its track ((X_BO2, stamp) or None)."""
    if track is None or not config.max_target_shift > 0:
        return ""
    return target_disagreement(X_BO2, track[0], config)


def target_disagreement(X_BO2: RigidTransform, X_BO2_other: RigidTransform, config: ConsistencyConfig) -> str:
    """Why two base-frame slab poses do not agree ('' when they do): position and normal (z axis)."""
    shift, turn = axis_offset(X_BO2.translation(), X_BO2.rotation().matrix(), X_BO2_other.translation(),
                              X_BO2_other.rotation().matrix())
    if shift > config.max_target_shift:
        return (f"{1e3 * shift:.0f} mm in the base from the confirmed slab > "
                f"{1e3 * config.max_target_shift:.0f} mm")
    if config.max_target_turn_deg > 0 and turn > config.max_target_turn_deg:
        return f"normal {turn:.1f} deg in the base from the confirmed slab's > {config.max_target_turn_deg:g} deg"
    return ""


def check_pair(X_CO1: RigidTransform, X_CO2: RigidTransform, config: ConsistencyConfig) -> str:
    """The distance between the two objects."""
    distance = float(np.linalg.norm(X_CO2.translation() - X_CO1.translation()))
    low, high = config.object_distance_range
    if not low <= distance <= high:
        return f"objects {distance:.2f} m apart, outside [{low:g}, {high:g}] m"
    return ""


def check_estimates(estimates, previous: dict, X_BT: RigidTransform,
                    X_CO1_nominal: RigidTransform, peg_id: int, slab_id: int,
                    config: ConsistencyConfig) -> tuple[object, dict, int]:
    """Checks one published EstimateSet: (the checked set, the updated last accepted
    {obj_id: (X_CO, stamp)}, how many estimates were rejected).

    A rejected estimate keeps its pose for the logs and carries "rejected: <check>: <why>"; with
    a non-finite X_BT every valid estimate is rejected (the upright check needs it).
    """
    source = f"{estimates.source}+checked"
    if not is_finite_pose(X_BT):
        out = tuple(dataclasses.replace(e, reason="rejected: non-finite X_BT_measured")
                    if e.valid else e for e in estimates.estimates)
        rejected = sum(e.valid for e in estimates.estimates)
        return dataclasses.replace(estimates, source=source, estimates=out), dict(previous), rejected
    reasons, candidates, peg_candidates, slab_run = {}, None, None, ()
    recandidates, slab_rerun = None, None  # the track's re-confirmation
    # the agreeing looks a confirmation completes
    peg_run = previous.get(PEG_CANDIDATES, ())
    for estimate in estimates.estimates:
        if not estimate.valid:
            continue
        X = estimate.X_CO
        if not is_finite_pose(X):
            reasons[estimate.obj_id] = "non-finite pose"
            continue
        if estimate.obj_id == slab_id:
            why, label = check_slab(X, X_BT.rotation(), config), "slab"
        elif estimate.obj_id == peg_id:
            why, label = check_peg(X, X_CO1_nominal, config), "peg mount"
        else:
            why, label = "", ""
        last = previous.get(estimate.obj_id)
        if not why and estimate.obj_id == peg_id:
            why, peg_candidates = check_peg_track(X, previous, config)
            label = "peg track" if why else label
        if not why and estimate.obj_id == slab_id:
            track = previous.get(TARGET_IN_BASE)
            why, label = check_target_shift(X_BT @ X, track, config), "target"
            if not why and track is None and config.max_target_shift > 0:
                why, candidates, slab_run = confirm_target(X_BT @ X, previous.get(TARGET_CANDIDATES, ()), config)
            elif why:
                why, recandidates, slab_rerun = reconfirm_target(
                    X_BT @ X, track[0], why, previous.get(TARGET_RECANDIDATES, ()), config,
                    len(previous.get(TARGET_ACCEPTED, ())))
                last = last if why else None  # re-confirmed: the old track's last look is no jump's reference
            elif track is not None:
                recandidates = ()  # a look that agrees with the track
        if not why and last is not None and estimates.stamp - last[1] <= config.jump_max_age_s:
            # Only against a recent look: an outlier that slipped through (or a move made
            # while the object was not seen) must not lock every later estimate out.
            why, label = check_jump(X, last[0], config), "jump"
        if why:
            reasons[estimate.obj_id] = f"{label}: {why}"
    peg, slab = estimates.get(peg_id), estimates.get(slab_id)
    if peg.valid and slab.valid and peg_id not in reasons and slab_id not in reasons:
        why = check_pair(peg.X_CO, slab.X_CO, config)
        if why:
            reasons[slab_id] = f"pair: {why}"
    out, previous = [], dict(previous)
    if candidates is not None:
        previous[TARGET_CANDIDATES] = candidates
    if recandidates is not None:
        previous[TARGET_RECANDIDATES] = recandidates
    if peg_candidates is not None:
        previous[PEG_CANDIDATES] = peg_candidates
    track_on = config.peg_track_tolerance > 0
    for estimate in estimates.estimates:
        if estimate.obj_id in reasons:
            estimate = dataclasses.replace(estimate, reason=f"rejected: {reasons[estimate.obj_id]}")
        elif estimate.valid:
            previous[estimate.obj_id] = (estimate.X_CO, estimates.stamp)
            if estimate.obj_id == peg_id and track_on and (peg_candidates == () or PEG_TRACK in previous):
                previous[PEG_TRACK] = _track_update(previous, PEG_ACCEPTED, estimate.X_CO,
                                                    peg_run if peg_candidates == () else (), config.peg_track_window)
            if estimate.obj_id == slab_id:
                if recandidates == () and slab_rerun is not None:  # re-confirmed: the track restarts
                    previous[TARGET_ACCEPTED] = slab_rerun
                track = _track_update(previous, TARGET_ACCEPTED, X_BT @ estimate.X_CO, slab_run,
                                      config.target_track_window)
                previous[TARGET_IN_BASE] = (track, estimates.stamp)
        if (estimate.obj_id == peg_id and not estimate.valid and track_on and config.peg_track_stand_in
                and PEG_TRACK in previous):
            estimate = track_stand_in(estimate, previous[PEG_TRACK])
        out.append(estimate)
    checked = dataclasses.replace(estimates, source=source, estimates=tuple(out))
    return checked, previous, len(reasons)
