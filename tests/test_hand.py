"""The one hand model: URDF, FK against reference values and pytorch-kinematics, Jacobians, gravity, inertia, scripting."""

from __future__ import annotations

import json
import math
import xml.etree.ElementTree as ET
from pathlib import Path

import numpy as np
import pytest
import torch

import pytorch_kinematics as pk

from anfis_torch.hand import (
    FINGER_JOINTS,
    FINGERS,
    HOME_POSE,
    N_JOINTS,
    TIP_LINKS,
    URDF_FINGERS,
    URDF_PATH,
    AllegroHand,
    fk,
    fk_jacobian,
    gravity_torques,
    joint_frames,
    mass_matrix_diagonal,
    read_urdf,
)

GOLDEN = Path(__file__).parent / "golden" / "robot_fk_reference.json"
FINGER_BY_NAME = {"index": "f1", "thumb": "f2", "middle": "f3", "ring": "ring"}


@pytest.fixture(scope="module")
def hand() -> AllegroHand:
    return AllegroHand()


def _random_q16(hand: AllegroHand, n: int, seed: int) -> torch.Tensor:
    g = torch.Generator().manual_seed(seed)
    return hand.lower + (hand.upper - hand.lower) * torch.rand(n, N_JOINTS, generator=g, dtype=torch.float64)


def test_urdf_is_the_project_file_with_16_revolute_joints():
    assert URDF_PATH.is_file()
    assert URDF_PATH.parent.name == "allegro_hand_right"
    root = ET.parse(URDF_PATH).getroot()
    revolute = [j for j in root.iter("joint") if j.get("type") == "revolute"]
    assert [j.get("name") for j in revolute] == [f"joint_{i}.0" for i in range(16)]
    tips = {j.find("child").get("link") for j in root.iter("joint") if j.get("type") == "fixed"}
    assert tips == {"link_3.0_tip", "link_7.0_tip", "link_11.0_tip", "link_15.0_tip"}
    assert root.find("link/visual") is None  # no meshes shipped


def test_urdf_limits_match_joint_table(hand: AllegroHand):
    # the joint table of urdf/allegro_hand_right/README.md, in URDF order
    finger = [(-0.47, 0.47), (-0.196, 1.61), (-0.174, 1.709), (-0.227, 1.618)]
    thumb = [(0.263, 1.396), (-0.105, 1.163), (-0.189, 1.644), (-0.162, 1.719)]
    expected = np.array(finger * 3 + thumb)
    got = np.stack([hand.lower.numpy(), hand.upper.numpy()], 1)
    np.testing.assert_allclose(got, expected, atol=1e-6)
    for i, f in enumerate(FINGERS):
        np.testing.assert_array_equal(hand.lower_f[i].numpy(), hand.lower[list(FINGER_JOINTS[f])].numpy())


def test_fk_matches_reference_values(hand: AllegroHand):
    cases = json.loads(GOLDEN.read_text())["cases"]
    assert len(cases) == 12
    for case in cases:
        f = FINGER_BY_NAME[case["finger"]]
        q = case["q"] if "q" in case else [math.radians(d) for d in case["q_deg"]]
        q16 = torch.zeros(N_JOINTS, dtype=torch.float64)
        q16[list(FINGER_JOINTS[f])] = torch.tensor(q, dtype=torch.float64)
        tips = hand.fingertips_all(q16)[0]  # (4, 3) index, middle, ring, thumb
        got = tips[URDF_FINGERS.index(f)].numpy()
        np.testing.assert_allclose(got, case["tip"], atol=1e-6, err_msg=f"{case['pose']} {case['finger']}")
        if f != "ring":
            np.testing.assert_allclose(hand.fingertips(q16)[0, FINGERS.index(f)].numpy(), case["tip"], atol=1e-6)


