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


@pytest.mark.parametrize("axis", [0, 1, 2])
def test_the_step_needs_of_the_object_only_its_normals_at_the_fingertips(planner, grasp, axis):
    """Where the sphere ends touch, the rolling step about the object's normals alone (no shape, no
    pose) is the step about the object; normals tilted by 10 degrees give another step."""
    for p, q, obj in grasp:
        res = planner.step(p, q, axis, -1, objects=obj)
        n = planner.normals(p, q, obj)
        p_next, q_next = planner.step_about_normals(p, q, n, axis, -1)
        assert float((p_next - res.p_next).norm(dim=-1).max()) < 1e-9
        assert float((q_next - res.q_next).abs().max()) < 1e-8
        tilted = n + 0.18 * torch.linalg.cross(n, torch.tensor([0.0, 0.0, 1.0], dtype=n.dtype).expand_as(n), dim=-1)
        other, _ = planner.step_about_normals(p, q, tilted / tilted.norm(dim=-1, keepdim=True), axis, -1)
        assert float((other - res.p_next).norm(dim=-1).max()) > 1e-6  # about 1.5 % of a 0.26 mm step


def test_where_a_fingertip_side_touches_the_step_needs_where_along_it(default_dataset):
    """The default data set's sphere about Y from its second grasp: from step 12 the index finger
    touches the sphere with its side; the step about the normals needs where along the fingertip
    (then it is the step about the object up to the micrometre gaps the steps leave, under the
    planner's 5 um no-slip tolerance)."""
    ds = default_dataset
    planner = AnalyticalPlanner(AllegroHand(dtype=torch.float64))
    seq = int(np.nonzero((ds.seq_object == 0) & (ds.seq_axis == 1))[0][1])
    objects = ds.object_spec(0).objects(torch.as_tensor(ds.seq_centre[seq : seq + 1]), torch.as_tensor(ds.seq_rot[seq : seq + 1]))
    r = planner.rollout(torch.as_tensor(ds.seq_p0[seq : seq + 1]), torch.as_tensor(ds.seq_q0[seq : seq + 1]), 1, 1,
                        max_steps=16, objects=objects)
    assert int(r.n_steps[0]) == 16
    k = 16
    at = type(objects)(objects.shape, objects.size, r.obj_centre[:, k], r.obj_rot[:, k])
    p, q = r.p[:, k], r.q[:, k]
    along, n = planner.contacts(p, q, at)
    assert float(along.min()) < 0.97  # a side contact
    res = planner.step(p, q, 1, 1, objects=at)
    exact, _ = planner.step_about_normals(p, q, n, 1, 1, along=along)
    sphere_end, _ = planner.step_about_normals(p, q, n, 1, 1)
    assert float((exact - res.p_next).norm(dim=-1).max()) < 3e-6
    assert float((sphere_end - res.p_next).norm(dim=-1).max()) > 1e-5
    with pytest.raises(ValueError, match="expected along"):
        planner.step_about_normals(p, q, n, 1, 1, along=along + 1)


def test_the_step_about_normals_refuses_what_are_not_normals(planner, grasp):
    p, q, obj = grasp[0]
    n = planner.normals(p, q, obj)
    with pytest.raises(ValueError, match="expected unit normals"):
        planner.step_about_normals(p, q, 2 * n, 0, 1)
    with pytest.raises(ValueError, match="expected normal of shape"):
        planner.step_about_normals(p, q, n[:, :2], 0, 1)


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
