"""The plausibility checks and the ConsistencyChecker's step, without a simulator."""

import numpy as np
import pytest
from pydrake.math import RigidTransform, RollPitchYaw, RotationMatrix

from hdlr import consistency
from hdlr.consistency import ConsistencyConfig
from hdlr.systems.messages import EstimateSet, ObjectEstimate


def _R(rpy_deg):
    return RotationMatrix(RollPitchYaw(np.radians(rpy_deg)))


def test_consistency_checks_name_the_failure():
    c = ConsistencyConfig()
    R_look = _R([-90, 0, -90])  # a camera looking along base +x, level
    upright = RigidTransform(RotationMatrix(), [0, 0, 1.0])  # slab frame = camera frame
    assert consistency.check_slab(upright, R_look, c) == ""
    upside_down = RigidTransform(_R([0, 0, 180]), [0, 0, 1.0])
    assert "upright" in consistency.check_slab(upside_down, R_look, c)
    turned_away = RigidTransform(_R([0, 80, 0]), [0, 0, 1.0])
    assert "facing" in consistency.check_slab(turned_away, R_look, c)
    assert "distance" in consistency.check_slab(RigidTransform([0, 0, 5.0]), R_look, c)
    nominal = RigidTransform([0, 0.1, 0.4])
    assert consistency.check_peg(nominal, nominal, c) == ""
    assert "mount" in consistency.check_peg(RigidTransform([0, 0.2, 0.4]), nominal, c)
    assert "jumped" in consistency.check_jump(RigidTransform([0.2, 0, 1]), RigidTransform([0, 0, 1]), c)
    assert consistency.check_jump(RigidTransform([0.01, 0, 1]), RigidTransform([0, 0, 1]), c) == ""
    assert "apart" in consistency.check_pair(RigidTransform([0, 0, 0.4]), RigidTransform([0, 0, 3.5]), c)
    nan = RigidTransform(RotationMatrix(), [np.nan, 0, 1])
    assert "non-finite" in consistency.check_slab(nan, R_look, c)


def test_the_peg_range_from_the_camera_is_checked_tighter_than_its_whole_offset():
    # A peg seen nearly along its axis slides along it: 50 mm further along the line of sight is
    # inside the whole offset's 61 mm but not inside the range's 45 mm (both widened by a 15 mm,
    # 2 deg camera mount as the pipeline does); 50 mm sideways (what a turned camera does to the
    # peg) passes.
    c = ConsistencyConfig(peg_mount_tolerance=0.061, peg_mount_range_tolerance=0.045)
    nominal = RigidTransform([0.0, 0.053, 0.471])
    ray = nominal.translation() / np.linalg.norm(nominal.translation())
    assert consistency.check_peg(RigidTransform(nominal.translation() + 0.050 * ray), nominal, c).startswith(
        "+50 mm in range from its known mount, beyond 45 mm")
    assert consistency.check_peg(RigidTransform(nominal.translation() - 0.050 * ray), nominal, c).startswith("-50 mm")
    assert consistency.check_peg(RigidTransform(nominal.translation() + 0.030 * ray), nominal, c) == ""
    sideways = np.cross(ray, [1.0, 0.0, 0.0])
    assert consistency.check_peg(RigidTransform(nominal.translation() + 0.050 * sideways), nominal, c) == ""


X_BT = RigidTransform(_R([-90, 0, -90]), [4.5, 0, 1.5])  # the camera looks along base +x
X_CO1_NOMINAL = RigidTransform([0.0, 0.15, 0.45])
SLAB = RigidTransform([0.0, 0.1, 1.0])


def _set(stamp, peg, slab):
    return EstimateSet(stamp, stamp + 0.3, "network", (
        ObjectEstimate(1, peg, 0.9, "", stamp), ObjectEstimate(2, slab, 0.7, "", stamp)))


