import numpy as np
from pydrake.math import RigidTransform, RollPitchYaw
from pydrake.systems.analysis import Simulator

from hdlr.consistency import ConsistencyConfig
from hdlr.systems.consistency_checker import ConsistencyChecker
from hdlr.systems.messages import EstimateSet, ObjectEstimate

X_BT = RigidTransform(RollPitchYaw(np.radians([-90, 0, -90])), [4.5, 0, 1.5])  # looks along +x
X_CO1_NOMINAL = RigidTransform([0.0, 0.15, 0.45])
SLAB = RigidTransform([0.0, 0.1, 1.0])


def _checked(*sets, X_BT_measured=X_BT, config=None):
    # Updates every 0.3 s, 10 ms after each set below is published.
    dut = ConsistencyChecker(config or ConsistencyConfig(), X_CO1_NOMINAL, 1, 2, period_s=0.3, offset_s=0.01)
    context = dut.CreateDefaultContext()
    dut.X_BT_measured_input.FixValue(context, X_BT_measured)
    simulator = Simulator(dut, context)
    for k, (peg, slab) in enumerate(sets):
        dut.estimates_input.FixValue(context, EstimateSet(0.3 * k, 0.3 * k, "oracle", (
            ObjectEstimate(1, peg, 1.0, "", 0.3 * k), ObjectEstimate(2, slab, 1.0, "", 0.3 * k))))
        simulator.AdvanceTo(0.3 * k + 0.05)
    return dut.estimates_output.Eval(context), dut.rejected_count_output.Eval(context)[0]


def test_plausible_estimates_pass():
    out, rejected = _checked((X_CO1_NOMINAL, SLAB), (X_CO1_NOMINAL, SLAB))
    # the first look of each object waits for the second to confirm it (the slab's anchor in the
    # base, the peg's track in the camera)
    assert out.get(1).valid and out.get(2).valid and rejected == 2
    out, rejected = _checked((X_CO1_NOMINAL, SLAB), config=ConsistencyConfig(target_confirmations=1,
                                                                             peg_confirmations=1))
    assert out.get(1).valid and out.get(2).valid and rejected == 0
    assert out.source == "oracle+checked"


def test_each_check_rejects_with_its_reason():
    upside_down = RigidTransform(RollPitchYaw(0, 0, np.pi), SLAB.translation())
    out, rejected = _checked((RigidTransform([0.1, 0.15, 0.45]), upside_down))
    assert out.get(1).reason.startswith("rejected: peg mount")
    assert out.get(2).reason.startswith("rejected: slab: not upright")
    assert out.get(2).X_CO is not None  # kept for the logs
    assert rejected == 2
    jump = RigidTransform([0.3, 0.1, 1.0])
    jump_only = ConsistencyConfig(max_target_shift=0.0)
    out, _ = _checked((X_CO1_NOMINAL, SLAB), (X_CO1_NOMINAL, jump), config=jump_only)
    assert out.get(2).reason.startswith("rejected: jump")
    # Against a stale look (an outlier accepted long ago, or the object unseen while the crane
    # moved) the jump check does not apply: the next plausible estimate re-anchors it.
    stale = [(X_CO1_NOMINAL, SLAB)] + [(X_CO1_NOMINAL, None)] * 4 + [(X_CO1_NOMINAL, jump)]
    out, _ = _checked(*stale, config=jump_only)
    assert out.get(2).valid, out.get(2).reason
    # ... but the slab stands still in the base: 300 mm away from where it was, it stays rejected.
    out, _ = _checked(*stale)
    assert out.get(2).reason.startswith("rejected: target"), out.get(2).reason
    nan = RigidTransform([np.nan, 0.0, 1.0])
    out, _ = _checked((X_CO1_NOMINAL, nan))
    assert "non-finite" in out.get(2).reason and not out.get(2).valid


def test_non_finite_kinematics_rejects_everything():
    bad = RigidTransform([np.nan, 0, 0])
    out, rejected = _checked((X_CO1_NOMINAL, SLAB), X_BT_measured=bad)
    assert not out.get(1).valid and not out.get(2).valid and rejected == 2


def test_each_published_set_is_checked_once_when_its_update_comes():
    dut = ConsistencyChecker(ConsistencyConfig(target_confirmations=1), X_CO1_NOMINAL, 1, 2, period_s=0.1,
                             offset_s=0.01)
    context = dut.CreateDefaultContext()
    dut.X_BT_measured_input.FixValue(context, X_BT)
    bad = RigidTransform([0.1, 0.15, 0.45])  # off the mount: rejected
    dut.estimates_input.FixValue(context, EstimateSet(0.0, 0.0, "oracle", (
        ObjectEstimate(1, bad, 1.0, "", 0.0), ObjectEstimate(2, SLAB, 1.0, "", 0.0))))
    simulator = Simulator(dut, context)
    simulator.AdvanceTo(0.005)
    assert dut.estimates_output.Eval(context).source == "none"  # before its update: nothing yet
    simulator.AdvanceTo(0.35)  # four updates see the same set: it counts once
    assert dut.estimates_output.Eval(context).get(1).reason.startswith("rejected: peg mount")
    assert dut.rejected_count_output.Eval(context)[0] == 1
