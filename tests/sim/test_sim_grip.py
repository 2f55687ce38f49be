"""Grip from proprioception: a plan that opens the grasp keeps the object only with the regulator."""

from __future__ import annotations

import numpy as np
import torch

from anfis_torch.data.objects import DEFAULT_OBJECTS
from anfis_torch.grip import GripSettings
from anfis_torch.planning import AnalyticalPlanner
from anfis_torch.sim import PhysicsRollout, PhysicsSettings, StartGrasp


def test_a_plan_that_opens_the_grasp_drops_the_sphere_unless_the_grip_follows(dataset, hand):
    """The analytical planner's 10 deg about X of the sphere with each fingertip drifted 0.15 mm per
    step out along its contact normal (3 mm at the end, as a learned planner drifts on an unseen
    object). With the fixed 2 mm squeeze the springs relax and the sphere falls from every grasp
    (measured: 5 of 5, after 4.5-9.5 deg); the regulator reads only the fingertips of the joints and
    keeps every grasp, turning the sphere 0.83-1.02 times the commanded angle."""
    oid, axis, steps, drift = 0, 0, 20, 1.5e-4
    g = dataset.initial_grasps(oid)
    m = np.nonzero(g.axis == axis)[0]
    roll = AnalyticalPlanner(hand).rollout(torch.as_tensor(g.p0[m]), torch.as_tensor(g.q0[m]), axis, 1,
                                           max_steps=steps, objects=g.objects(m))  # fmt: skip
    sims = {on: PhysicsRollout(DEFAULT_OBJECTS[oid], PhysicsSettings(grip=GripSettings(enabled=on)), hand)
            for on in (False, True)}
    dropped = {False: 0, True: 0}
    ratios = []
    runs = 0
    for b in range(len(m)):
        if int(roll.n_steps[b]) < steps:
            continue
        runs += 1
        p, n = roll.p[b, : steps + 1], roll.normal[b, : steps + 1]
        opened = p + n * (drift * torch.arange(steps + 1, dtype=torch.float64))[:, None, None]
        q = hand.ik(opened, roll.q[b, : steps + 1]).q
        cmd = 0.5 * np.arange(steps + 1)
        for on, sim in sims.items():
            res = sim.rotate(StartGrasp.from_dataset(dataset, int(g.sequence[m][b])), q, cmd, axis, normals=n)
            dropped[on] += res.dropped
            if on and not res.dropped:
                ratios.append(res.metrics()["object_deg"] / cmd[-1])
    assert runs >= 3
    assert dropped[False] >= runs - 1  # the fixed squeeze loses the sphere
    assert dropped[True] == 0
    assert min(ratios) > 0.75 and max(ratios) < 1.15