def _check(estimates, previous=None, X_BT_measured=X_BT, config=None):
    return consistency.check_estimates(estimates, previous or {}, X_BT_measured, X_CO1_NOMINAL,
                                       1, 2, config or ConsistencyConfig(max_target_shift=0.0, peg_track_tolerance=0.0))


def test_check_estimates_accepts_remembers_and_labels():
    checked, previous, rejected = _check(_set(0.3, X_CO1_NOMINAL, SLAB))
    assert rejected == 0 and checked.get(1).valid and checked.get(2).valid
    assert (checked.stamp, checked.published, checked.source) == (0.3, 0.6, "network+checked")
    assert previous[2][0].IsExactlyEqualTo(SLAB) and previous[2][1] == 0.3
    # A jump against the last accepted look is rejected and not remembered.
    jump = RigidTransform([0.3, 0.1, 1.0])
    checked, after, rejected = _check(_set(0.6, X_CO1_NOMINAL, jump), previous)
    assert rejected == 1 and checked.get(2).reason.startswith("rejected: jump: jumped 300 mm")
    assert checked.get(2).X_CO is not None and after[2] == previous[2]
    # ... but not against a look older than jump_max_age_s.
    checked, _, rejected = _check(_set(2.0, X_CO1_NOMINAL, jump), previous)
    assert rejected == 0 and checked.get(2).valid
    # The pair check names the slab; the peg stays accepted.
    far = RigidTransform([0.0, 0.1, 2.99])
    far_peg = RigidTransform([0.0, 0.15, 0.45 - 0.02])
    config = ConsistencyConfig(object_distance_range=[0.0, 1.0], max_target_shift=0.0, peg_track_tolerance=0.0)
    checked, _, rejected = consistency.check_estimates(
        _set(0.3, far_peg, far), {}, X_BT, X_CO1_NOMINAL, 1, 2, config)
    assert rejected == 1 and checked.get(1).valid
    assert checked.get(2).reason.startswith("rejected: pair: objects")


def test_the_first_slab_position_needs_agreeing_looks_before_it_is_remembered():
    config = ConsistencyConfig(peg_track_tolerance=0.0)
    near = RigidTransform([0.01, 0.1, 1.0])
    # an outlier first look, then the slab twice: the outlier is never remembered
    outlier = RigidTransform([-0.7, 0.2, 2.4])
    checked, previous, rejected = _check(_set(0.3, X_CO1_NOMINAL, outlier), config=config)
    assert rejected == 1 and checked.get(1).valid
    assert checked.get(2).reason == "rejected: target: awaiting confirmation (1 of 2 looks agree)"
    assert consistency.TARGET_IN_BASE not in previous and 2 not in previous
    checked, previous, rejected = _check(_set(0.6, X_CO1_NOMINAL, SLAB), previous, config=config)
    assert rejected == 1 and checked.get(2).reason.endswith("(1 of 2 looks agree)")
    checked, previous, rejected = _check(_set(0.9, X_CO1_NOMINAL, near), previous, config=config)
    assert rejected == 0 and checked.get(2).valid
    # the track: the median of the two confirming looks
    np.testing.assert_allclose(previous[consistency.TARGET_IN_BASE][0].translation(),
                               X_BT @ ((SLAB.translation() + near.translation()) / 2), atol=1e-12)
    assert previous[consistency.TARGET_CANDIDATES] == ()
    # one look is enough with target_confirmations 1
    checked, _, rejected = _check(_set(0.3, X_CO1_NOMINAL, SLAB),
                                  config=ConsistencyConfig(target_confirmations=1, peg_track_tolerance=0.0))
    assert rejected == 0 and checked.get(2).valid


