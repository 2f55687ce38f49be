"""Executing planned rotations on the hand holding the object: the analytical planner turns each object the commanded way."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from anfis_torch.data.objects import DEFAULT_OBJECTS
from anfis_torch.planning import AnalyticalPlanner
from anfis_torch.grip import GripSettings
from anfis_torch.sim import ContactSettings, PhysicsRollout, PhysicsSettings, PlannedRotation, StartGrasp, run_plans, summarize


def _plans(dataset, hand, oid: int, axis: int, sense: int, steps: int) -> list[PlannedRotation]:
    """The analytical planner (rolling contacts, the held object known) from the object's start grasps."""
    g = dataset.initial_grasps(oid)
    m = np.nonzero(g.axis == axis)[0]
    roll = AnalyticalPlanner(hand).rollout(torch.as_tensor(g.p0[m]), torch.as_tensor(g.q0[m]), axis, sense,
                                           max_steps=steps, objects=g.objects(m))  # fmt: skip
    out = []
    for b, seq in enumerate(g.sequence[m]):
        k = int(roll.n_steps[b])
        if k >= 4:  # the planner itself refuses some grasps early
            out.append(PlannedRotation("analytical", axis, int(seq), roll.q[b, : k + 1].numpy(),
                                       sense * 0.5 * np.arange(k + 1), roll.normal[b, : k + 1].numpy()))
    return out


@pytest.mark.parametrize("oid", range(4), ids=[s.name for s in DEFAULT_OBJECTS])
def test_analytical_planner_turns_each_object_in_the_commanded_sense(dataset, hand, oid):
    """Every axis and sense, the object's start grasps, up to 10 deg commanded.

    The planner's steps roll the tips on the object (its rolling contact model), so the object
    turns by about the commanded angle: about X and Y every grasp within 0.7-1.15 of it (the
    rigid-tip model turned it 1.2-1.8 times), about Z, where the torsional friction works
    against the turn, the median over the grasps at least 0.7 (measured: X/Y 0.73-1.08, Z
    medians 0.73-0.93). Every grasp that keeps the object turns it the commanded way; at most
    one grasp per axis and sense drops it (the cylinder from one grasp about Z+).

    With the fixed squeeze: this is the planner's contact model. The grip regulator (the
    default, tested in ``test_sim_grip.py``) deepens the thumb where it lags at the edge of its
    workspace, and the sphere's two grasps the planner stops at 12.5-13 deg about X+ turn 1.3-1.8
    times over their first 10 deg.
    """
    sim = PhysicsRollout(DEFAULT_OBJECTS[oid], PhysicsSettings(grip=GripSettings(enabled=False)), hand=hand)
    bad = []
    for axis in range(3):
        for sense in (1, -1):
            plans = _plans(dataset, hand, oid, axis, sense, steps=20)
            assert len(plans) >= 3
            res = run_plans(sim, dataset, plans)
            turned = np.array([sense * r.metrics()["object_deg"] for r in res])  # in the commanded sense
            commanded = np.array([abs(r.metrics()["commanded_deg"]) for r in res])
            ratio = turned / commanded
            kept = np.array([not r.dropped for r in res])
            assert kept.sum() >= len(res) - 1, ("XYZ"[axis], sense)
            if ((turned[kept] <= 0).any() or (axis < 2 and ((ratio < 0.7) | (ratio > 1.15)).any())
                    or (axis == 2 and np.median(ratio) < 0.7)):  # fmt: skip
                bad.append(("XYZ"[axis], sense, ratio.round(2).tolist()))
    assert bad == []


def test_rotation_api_is_deterministic_reuses_settled_grasps_and_takes_contact_per_call(dataset, hand):
    oid, axis = 2, 0
    sim = PhysicsRollout(DEFAULT_OBJECTS[oid], hand=hand)
    plan = _plans(dataset, hand, oid, axis, 1, steps=8)[0]
    grasp = StartGrasp.from_dataset(dataset, plan.sequence)
    a = sim.rotate(grasp, plan.joints, plan.commanded_deg, axis)
    b = sim.rotate(grasp, torch.as_tensor(plan.joints), torch.as_tensor(plan.commanded_deg), axis)
    assert a.metrics() == b.metrics() and np.array_equal(a.object_deg, b.object_deg)
    settled = sim.settle(grasp)
    c = sim.rotate(settled, plan.joints, plan.commanded_deg, axis)
    d = sim.rotate(settled, plan.joints, plan.commanded_deg, axis)  # restored, not continued
    assert c.metrics() == a.metrics() == d.metrics()
    slippery = sim.rotate(grasp, plan.joints, plan.commanded_deg, axis, contact=ContactSettings(sliding=0.3))
    assert slippery.contact.sliding == 0.3 and slippery.metrics() != a.metrics()
    assert sim.scene.model.geom_friction[sim.scene.object_geom, 0] == 0.3
    with pytest.raises(ValueError, match="contact settings the grasp settled with"):
        sim.rotate(settled, plan.joints, plan.commanded_deg, axis, contact=ContactSettings(sliding=0.3))
    with pytest.raises(ValueError, match="expected joints"):
        sim.rotate(grasp, plan.joints[:, :2], plan.commanded_deg, axis)
    with pytest.raises(ValueError, match="expected axis"):
        sim.rotate(grasp, plan.joints, plan.commanded_deg, 3)
    # no commanded step: nothing moves, the ratio is undefined
    still = sim.rotate(grasp, plan.joints[:1], plan.commanded_deg[:1], axis)
    m = still.metrics()
    assert m["steps"] == 0 and math.isnan(m["ratio"]) and not m["dropped"]
    # the report's summary: means over grasps (undefined ratios left out), per-grasp rows, JSON numbers only
    row = summarize([plan, plan], [a, still])["X"]["analytical"]
    assert row["grasps"] == 2 and row["dropped"] == 0 and row["ratio"] == pytest.approx(a.metrics()["ratio"])
    assert row["per_grasp"][1]["ratio"] is None
