"""The deploy hand model: FK against pytorch-kinematics and golden values, gravity two ways."""

from __future__ import annotations

import importlib.util

import numpy as np
import pytest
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
    pk = pytest.importorskip("pytorch_kinematics")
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


@pytest.mark.skipif(importlib.util.find_spec("anfis_torch.robot") is None, reason="anfis_torch.robot not installed")
def test_fingertips_match_project_robot(model: HandModel):
    from anfis_torch.robot import AllegroHand

    hand = AllegroHand()
    q = np.random.default_rng(2).uniform(model.lower, model.upper, size=(8, 16))
    ref = hand.fingertips(torch.tensor(q, dtype=torch.float64)).numpy()  # (B, F, 3) f1, f2, f3
    ours = np.stack([model.fingertips(qi) for qi in q])
    np.testing.assert_allclose(ours, ref, atol=1e-6)


# A two-link planar finger on revolute y joints, with inertials off the joint axes,
# to check the gravity model against a hand computation and dV/dq.
_PENDULUM = """<?xml version="1.0"?>
<robot name="p">
  <link name="palm_link"/>
  {fingers}
</robot>"""
_FINGER = """
  <link name="l{f}0"><inertial><origin xyz="0 0 0.01"/><mass value="0.1"/>
    <inertia ixx="1e-5" ixy="0" ixz="0" iyy="2e-5" iyz="0" izz="3e-5"/></inertial></link>
  <link name="l{f}1"><inertial><origin xyz="0 0 0.02"/><mass value="0.2"/>
    <inertia ixx="1e-5" ixy="0" ixz="0" iyy="1e-5" iyz="0" izz="1e-5"/></inertial></link>
  <link name="l{f}2"><inertial><origin xyz="0.01 0 0.03" rpy="0.3 0 0"/><mass value="0.05"/>
    <inertia ixx="2e-6" ixy="1e-7" ixz="0" iyy="3e-6" iyz="0" izz="4e-6"/></inertial></link>
  <link name="l{f}3"><inertial><origin xyz="0 0 0.01"/><mass value="0.03"/>
    <inertia ixx="1e-6" ixy="0" ixz="0" iyy="1e-6" iyz="0" izz="1e-6"/></inertial></link>
  <link name="{tip}"><inertial><mass value="0.02"/><inertia ixx="1e-7" ixy="0" ixz="0" iyy="1e-7" iyz="0" izz="1e-7"/></inertial></link>
  <joint name="j{f}0" type="revolute"><parent link="palm_link"/><child link="l{f}0"/>
    <origin xyz="0 {y} 0"/><axis xyz="0 1 0"/><limit lower="-2" upper="2"/></joint>
  <joint name="j{f}1" type="revolute"><parent link="l{f}0"/><child link="l{f}1"/>
    <origin xyz="0 0 0.05"/><axis xyz="0 1 0"/><limit lower="-2" upper="2"/></joint>
  <joint name="j{f}2" type="revolute"><parent link="l{f}1"/><child link="l{f}2"/>
    <origin xyz="0 0 0.04"/><axis xyz="1 0 0"/><limit lower="-2" upper="2"/></joint>
  <joint name="j{f}3" type="revolute"><parent link="l{f}2"/><child link="l{f}3"/>
    <origin xyz="0 0 0.03" rpy="0 0.2 0"/><axis xyz="0 1 0"/><limit lower="-2" upper="2"/></joint>
  <joint name="t{f}" type="fixed"><parent link="l{f}3"/><child link="{tip}"/><origin xyz="0 0 0.02"/></joint>
"""


@pytest.fixture(scope="module")
def synthetic() -> HandModel:
    fingers = "".join(_FINGER.format(f=f, tip=tip, y=0.03 * f) for f, tip in enumerate(TIP_LINKS))
    return HandModel(_PENDULUM.format(fingers=fingers))