def test_alternating_slab_modes_confirm_the_one_that_agrees_with_itself():
    """Seed 710, case 12 (realistic, RGB-D): look by look the slab estimate alternated between the
    slab and a fit 160 mm off with its normal 30-55 deg off (turned about the vertical, so upright
    and facing). Consecutive looks never agreed until two wrong ones did, whose track then refused
    the slab. Now the recent looks count, and only those whose normals agree too."""
    config = ConsistencyConfig(peg_track_tolerance=0.0)

    def wrong(turn_deg):  # turned about the slab's vertical (its y axis) and 160 mm aside
        return RigidTransform(SLAB.rotation() @ _R([0, turn_deg, 0]), SLAB.translation() + [-0.16, 0.0, 0.0])

    def right(dx):
        return RigidTransform(SLAB.translation() + [dx, 0.0, 0.0])

    sequence = [wrong(31.6), right(0.002), wrong(51.9), right(0.001), wrong(35.1), wrong(52.0),
                right(0.001), wrong(54.0), wrong(54.2), right(0.002)]
    previous, accepted = {}, []
    for k, slab in enumerate(sequence):
        checked, previous, _ = _check(_set(0.3 * (k + 1), X_CO1_NOMINAL, slab), previous, config=config)
        if checked.get(2).valid:
            accepted.append(k)
    assert accepted == [3, 6, 9]  # the slab, confirmed by its own earlier look; every wrong fit refused
    np.testing.assert_allclose(previous[consistency.TARGET_IN_BASE][0].translation(),
                               (X_BT @ right(0.0015)).translation(), atol=1e-3)
    # Two wrong fits that agree in position but not in normal (17 deg apart) never confirm.
    previous = {}
    for k, slab in enumerate([wrong(35.1), wrong(52.0)]):
        checked, previous, _ = _check(_set(0.3 * (k + 1), X_CO1_NOMINAL, slab), previous, config=config)
    assert not checked.get(2).valid and checked.get(2).reason.endswith("(1 of 2 looks agree)")
    assert consistency.TARGET_IN_BASE not in previous
    # The unconfirmed looks kept are the last target_candidate_window.
    assert len(previous[consistency.TARGET_CANDIDATES]) == 2
    previous = {}
    for k in range(10):
        _, previous, _ = _check(_set(0.3 * (k + 1), X_CO1_NOMINAL, wrong(10.0 * k)), previous, config=config)
    assert len(previous[consistency.TARGET_CANDIDATES]) == config.target_candidate_window


def test_the_slab_may_not_move_in_the_base_however_old_the_last_look():
    config = ConsistencyConfig()
    _, previous, _ = _check(_set(0.0, X_CO1_NOMINAL, SLAB), config=config)
    _, previous, _ = _check(_set(0.3, X_CO1_NOMINAL, SLAB), previous, config=config)
    assert previous[consistency.TARGET_IN_BASE][0].IsNearlyEqualTo(X_BT @ SLAB, 1e-12)
    # a box 2 m further away, long after: rejected, the remembered slab kept
    box = RigidTransform([-0.7, 0.2, 2.4])
    checked, after, rejected = _check(_set(30.0, X_CO1_NOMINAL, box), previous, config=config)
    assert rejected == 1 and checked.get(2).reason.startswith("rejected: target: ")
    assert after[consistency.TARGET_IN_BASE] == previous[consistency.TARGET_IN_BASE]
    # the camera moved 0.2 m sideways and sees the same slab from there: accepted
    moved = X_BT @ RigidTransform([0.2, 0.0, 0.0])
    seen = moved.inverse() @ X_BT @ SLAB
    checked, _, rejected = _check(_set(30.0, X_CO1_NOMINAL, seen), previous, moved, config)
    assert rejected == 0 and checked.get(2).valid


