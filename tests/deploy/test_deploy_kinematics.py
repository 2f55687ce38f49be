"""The deploy side's numpy face of the hand model: golden FK, pytorch-kinematics, Jacobians, the one IK, gravity."""

from __future__ import annotations

import numpy as np
import pytest
import pytorch_kinematics as pk
import torch

from deploy.kinematics import DEFAULT_URDF, PLANNER_FINGERS, TIP_LINKS, HandModel

# Tip-sphere centres of the driver's home pose (index/middle 0,-10,45,45; ring 5,-5,50,45;
# thumb 60,25,15,45 degrees) in palm_link, from the Allegro V4 kinematic description.
HOME_DEG = (0, -10, 45, 45, 0, -10, 45, 45, 5, -5, 50, 45, 60, 25, 15, 45)
HOME_TIPS = np.array(
    [
        [0.038943, 0.052710, 0.103727],
        [0.038943, 0.000000, 0.106371],
        [0.048959, -0.047717, 0.095808],
        [0.106048, 0.062359, -0.031424],
    ]
)
ZERO_TIPS = np.array([[0.0, 0.055310, 0.133442], [0.0, 0.0, 0.1362], [0.0, -0.055310, 0.133442], [-0.0132, 0.167704, -0.086071]])


def test_golden_fingertips(model: HandModel):
    np.testing.assert_allclose(model.fingertips_all(np.radians(HOME_DEG)), HOME_TIPS, atol=2e-6)
    np.testing.assert_allclose(model.fingertips_all(np.zeros(16)), ZERO_TIPS, atol=2e-6)
    # planner order f1 index, f2 thumb, f3 middle
    np.testing.assert_allclose(model.fingertips(np.radians(HOME_DEG)), HOME_TIPS[list(PLANNER_FINGERS)], atol=2e-6)


def test_limits_and_names(model: HandModel):
    assert model.joint_names == tuple(f"joint_{i}.0" for i in range(16))
    assert model.lower[0] == pytest.approx(-0.47) and model.upper[1] == pytest.approx(1.61)
    assert model.lower[12] == pytest.approx(0.263) and model.upper[15] == pytest.approx(1.719)


def test_fk_matches_pytorch_kinematics(model: HandModel):
    chain = pk.build_chain_from_urdf(DEFAULT_URDF.read_bytes()).to(dtype=torch.float64)
    rng = np.random.default_rng(0)
    q = rng.uniform(model.lower, model.upper, size=(20, 16))
    out = chain.forward_kinematics(torch.tensor(q), frame_indices=chain.get_frame_indices(*TIP_LINKS))
    ref = np.stack([out[name].get_matrix()[:, :3, 3].numpy() for name in TIP_LINKS], axis=1)  # (B, 4, 3)
    ours = np.stack([model.fingertips_all(qi) for qi in q])
    np.testing.assert_allclose(ours, ref, atol=1e-6)  # pytorch-kinematics keeps the URDF in float32


def test_jacobian_matches_finite_differences(model: HandModel):
    q = np.random.default_rng(1).uniform(model.lower, model.upper)
    _, J = model.finger_jacobian(q)  # (4, 3, 4)
    eps = 1e-6
    for f in range(4):
        for j in range(4):
            e = np.zeros(16)
            e[4 * f + j] = eps
            num = (model.fingertips_all(q + e)[f] - model.fingertips_all(q - e)[f]) / (2 * eps)
            np.testing.assert_allclose(J[f, :, j], num, atol=1e-8)


def test_ik_returns_the_same_posture_from_any_start(model: HandModel):
    """One target, five starts spread over the joint ranges: one posture (the redundancy is resolved)."""
    q_goal = np.radians(HOME_DEG)
    q_goal[:4] = (0.1, 0.6, 0.7, 0.5)
    q_goal[12:] = (1.0, 0.6, 0.5, 0.6)
    q_goal[4:8] = (0.0, 0.7, 0.8, 0.3)
    target = model.fingertips(q_goal)  # (F, 3)
    rng = np.random.default_rng(7)
    sols = []
    for _ in range(5):
        q0 = q_goal + rng.uniform(-0.25, 0.25, 16)
        q, err = model.solve_fingertips(np.clip(q0, model.lower, model.upper), target)
        assert err < 1e-7
        sols.append(q)
    sols = np.stack(sols)
    planner_joints = [4 * f + j for f in PLANNER_FINGERS for j in range(4)]
    spread = sols[:, planner_joints].max(0) - sols[:, planner_joints].min(0)
    assert spread.max() < 1e-6, f"expected one posture, got joint spreads up to {spread.max():.2e} rad"


def test_gravity_is_the_hand_models(model: HandModel):
    q = np.radians([0, 40, 30, 30, 0, 40, 30, 30, 0, 40, 30, 30, 60, 25, 15, 45])
    g = np.array([0.0, 0.0, -9.81])
    expected = model.hand.gravity_torques(torch.tensor(q), torch.tensor(g))[0].numpy()
    np.testing.assert_allclose(model.gravity_torques(q, g), expected, rtol=0, atol=1e-15)  # same kernel, numpy
    assert np.abs(expected).max() > 0.01  # the project URDF carries inertials


def test_shapes_are_checked(model: HandModel):
    with pytest.raises(ValueError, match=r"expected a joint vector of shape \(16,\), got \(15,\)"):
        model.fingertips(np.zeros(15))
    with pytest.raises(ValueError, match=r"expected targets of shape \(3, 3\)"):
        model.solve_fingertips(np.zeros(16), np.zeros((4, 3)))


def test_bad_urdf_is_named():
    with pytest.raises(ValueError, match="expected tip link 'link_3.0_tip'"):
        HandModel('<robot name="x"><link name="palm_link"/></robot>', source="x.urdf")
    with pytest.raises(FileNotFoundError, match="expected the Allegro URDF"):
        from deploy.kinematics import load_hand_model

        load_hand_model("/nonexistent/hand.urdf")


def test_fingertips_many_equals_one_at_a_time(model):
    rng = np.random.default_rng(0)
    q = rng.uniform(model.lower, model.upper, size=(5, 16))
    np.testing.assert_allclose(model.fingertips_many(q), np.stack([model.fingertips(x) for x in q]), rtol=0, atol=1e-15)
    with pytest.raises(ValueError, match=r"\(B, 16\)"):
        model.fingertips_many(q[0])