def test_home_pose_is_the_driver_pose(hand: AllegroHand):
    np.testing.assert_allclose(np.degrees(hand.home.numpy())[12:], [60, 25, 15, 45])
    assert len(HOME_POSE) == N_JOINTS


def _pk_reference(q16: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Tips (B, F, 3) and position Jacobians (B, F, 3, J) of f1, f2, f3 by pytorch-kinematics itself."""
    urdf = URDF_PATH.read_bytes()
    tips, jacs = [], []
    for f in FINGERS:
        chain = pk.build_serial_chain_from_urdf(urdf, TIP_LINKS[f]).to(dtype=torch.float64)
        q = q16[:, list(FINGER_JOINTS[f])]
        tips.append(chain.forward_kinematics(q).get_matrix()[:, :3, 3])
        jacs.append(chain.jacobian(q)[:, :3])
    return torch.stack(tips, 1), torch.stack(jacs, 1)


@pytest.mark.parametrize("dtype", [torch.float64, torch.float32])
def test_fk_and_jacobian_match_pytorch_kinematics(hand: AllegroHand, dtype):
    q16 = _random_q16(hand, 64, seed=1)
    ref, ref_jac = _pk_reference(q16)
    if dtype == torch.float64:
        got, jac = hand.fingertips(q16), hand.jacobian_f(hand.split(q16))
        tol = 1e-6  # pytorch-kinematics keeps the URDF numbers in float32; we read them in float64
    else:
        h32 = AllegroHand(dtype=torch.float32)
        got, jac = h32.fingertips(q16).double(), h32.jacobian_f(h32.split(q16)).double()
        tol = 2e-6
    assert (got - ref).abs().max().item() < tol
    assert (jac - ref_jac).abs().max().item() < tol


def test_whole_hand_fk_matches_pytorch_kinematics_chain(hand: AllegroHand):
    chain = pk.build_chain_from_urdf(URDF_PATH.read_bytes()).to(dtype=torch.float64)
    q16 = _random_q16(hand, 20, seed=6)
    names = [TIP_LINKS[f] for f in URDF_FINGERS]
    out = chain.forward_kinematics(q16, frame_indices=chain.get_frame_indices(*names))
    ref = torch.stack([out[n].get_matrix()[:, :3, 3] for n in names], 1)  # (B, 4, 3) URDF order
    assert (hand.fingertips_all(q16) - ref).abs().max().item() < 1e-6


def test_jacobian_matches_finite_differences(hand: AllegroHand):
    qf = hand.split(_random_q16(hand, 8, seed=2))
    jac = hand.jacobian_f(qf)
    eps = 1e-6
    for j in range(4):
        dq = torch.zeros_like(qf)
        dq[..., j] = eps
        fd = (hand.fingertips_f(qf + dq) - hand.fingertips_f(qf - dq)) / (2 * eps)  # (B, F, 3)
        assert (fd - jac[..., j]).abs().max().item() < 1e-8


def test_batched_equals_loop(hand: AllegroHand):
    q16 = _random_q16(hand, 16, seed=3)
    batched = hand.fingertips(q16)
    for b in range(16):
        assert torch.allclose(hand.fingertips(q16[b]), batched[b : b + 1], atol=1e-15)


def test_kernels_script_and_agree(hand: AllegroHand):
    qf = hand.split(_random_q16(hand, 4, seed=4))
    g = torch.tensor([0.0, 0.0, -9.81], dtype=torch.float64)
    assert torch.equal(torch.jit.script(fk)(qf, hand.chain), fk(qf, hand.chain))
    assert torch.allclose(torch.jit.script(fk_jacobian)(qf, hand.chain)[1], hand.jacobian_f(qf))
    q4 = _random_q16(hand, 4, seed=5).reshape(4, 4, 4)
    assert torch.allclose(torch.jit.script(gravity_torques)(q4, hand.chain_urdf, g), gravity_torques(q4, hand.chain_urdf, g))


def test_split_merge_roundtrip(hand: AllegroHand):
    q16 = _random_q16(hand, 5, seed=5)
    qf = hand.split(q16)
    assert qf.shape == (5, 3, 4)
    assert torch.equal(hand.merge(qf, q16), q16)
    merged = hand.merge(qf)  # ring from the home pose
    assert torch.equal(merged[:, 8:12], hand.home[8:12].expand(5, 4))
    assert torch.equal(merged[:, 12:16], q16[:, 12:16])


def test_shape_errors_name_expected_and_got(hand: AllegroHand):
    with pytest.raises(ValueError, match=r"expected joint vectors of shape \(B, 16\).*got \(2, 15\)"):
        hand.fingertips(torch.zeros(2, 15))
    with pytest.raises(ValueError, match=r"expected finger joints of shape \(B, 3, 4\).*got \(2, 4, 4\)"):
        hand.fingertips_f(torch.zeros(2, 4, 4))
    with pytest.raises(FileNotFoundError, match="expected a URDF file at"):
        AllegroHand(urdf_path="/nonexistent/hand.urdf")
    with pytest.raises(ValueError, match="expected tip link 'link_3.0_tip'"):
        AllegroHand('<robot name="x"><link name="palm_link"/></robot>')


def test_limit_margin(hand: AllegroHand):
    qf = hand.q_rest_f[None].clone()
    assert torch.allclose(hand.limit_margin_f(qf), (0.5 * (hand.upper_f - hand.lower_f)).amin(-1)[None])
    qf[0, 1, 2] = hand.upper_f[1, 2] + 0.1
    assert hand.limit_margin_f(qf)[0, 1].item() == pytest.approx(-0.1)


# A two-link-and-more planar finger on revolute joints, with inertials off the joint axes,
# to check the gravity model against a hand computation, dV/dq and the kinetic energy.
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
    <origin xyz="0 {y} 0"/><axis xyz="0 1 0"/><limit lower="-2" upper="2" effort="1" velocity="1"/></joint>
  <joint name="j{f}1" type="revolute"><parent link="l{f}0"/><child link="l{f}1"/>
    <origin xyz="0 0 0.05"/><axis xyz="0 1 0"/><limit lower="-2" upper="2" effort="1" velocity="1"/></joint>
  <joint name="j{f}2" type="revolute"><parent link="l{f}1"/><child link="l{f}2"/>
    <origin xyz="0 0 0.04"/><axis xyz="1 0 0"/><limit lower="-2" upper="2" effort="1" velocity="1"/></joint>
  <joint name="j{f}3" type="revolute"><parent link="l{f}2"/><child link="l{f}3"/>
    <origin xyz="0 0 0.03" rpy="0 0.2 0"/><axis xyz="0 1 0"/><limit lower="-2" upper="2" effort="1" velocity="1"/></joint>
  <joint name="t{f}" type="fixed"><parent link="l{f}3"/><child link="{tip}"/><origin xyz="0 0 0.02"/></joint>
"""


@pytest.fixture(scope="module")
def synthetic() -> AllegroHand:
    tips = [TIP_LINKS[f] for f in URDF_FINGERS]
    return AllegroHand(_PENDULUM.format(fingers="".join(_FINGER.format(f=f, tip=t, y=0.03 * f) for f, t in enumerate(tips))))


def test_urdf_inertials_are_lumped_into_the_moving_link():
    d = read_urdf(URDF_PATH, [TIP_LINKS["f1"]])
    # link_3.0 (0.0096 kg) carries its tip link (0.0168 kg) by a fixed joint
    assert d.params.mass[0, 3].item() == pytest.approx(0.0096 + 0.0168)
    assert d.joint_names == ("joint_0.0", "joint_1.0", "joint_2.0", "joint_3.0")


def test_gravity_first_joint_by_hand(synthetic: AllegroHand):
    """All joints at 0, gravity along -x: joint 0 (axis y) holds sum m_k * g * z_k."""
    G = synthetic.gravity_torques(torch.zeros(16, dtype=torch.float64), [-9.81, 0.0, 0.0])[0]
    # COM heights above joint 0: 0.01, 0.05+0.02, 0.09+0.03, then link 3 pitched by 0.2 rad at
    # 0.12: its COM 0.01 and the lumped tip 0.02 along its tilted z
    z = np.array([0.01, 0.07, 0.12, 0.12 + 0.01 * np.cos(0.2), 0.12 + 0.02 * np.cos(0.2)])
    m = np.array([0.1, 0.2, 0.05, 0.03, 0.02])
    # turning about +y moves a point at height z towards +x, against gravity (-x): dV/dq0 = sum m g z_k > 0
    assert G[0].item() == pytest.approx((m * 9.81 * z).sum(), rel=1e-9)
    assert G[2].item() == pytest.approx(0.0, abs=1e-12)  # joint 2 turns about x: no moment from a weight along -x


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_gravity_is_gradient_of_potential(synthetic: AllegroHand, seed: int):
    g = torch.Generator().manual_seed(seed)
    q = (torch.rand(16, generator=g, dtype=torch.float64) - 0.5) * 3
    grav = torch.randn(3, generator=g, dtype=torch.float64) * 5
    q_req = q.clone().requires_grad_(True)
    v = synthetic.potential_energy(q_req, grav).sum()
    (grad,) = torch.autograd.grad(v, q_req)
    assert torch.allclose(synthetic.gravity_torques(q, grav)[0], grad, atol=1e-12)


def test_gravity_on_the_project_urdf_is_real_and_the_gradient(hand: AllegroHand):
    q = torch.tensor(np.radians([0, 40, 30, 30, 0, 40, 30, 30, 0, 40, 30, 30, 60, 25, 15, 45]))
    g = torch.tensor([0.0, 0.0, -9.81], dtype=torch.float64)
    G = hand.gravity_torques(q, g)[0]
    assert G.abs().max().item() > 0.01  # N m: the fingers weigh something
    q_req = q.clone().requires_grad_(True)
    (grad,) = torch.autograd.grad(hand.potential_energy(q_req, g).sum(), q_req)
    assert torch.allclose(G, grad, atol=1e-12)


def test_mass_matrix_diagonal_matches_kinetic_energy(synthetic: AllegroHand):
    """M_ii equals 2 T / qd_i^2 from the link velocities (finite differences of the frames)."""
    q = (torch.rand(16, generator=torch.Generator().manual_seed(3), dtype=torch.float64) - 0.5) * 2
    m_diag = synthetic.mass_matrix_diagonal(q)[0]
    c = synthetic.chain_urdf
    eps = 1e-6
    for i in (0, 1, 2, 3, 13):
        e = torch.zeros(16, dtype=torch.float64)
        e[i] = eps
        rp, op = joint_frames((q + e).reshape(1, 4, 4), c)
        rm, om = joint_frames((q - e).reshape(1, 4, 4), c)
        f = i // 4
        t2 = 0.0
        for k in range(4):
            Rp, Rm = rp[0, f, k], rm[0, f, k]
            v = ((Rp @ c.com[f, k] + op[0, f, k]) - (Rm @ c.com[f, k] + om[0, f, k]))[:, 0] / (2 * eps)
            W = (Rp - Rm) / (2 * eps) @ ((Rp + Rm) / 2).T  # skew(omega)
            w = torch.stack([W[2, 1], W[0, 2], W[1, 0]])
            Rc = (Rp + Rm) / 2
            t2 += float(c.mass[f, k] * v @ v + w @ (Rc @ c.inertia[f, k] @ Rc.T) @ w)
        assert m_diag[i].item() == pytest.approx(t2, rel=1e-5)
        assert mass_matrix_diagonal((q).reshape(1, 4, 4), c).reshape(16)[i].item() == pytest.approx(m_diag[i].item())