def test_the_slab_track_is_a_robust_mean_and_a_tilted_or_drifting_fit_is_rejected():
    """Seed 701, case 5 (RGB-only): the slab's fit slid into a mode 7 deg tilted and 36 mm short,
    then walked away in steps under the shift limit. Against the median of the accepted slabs in the
    base, the tilted one is rejected by its normal and the walk cannot move the track."""
    config = ConsistencyConfig(peg_track_tolerance=0.0, target_track_window=5)
    previous, stamp = {}, 0.0
    for dx in (0.0, 0.001, -0.002, 0.002, 0.0, -0.001):
        stamp += 0.3
        checked, previous, rejected = _check(_set(stamp, X_CO1_NOMINAL, RigidTransform(
            SLAB.translation() + [dx, 0.0, 0.0])), previous, config=config)
    assert rejected == 0 and len(previous[consistency.TARGET_ACCEPTED]) == 5
    track = previous[consistency.TARGET_IN_BASE][0]
    tilted = RigidTransform(_R([7.0, 0.0, 0.0]), SLAB.translation() - [0.0, 0.0, 0.036])
    checked, _, rejected = _check(_set(stamp + 0.3, X_CO1_NOMINAL, tilted), previous, config=config)
    assert rejected == 1 and checked.get(2).reason == (
        "rejected: target: normal 7.0 deg in the base from the confirmed slab's > 3 deg")
    slight = RigidTransform(_R([2.0, 0.0, 0.0]), SLAB.translation())
    checked, _, rejected = _check(_set(stamp + 0.3, X_CO1_NOMINAL, slight), previous, config=config)
    assert rejected == 0
    # a walk in steps of 0.1 m: each step passes the last one's shift, not the track's
    for step in (1, 2, 3):
        stamp += 0.3
        walk = RigidTransform(SLAB.translation() + [0.0, 0.0, 0.1 * step])
        checked, previous, rejected = _check(_set(stamp, X_CO1_NOMINAL, walk), previous, config=config)
    assert rejected == 1 and "in the base from the confirmed slab > 150 mm" in checked.get(2).reason
    assert np.linalg.norm(previous[consistency.TARGET_IN_BASE][0].translation() - track.translation()) < 0.003


class _SlabLooks:
    """Slab looks 0.3 s apart through the checker, its state kept: look(X_CO2) -> the checked slab."""

    def __init__(self, config):
        self.config, self.previous, self.stamp = config, {}, 0.0

    def __call__(self, slab):
        self.stamp += 0.3
        checked, self.previous, _ = _check(_set(self.stamp, X_CO1_NOMINAL, slab), self.previous, config=self.config)
        return checked.get(2)


def test_later_views_that_agree_with_each_other_reconfirm_the_slab_track_for_its_normal_only():
    """Seed 712, case 8 (RGB-only): the track was confirmed from the far first views; after the
    orientation command every look saw the normal 4 deg from it. Three such looks that agree with each
    other restart the track; a 7 deg mode (seed 701, case 5) never does, nor one far off in position,
    and a look that agrees with the old track clears the re-confirming ones."""
    look = _SlabLooks(ConsistencyConfig(peg_track_tolerance=0.0))
    config = look.config

    assert look(SLAB).reason.endswith("awaiting confirmation (1 of 2 looks agree)")
    for _ in range(config.target_young_track_looks):  # a track no longer young
        assert look(SLAB).valid
    turned = RigidTransform(_R([4.0, 0.0, 0.0]), SLAB.translation() + [0.0, 0.0, 0.01])
    first = look(turned)
    assert first.reason == ("rejected: target: normal 4.0 deg in the base from the confirmed slab's > 3 deg "
                            "(re-confirming: 1 of 3 looks agree)")
    assert look(turned).reason.endswith(": 2 of 3 looks agree)")
    assert look(SLAB).valid  # the old track is still right: the re-confirming looks are gone
    assert look.previous[consistency.TARGET_RECANDIDATES] == ()
    assert look(turned).reason.endswith(": 1 of 3 looks agree)")
    assert look(RigidTransform(_R([7.0, 0.0, 0.0]), SLAB.translation())).reason.endswith("> 3 deg")
    assert look(turned).reason.endswith(": 2 of 3 looks agree)")
    assert look(turned).valid  # re-confirmed: the track restarts from the three
    track = look.previous[consistency.TARGET_IN_BASE][0]
    assert track.IsNearlyEqualTo(X_BT @ turned, 1e-9)
    assert len(look.previous[consistency.TARGET_ACCEPTED]) == 3
    assert look(SLAB).reason.endswith("(re-confirming: 1 of 3 looks agree)")  # now the old one is 4 deg off
    # Off: the normal check alone.
    look = _SlabLooks(ConsistencyConfig(peg_track_tolerance=0.0, target_reconfirmations=0))
    for _ in range(2):
        look(SLAB)
    for _ in range(5):
        assert look(turned).reason.endswith("confirmed slab's > 3 deg")