def test_gravity_first_joint_by_hand(synthetic: HandModel):
    """All joints at 0, gravity along -x: joint 0 (axis y) holds sum m_k * g * z_k."""
    g = np.array([-9.81, 0.0, 0.0])
    G = synthetic.gravity_torques(np.zeros(16), g)
    # COM heights above joint 0: 0.01, 0.05+0.02, 0.09+0.03, then link 3 pitched by 0.2 rad at
    # 0.12: its COM 0.01 and the lumped tip 0.02 along its tilted z
    z = np.array([0.01, 0.07, 0.12, 0.12 + 0.01 * np.cos(0.2), 0.12 + 0.02 * np.cos(0.2)])
    m = np.array([0.1, 0.2, 0.05, 0.03, 0.02])
    # turning about +y moves a point at height z towards +x, against gravity (-x):
    # V = sum m g x_k, dV/dq0 = sum m g z_k > 0
    expected = (m * 9.81 * z).sum()
    assert G[0] == pytest.approx(expected, rel=1e-9)
    assert G[2] == pytest.approx(0.0, abs=1e-12)  # joint 2 turns about x: no moment from a weight along -x


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_gravity_is_gradient_of_potential(synthetic: HandModel, seed: int):
    rng = np.random.default_rng(seed)
    q = rng.uniform(-1.5, 1.5, 16)
    g = rng.normal(size=3) * 5
    G = synthetic.gravity_torques(q, g)
    eps = 1e-6
    num = np.array(
        [(synthetic.potential_energy(q + eps * e, g) - synthetic.potential_energy(q - eps * e, g)) / (2 * eps) for e in np.eye(16)]
    )
    np.testing.assert_allclose(G, num, atol=1e-9)


def test_mass_matrix_diagonal_matches_kinetic_energy(synthetic: HandModel):
    """M_ii from the model equals 2 T / qd_i^2 computed from link velocities (finite differences)."""
    q = np.random.default_rng(3).uniform(-1, 1, 16)
    Mdiag = synthetic.mass_matrix_diagonal(q)
    eps = 1e-6
    for i in (0, 1, 2, 3, 13):
        e = np.zeros(16)
        e[i] = eps
        Fp, Fm = synthetic.joint_frames(q + e), synthetic.joint_frames(q - e)
        T2 = 0.0
        f = i // 4
        for k in range(4):
            Rp, Rm = Fp[f, k, :3, :3], Fm[f, k, :3, :3]
            cp = Rp @ synthetic.coms[f, k] + Fp[f, k, :3, 3]
            cm = Rm @ synthetic.coms[f, k] + Fm[f, k, :3, 3]
            v = (cp - cm) / (2 * eps)
            W = (Rp - Rm) / (2 * eps) @ ((Rp + Rm) / 2).T  # skew(omega)
            w = np.array([W[2, 1], W[0, 2], W[1, 0]])
            I_w = ((Rp + Rm) / 2) @ synthetic.inertias[f, k] @ ((Rp + Rm) / 2).T
            T2 += synthetic.masses[f, k] * v @ v + w @ I_w @ w
        assert Mdiag[i] == pytest.approx(T2, rel=1e-5)


def test_bad_urdf_is_named():
    with pytest.raises(ValueError, match="expected tip link 'link_3.0_tip'"):
        HandModel('<robot name="x"><link name="palm_link"/></robot>', source="x.urdf")
    with pytest.raises(FileNotFoundError, match="expected the Allegro URDF"):
        from deploy.kinematics import load_hand_model

        load_hand_model("/nonexistent/hand.urdf")


def test_project_urdf_carries_inertials_for_gravity(model: HandModel):
    """The project URDF has link inertials: gravity torques are real and the gradient of the potential."""
    q = np.radians([0, 40, 30, 30, 0, 40, 30, 30, 0, 40, 30, 30, 60, 25, 15, 45])
    g = np.array([0.0, 0.0, -9.81])
    G = model.gravity_torques(q, g)
    assert np.abs(G).max() > 0.01  # N m: the fingers weigh something
    eps = 1e-6
    num = np.array([(model.potential_energy(q + eps * e, g) - model.potential_energy(q - eps * e, g)) / (2 * eps)
                    for e in np.eye(16)])
    np.testing.assert_allclose(G, num, atol=1e-9)
