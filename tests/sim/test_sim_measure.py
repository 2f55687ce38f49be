"""Object measures: rotation about an axis from quaternions (swing-twist), and slip at the contacts."""

from __future__ import annotations

import math

import mujoco
import numpy as np
import pytest
import torch

from anfis_torch.data.objects import DEFAULT_OBJECTS
from anfis_torch.planning import AnalyticalPlanner
from anfis_torch.sim import ContactSettings, PhysicsRollout, SlipMeter, StartGrasp, twist_swing_deg
from anfis_torch.sim.measure import finger_of_geom, quat_matrix


def _axis_angle(axis: np.ndarray, deg: float) -> np.ndarray:
    q = np.zeros(4)
    axis = np.asarray(axis, dtype=np.float64)
    mujoco.mju_axisAngle2Quat(q, axis / np.linalg.norm(axis), math.radians(deg))
    return q


def quat_mul(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    out = np.zeros(4)
    mujoco.mju_mulQuat(out, np.asarray(a, dtype=np.float64), np.asarray(b, dtype=np.float64))
    return out


def test_quaternion_matrices_equal_mujocos():
    rng = np.random.default_rng(1)
    q = rng.normal(size=(20, 4))
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    ref = np.zeros((20, 9))
    for i in range(20):
        mujoco.mju_quat2Mat(ref[i], q[i])
    assert np.allclose(quat_matrix(q), ref.reshape(20, 3, 3), atol=1e-15)


def test_twist_and_swing_recover_a_composed_rotation():
    rng = np.random.default_rng(0)
    for _ in range(200):
        axis = int(rng.integers(3))
        a = np.eye(3)[axis]
        b = np.cross(a, rng.normal(size=3))
        b /= np.linalg.norm(b)  # a swing axis perpendicular to a
        twist, swing = rng.uniform(-170, 170), rng.uniform(0, 90)
        ref = _axis_angle(rng.normal(size=3), rng.uniform(0, 180))
        # palm-frame rotation: first the twist about a, then the swing; applied to the reference pose
        q = quat_mul(quat_mul(_axis_angle(b, swing), _axis_angle(a, twist)), ref)
        t, s = twist_swing_deg(q, ref, axis)
        assert t == pytest.approx(twist, abs=1e-9) and s == pytest.approx(swing, abs=1e-6)
    # batched equals one by one; a pure rotation about another axis has no twist
    qs = np.stack([quat_mul(_axis_angle(np.eye(3)[2], d), _axis_angle(np.eye(3)[0], 30)) for d in (-20, 5, 40)])
    t, s = twist_swing_deg(qs, _axis_angle(np.eye(3)[0], 30), 2)
    assert np.allclose(t, [-20, 5, 40]) and np.allclose(s, 0, atol=1e-6)
    assert twist_swing_deg(_axis_angle(np.eye(3)[1], 25), np.array([1.0, 0, 0, 0]), 0) == pytest.approx((0.0, 25.0))


def _reference_slip_speed(scene) -> np.ndarray:
    """Naive per-finger mean tangential speed: material velocities of both bodies at each contact point."""
    m, d = scene.model, scene.data
    fog = finger_of_geom(scene)
    speeds: dict[int, list[float]] = {}
    for i in range(d.ncon):
        c = d.contact[i]
        if c.efc_address < 0:
            continue
        finger = max(fog[c.geom1], fog[c.geom2])
        if finger < 0:
            continue
        vel = []
        for body in (scene.object_body, m.geom_bodyid[c.geom2 if fog[c.geom2] >= 0 else c.geom1]):
            v6 = np.zeros(6)
            mujoco.mj_objectVelocity(m, d, mujoco.mjtObj.mjOBJ_BODY, int(body), v6, 0)  # at the body's CoM
            vel.append(v6[3:] + np.cross(v6[:3], c.pos - d.xipos[body]))
        rel = vel[0] - vel[1]
        n = c.frame[:3]
        speeds.setdefault(int(finger), []).append(float(np.linalg.norm(rel - rel.dot(n) * n)))
    out = np.zeros(3)
    for f, v in speeds.items():
        out[f] = np.mean(v)
    return out


@pytest.mark.parametrize("cone", ["elliptic", "pyramidal"])
def test_slip_meter_equals_the_relative_velocity_at_the_contacts(dataset, hand, cone):
    """The constraint-velocity slip equals the tangential relative velocity of the two bodies at each contact."""
    oid, axis = 2, 2  # the box about Z slides
    sim = PhysicsRollout(DEFAULT_OBJECTS[oid], hand=hand)
    seq = int(np.nonzero((dataset.seq_object == oid) & (dataset.seq_axis == axis))[0][0])
    settled = sim.settle(StartGrasp.from_dataset(dataset, seq), ContactSettings(cone=cone))
    g = dataset.initial_grasps(oid)
    i = int(np.nonzero(g.sequence == seq)[0][0])
    ref = AnalyticalPlanner(hand).rollout(torch.as_tensor(g.p0[i : i + 1]), torch.as_tensor(g.q0[i : i + 1]), axis, 1,
                                          max_steps=8, objects=g.objects(slice(i, i + 1)))  # fmt: skip
    targets, _ = sim._targets(settled, ref.q[0].numpy(), 0.5 * np.arange(ref.q.shape[1]), axis)  # (T+1, 16)
    scene = sim.scene
    meter = SlipMeter(scene)
    worst, total = 0.0, 0.0
    for target in targets[1:]:
        scene.data.ctrl[:] = target
        for _ in range(20):
            before = meter.slip.copy()
            mujoco.mj_step(scene.model, scene.data)
            meter.step()
            got = (meter.slip - before) / meter.dt
            want = _reference_slip_speed(scene)
            worst = max(worst, float(np.abs(got - want).max()))
            total += float(want.sum())
    assert total > 1e-3  # it did slide
    assert worst < 1e-6 * max(1.0, total), worst


def test_link_contacts_tell_a_phalanx_from_the_fingertip():
    """A 4 mm sphere placed in the index's middle phalanx touches that finger through a link; placed in
    the middle finger's fingertip capsule, through the fingertip only; far away, nothing."""
    from anfis_torch.data.objects import ObjectSpec
    from anfis_torch.sim import HandObjectScene, finger_contacts, link_contacts

    scene = HandObjectScene(ObjectSpec("bead", "sphere", (0.004,), (0.1, 0.0, 0.05)))
    m, d = scene.model, scene.data
    q16 = np.full(16, 0.3)
    scene.reset(q16, np.zeros(3) + 1.0, np.eye(3))  # out of reach
    mujoco.mj_forward(m, d)
    assert not finger_contacts(scene).any() and not link_contacts(scene).any()
    phalanx = next(g for g in range(m.ngeom) if m.geom_bodyid[g] == mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY,
                                                                                       "link_2.0"))
    for where, finger_touch, link_touch in (
            (d.geom_xpos[phalanx].copy(), [True, False, False], [True, False, False]),
            (d.geom_xpos[scene.index.tip_geom[2]].copy(), [False, False, True], [False, False, False])):
        scene.reset(q16, where, np.eye(3))
        mujoco.mj_forward(m, d)
        assert finger_contacts(scene).tolist() == finger_touch
        assert link_contacts(scene).tolist() == link_touch