def test_a_young_slab_track_gives_way_to_a_rival_mode_beyond_the_turn_bound():
    """Seed 713, case 3 (RGB-only): the far slab came in two modes 7 deg apart; the track was
    confirmed from the first three looks and then refused the other mode, seen in 18 of the next 20,
    until the case aborted. A track of fewer than target_young_track_looks accepted looks is
    re-confirmed by three agreeing rival looks whatever their turn; the shift bound stays."""
    look = _SlabLooks(ConsistencyConfig(peg_track_tolerance=0.0))
    config = look.config

    for _ in range(3):
        look(SLAB)
    assert len(look.previous[consistency.TARGET_ACCEPTED]) == 3 < config.target_young_track_looks
    rival = RigidTransform(_R([7.0, 0.0, 0.0]), SLAB.translation() + [0.0, 0.0, 0.02])
    assert look(rival).reason.endswith("> 3 deg (re-confirming: 1 of 3 looks agree)")
    assert look(rival).reason.endswith("(re-confirming: 2 of 3 looks agree)")
    assert look(rival).valid
    assert look.previous[consistency.TARGET_IN_BASE][0].IsNearlyEqualTo(X_BT @ rival, 1e-9)
    # far off in position: never, young or not
    look = _SlabLooks(config)
    for _ in range(3):
        look(SLAB)
    far = RigidTransform(_R([7.0, 0.0, 0.0]), SLAB.translation() + [0.0, 0.0, 0.2])
    for _ in range(4):
        assert look(far).reason.endswith("> 150 mm")
    # off (0): a young track is bounded as a mature one
    look = _SlabLooks(ConsistencyConfig(peg_track_tolerance=0.0, target_young_track_looks=0))
    for _ in range(3):
        look(SLAB)
    for _ in range(4):
        assert look(rival).reason.endswith("confirmed slab's > 3 deg")


def test_a_mature_slab_track_one_grid_pitch_from_agreeing_looks_gives_way_to_them():
    """Seed 718, case 19 (RGB-D): the far first looks confirmed the slab one 180 mm pitch sideways
    (the hole grid's alias) and 20 looks matured it; after the orientation command every look saw the
    right slab and was refused (178 mm > 150 mm). Three agreeing looks one pitch (within 30 mm) from
    the track re-confirm it, at once: the jump check does not measure them against the alias; looks
    as far off but not along the grid never do, nor with the alias rule off."""
    alias = RigidTransform(SLAB.rotation(), SLAB.translation() + [0.18, 0.0, -0.019])  # slab x = camera x
    for config, along_grid in ((ConsistencyConfig(peg_track_tolerance=0.0), True),
                               (ConsistencyConfig(peg_track_tolerance=0.0, target_alias_tolerance=0.0), False)):
        look = _SlabLooks(config)
        for _ in range(20):
            look(alias)
        assert look(alias).valid and len(look.previous[consistency.TARGET_ACCEPTED]) > 6
        if along_grid:
            assert look(SLAB).reason.endswith("181 mm in the base from the confirmed slab > 150 mm "
                                              "(re-confirming: 1 of 3 looks agree)")
            assert look(SLAB).reason.endswith("(re-confirming: 2 of 3 looks agree)")
            assert look(SLAB).valid  # 0.9 s after the last alias look: no jump check against it
            assert look.previous[consistency.TARGET_IN_BASE][0].IsNearlyEqualTo(X_BT @ SLAB, 1e-9)
            assert look(alias).reason.endswith("(re-confirming: 1 of 3 looks agree)")  # and back only as well
            diagonal = RigidTransform(SLAB.rotation(), SLAB.translation() + [0.127, 0.127, 0.0])  # 180 mm
            look = _SlabLooks(config)
            for _ in range(20):
                look(SLAB)
            for _ in range(4):
                assert look(diagonal).reason.endswith("180 mm in the base from the confirmed slab > 150 mm")
        else:
            for _ in range(4):
                assert look(SLAB).reason.endswith("> 150 mm")


