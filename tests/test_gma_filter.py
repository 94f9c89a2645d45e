"""The GmaFilter alone, and on the schedule of the estimator and the checker it follows.

The filter's maths and step are tested without a simulator in test_gma.py."""

import math

import numpy as np
import pytest
from pydrake.math import RigidTransform, RollPitchYaw
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder

from hdlr.consistency import ConsistencyConfig
from hdlr.gma import GmaConfig
from hdlr.systems.consistency_checker import ConsistencyChecker
from hdlr.systems.gma_filter import GmaFilter
from hdlr.systems.messages import EstimateSet, ObjectEstimate
from hdlr.systems.pose_estimator import PoseEstimator


def _set(stamp, x, valid=True):
    X = RigidTransform(RollPitchYaw(0, 0, math.radians(10 * x)), [x, 0, 1])
    e = ObjectEstimate(2, X if valid else None, 1.0, "" if valid else "not detected: dropout", stamp)
    return EstimateSet(stamp, stamp, "oracle+checked", (e,))


def test_filter_averages_new_estimates_once_each():
    dut = GmaFilter([2], GmaConfig(weight=0.5, reset_after_s=10.0), period_s=0.1, offset_s=0.002)
    context = dut.CreateDefaultContext()
    simulator = Simulator(dut, context)
    assert dut.estimates_output.Eval(context).get(2).reason == "no estimate yet"
    for stamp, x in ((0.0, 0.0), (0.3, 1.0)):
        dut.estimates_input.FixValue(context, _set(stamp, x))
        simulator.AdvanceTo(stamp + 0.25)  # several updates see the same set: it counts once
    out = dut.estimates_output.Eval(context)
    e = out.get(2)
    assert e.samples == 2 and e.stamp == pytest.approx(0.3)
    assert e.X_CO.translation()[0] == pytest.approx(0.5)
    assert math.degrees(e.X_CO.rotation().ToAngleAxis().angle()) == pytest.approx(5.0)
    assert out.source == "oracle+checked+gma"


def test_missing_estimate_holds_with_its_reason():
    dut = GmaFilter([2], GmaConfig(weight=0.5, reset_after_s=1.0), period_s=0.3, offset_s=0.01)
    context = dut.CreateDefaultContext()
    simulator = Simulator(dut, context)
    for stamp, valid in ((0.0, True), (0.3, False)):
        dut.estimates_input.FixValue(context, _set(stamp, 0.0, valid))
        simulator.AdvanceTo(stamp + 0.05)
    held = dut.estimates_output.Eval(context).get(2)
    assert held.valid and held.stamp == 0.0 and "dropout" in held.note


def test_weight_is_checked():
    with pytest.raises(ValueError):
        GmaFilter([2], GmaConfig(weight=1.5), period_s=0.3, offset_s=0.01)


class _CountingTruth:
    """An estimator that sees the peg and slab at poses that change with every image."""

    label, needs_image, needs_truth = "fake", False, True

    def estimate_from_truth(self, body_poses, image_index):
        return {1: (RigidTransform([0.0, 0.15, 0.45]), 1.0, ""),
                2: (RigidTransform([0.001 * image_index, 0.1, 1.0]), 1.0, "")}


def test_checker_and_filter_follow_each_publication():
    """As wired in the pipeline: published at t_k + latency, checked one step and filtered two
    steps later, each image once; at no time does the filter lag a publication by a period."""
    period, latency, step = 0.3, 0.306, 0.001
    builder = DiagramBuilder()
    estimator = builder.AddSystem(PoseEstimator(_CountingTruth(), (1, 2), period, latency))
    published = estimator.publication_offset_s
    assert published == pytest.approx(0.006)
    checker = builder.AddSystem(ConsistencyChecker(
        # one look is enough to anchor the slab here: every image must reach the filter
        ConsistencyConfig(target_confirmations=1), RigidTransform([0.0, 0.15, 0.45]), 1, 2, period, published + step))
    gma = builder.AddSystem(GmaFilter((1, 2), GmaConfig(weight=1.0), period, published + 2 * step))
    builder.Connect(estimator.estimates_output, checker.estimates_input)
    builder.Connect(checker.estimates_output, gma.estimates_input)
    builder.ExportInput(estimator.body_poses_input, "body_poses")
    builder.ExportInput(checker.X_BT_measured_input, "X_BT_measured")
    diagram = builder.Build()
    context = diagram.CreateDefaultContext()
    diagram.GetInputPort("body_poses").FixValue(context, [RigidTransform()])
    diagram.GetInputPort("X_BT_measured").FixValue(
        context, RigidTransform(RollPitchYaw(np.radians([-90, 0, -90])), [4.5, 0, 1.5]))
    simulator = Simulator(diagram, context)
    gma_context = gma.GetMyContextFromRoot(context)
    for k in range(4):
        t_published = k * period + latency
        simulator.AdvanceTo(t_published + 1.5 * step)  # checked, not yet filtered
        checked = checker.estimates_output.Eval(checker.GetMyContextFromRoot(context))
        assert checked.stamp == pytest.approx(k * period)
        assert gma.estimates_output.Eval(gma_context).stamp != pytest.approx(k * period)
        simulator.AdvanceTo(t_published + 2.5 * step)
        filtered = gma.estimates_output.Eval(gma_context)
        assert filtered.stamp == pytest.approx(k * period)
        assert filtered.get(2).samples == k + 1  # each image entered once
        assert filtered.get(2).X_CO.translation()[0] == pytest.approx(0.001 * k)
