"""The analytical planner's rolling model: the object turns by the step, the contacts neither slip nor part."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from anfis_torch.data import DEFAULT_OBJECTS, sample_grasps
from anfis_torch.geometry import grasp_area, rotation_about_axis, twist_angle
from anfis_torch.hand import AllegroHand, IKSettings
from anfis_torch.planning import AnalyticalPlanner, AnalyticalSettings, StopReason


@pytest.fixture(scope="module")
def hand() -> AllegroHand:
    return AllegroHand()


@pytest.fixture(scope="module")
def planner(hand: AllegroHand) -> AnalyticalPlanner:
    return AnalyticalPlanner(hand)


@pytest.fixture(scope="module")
def grasp(hand: AllegroHand, planner: AnalyticalPlanner):
    """Two grasps of every object: tips, joints, the objects."""
    out = []
    for i, spec in enumerate(DEFAULT_OBJECTS):
        g = sample_grasps(hand, planner, spec, 2, torch.Generator().manual_seed(10 + i))
        assert bool(g.found.all())
        out.append((g.p, g.q, spec.objects(g.centre, g.rot)))
    return out


@pytest.mark.parametrize("axis", [0, 1, 2])
def test_a_step_turns_the_object_by_the_step_and_keeps_the_contacts(planner, grasp, axis):
    for p, q, obj in grasp:
        res = planner.step(p, q, axis, 1, objects=obj)
        assert bool(res.ok.all()), [StopReason(int(r)).label for r in res.reason]
        # the object turned by exactly the step about the axis
        turn = twist_angle(torch.matmul(res.objects.rot, obj.rot.transpose(-1, -2)), axis)
        torch.testing.assert_close(torch.rad2deg(turn), torch.full_like(turn, 0.5), atol=1e-9, rtol=0)
        # no slip and no gap: the material points met the object's, the fingertips stayed tangent
        assert float(res.contact_err.max()) < 5e-6
        # the fingertip triangle did not turn by the step: the contacts rolled
        tips_turn = rotation_about_axis(p, res.p_next, axis)
        assert float((tips_turn - 0.5).abs().max()) > 1e-3


def test_the_joints_stay_the_ik_posture_of_the_centres(hand, planner, grasp):
    """After a rolling step, the IK from a far start returns the same joints for the same centres."""
    p, q, obj = grasp[0]
    res = planner.step(p, q, 2, 1, objects=obj)
    again = hand.ik(res.p_next, q0=hand.q_rest_f + 0.2, settings=IKSettings(step_tol=1e-9))
    assert float((again.q - res.q_next).abs().max()) < 1e-4


def test_rolling_rollout_records_poses_and_normals(planner, grasp):
    p, q, obj = grasp[1]
    r = planner.rollout(p, q, 0, 1, max_steps=6, objects=obj)
    assert r.obj_rot is not None and r.normal is not None
    assert r.normal.shape == r.p.shape
    k = int(r.n_steps[0])
    turn = twist_angle(torch.matmul(r.obj_rot[0, k], r.obj_rot[0, 0].T), 0)
    assert math.degrees(float(turn)) == pytest.approx(0.5 * k, abs=1e-6)
    # normals are the object's at every recorded state
    again = planner.normals(r.p[:, k], r.q[:, k], type(obj)(obj.shape, obj.size, r.obj_centre[:, k], r.obj_rot[:, k]))
    torch.testing.assert_close(again, r.normal[:, k])


def test_rolling_needs_the_objects_and_rigid_does_not(hand, planner, grasp):
    p, q, _ = grasp[0]
    with pytest.raises(ValueError, match="expected the held objects"):
        planner.step(p, q, 0, 1)
    rigid = AnalyticalPlanner(hand, AnalyticalSettings(contact="rigid"))
    res = rigid.step(p, q, 0, 1, area0=grasp_area(p))
    assert res.objects is None and res.p_next.shape == p.shape


def test_rolling_rollout_of_a_batch_equals_one_grasp_at_a_time(default_dataset):
    """The data set plans all its runs in one batch, the evaluation a few at a time: a grasp's run
    must not depend on the others in its batch. The rolling step's Newton iterations freeze a finger
    whose contact met its target; before, they ran on while any row of the batch had not, and every
    extra IK call moved the joints along the finger's null space (the default data set's first two
    sphere X grasps, 30 steps: 1.6e-4 rad apart as a pair; every forward run of the 120-run batch
    up to 1.7e-3 rad from its run alone)."""
    from anfis_torch.planning.contact import Objects

    ds = default_dataset
    planner = AnalyticalPlanner(AllegroHand(dtype=torch.float64))
    seqs = [int(s) for s in np.nonzero((ds.seq_object == 0) & (ds.seq_axis == 0))[0][[0, 4]]]
    spec = ds.object_spec(0)
    p0, q0 = torch.as_tensor(ds.seq_p0[seqs]), torch.as_tensor(ds.seq_q0[seqs])
    objects = spec.objects(torch.as_tensor(ds.seq_centre[seqs]), torch.as_tensor(ds.seq_rot[seqs]))
    batch = planner.rollout(p0, q0, 0, 1, max_steps=30, objects=objects)
    for b in range(len(seqs)):
        alone = Objects(*(getattr(objects, f)[b : b + 1] for f in ("shape", "size", "centre", "rot")))
        one = planner.rollout(p0[b : b + 1], q0[b : b + 1], 0, 1, max_steps=30, objects=alone)
        k = int(one.n_steps[0])
        assert k == int(batch.n_steps[b]) > 20
        assert float((one.q[0, : k + 1] - batch.q[b, : k + 1]).abs().max()) <= 1e-12, b