def test_check_estimates_without_kinematics_rejects_every_valid_estimate():
    estimates = EstimateSet(0.3, 0.6, "oracle", (
        ObjectEstimate(1, X_CO1_NOMINAL, 1.0, "", 0.3),
        ObjectEstimate(2, None, 0.0, "not detected: dropout", 0.3)))
    checked, previous, rejected = _check(estimates, X_BT_measured=RigidTransform([np.nan, 0, 0]))
    assert rejected == 1 and previous == {}
    assert checked.get(1).reason == "rejected: non-finite X_BT_measured"
    assert checked.get(2).reason == "not detected: dropout"


def test_the_peg_is_confirmed_then_held_to_its_track_in_the_camera():
    """The peg rides with the camera: two agreeing looks make its track, the robust mean of the
    accepted peg estimates; an estimate 43 mm short and 3.8 deg tilted (a test-campaign case's RGB
    pose, inside the mount check) is then rejected and the track stands in for it, one a few mm and
    tenths of a degree off, or spun about its axis, is accepted."""
    # the mount check as the loop widens it for the camera's mounting tolerance (peg_check_for_mount)
    config = ConsistencyConfig(max_target_shift=0.0, peg_mount_tolerance=0.06, peg_mount_range_tolerance=0.045,
                               peg_mount_tolerance_deg=10.0,
                               peg_track_stand_in=False)
    true = RigidTransform(RollPitchYaw(np.radians([1.0, -0.5, 0.0])), [0.01, 0.15, 0.45])
    checked, previous, rejected = _check(_set(0.3, true, SLAB), config=config)
    assert checked.get(1).reason == "rejected: peg track: awaiting confirmation (1 of 2 looks agree)"
    assert consistency.PEG_TRACK not in previous and 1 not in previous
    near = RigidTransform(true.rotation() @ RollPitchYaw(np.radians([0.4, 0.0, 0.0])).ToRotationMatrix(),
                          true.translation() + [0.002, 0.0, -0.006])
    checked, previous, rejected = _check(_set(0.6, near, SLAB), previous, config=config)
    track = previous[consistency.PEG_TRACK]
    assert checked.get(1).valid and len(previous[consistency.PEG_ACCEPTED]) == 2
    # the median of the two confirming looks: half way, its axis between theirs
    np.testing.assert_allclose(track.translation(), true.translation() + [0.001, 0.0, -0.003], atol=1e-12)
    assert consistency.peg_track_offset(track, true)[1] == pytest.approx(0.2, abs=0.01)
    tilt = RollPitchYaw(np.radians([3.8, 0.0, 0.0])).ToRotationMatrix()
    short = RigidTransform(true.rotation() @ tilt, true.translation() - [0.0, 0.0, 0.043])
    assert consistency.check_peg(short, X_CO1_NOMINAL, config) == ""
    checked, after, rejected = _check(_set(0.9, short, SLAB), previous, config=config)
    assert rejected == 1 and checked.get(1).reason == ("rejected: peg track: 40 mm, 3.6 deg from its confirmed "
                                                          "pose in the camera > 15 mm, 2.5 deg")
    assert after[consistency.PEG_TRACK].IsExactlyEqualTo(track) and after[1] == previous[1]
    spun = RigidTransform(true.rotation() @ RollPitchYaw(0.0, 0.0, np.radians(5.0)).ToRotationMatrix(),
                         true.translation())
    checked, after, rejected = _check(_set(1.2, spun, SLAB), after, config=config)
    assert rejected == 0 and checked.get(1).valid and len(after[consistency.PEG_ACCEPTED]) == 3
    # a first look that disagrees with the next starts the run again
    checked, previous, _ = _check(_set(0.3, short, SLAB), config=config)
    checked, previous, _ = _check(_set(0.6, true, SLAB), previous, config=config)
    assert checked.get(1).reason.endswith("(1 of 2 looks agree)")
    checked, previous, _ = _check(_set(0.9, near, SLAB), previous, config=config)
    assert checked.get(1).valid and len(previous[consistency.PEG_ACCEPTED]) == 2


def test_the_peg_track_is_a_robust_mean_and_stands_in_for_refused_or_missing_pegs():
    """Seed 700, case 12: accepted peg estimates spread over -6.9 ... +9.0 mm in camera z from view to
    view, and a view ~20 mm off the truth then refused every estimate ("vision lost"). The track is
    the median of the accepted looks (one outlier inside the tolerance does not move it), and with a
    track a refused, missing or non-finite peg estimate is replaced by it, saying so in its note."""
    config = ConsistencyConfig(max_target_shift=0.0, peg_mount_tolerance=0.06, peg_mount_range_tolerance=0.045,
                               peg_mount_tolerance_deg=10.0,
                               peg_track_window=4)
    true = RigidTransform(RollPitchYaw(np.radians([1.0, -0.5, 0.0])), [0.01, 0.15, 0.45])
    previous, stamp = {}, 0.0
    for dz in (-0.0057, 0.002, 0.009, -0.003, 0.0, 0.012):  # the view-dependent range error
        stamp += 0.3
        checked, previous, rejected = _check(_set(stamp, RigidTransform(true.rotation(), true.translation()
                                                                        + [0.0, 0.0, dz]), SLAB), previous,
                                             config=config)
    assert rejected == 0 and len(previous[consistency.PEG_ACCEPTED]) == 4  # the window
    track = previous[consistency.PEG_TRACK]
    assert abs(track.translation()[2] - true.translation()[2] - 0.0045) < 1e-9  # median of 9, -3, 0, 12 mm
    off = RigidTransform(true.rotation(), true.translation() + [0.0, 0.0, 0.0245])
    checked, after, rejected = _check(_set(stamp + 0.3, off, SLAB), previous, config=config)
    peg = checked.get(1)
    assert rejected == 1 and peg.valid and peg.X_CO.IsExactlyEqualTo(track)
    assert peg.note.startswith("peg track stand-in (rejected: peg track: 20 mm")
    assert after[consistency.PEG_TRACK].IsExactlyEqualTo(track)  # a stand-in does not feed the track
    for raw in (ObjectEstimate(1, None, 0.0, "not detected: score 0.01 below 0.02", stamp + 0.6),
                ObjectEstimate(1, RigidTransform(RotationMatrix(), [np.nan, 0, 0.4]), 0.9, "", stamp + 0.6)):
        checked, _, _ = _check(EstimateSet(stamp + 0.6, stamp + 0.9, "network", (
            raw, ObjectEstimate(2, SLAB, 0.7, "", stamp + 0.6))), after, config=config)
        assert checked.get(1).valid and checked.get(1).X_CO.IsExactlyEqualTo(track)
        assert checked.get(1).note.startswith("peg track stand-in (")
    # no track yet: nothing stands in
    checked, _, _ = _check(_set(0.3, off, SLAB), config=config)
    assert not checked.get(1).valid
