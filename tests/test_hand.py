"""Hand model: URDF, FK against the reference values, FK / Jacobians against pytorch-kinematics."""

from __future__ import annotations

import json
import math
import xml.etree.ElementTree as ET
from pathlib import Path

import numpy as np
import pytest
import torch

from anfis_torch.robot import (
    ALL_FINGERS,
    FINGER_JOINTS,
    FINGERS,
    HOME_POSE,
    N_JOINTS,
    URDF_PATH,
    AllegroHand,
    fk_jacobian_tensor,
    fk_tensor,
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
    # KINEMATICS.md section 3, in URDF order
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
        tips = hand.fingertips_all(q16)[0]  # (4, 3) f1, f2, f3, ring
        got = tips[ALL_FINGERS.index(f)].numpy()
        np.testing.assert_allclose(got, case["tip"], atol=1e-6, err_msg=f"{case['pose']} {case['finger']}")
        if f != "ring":
            np.testing.assert_allclose(hand.fingertips_numpy(q16.numpy())[FINGERS.index(f)], case["tip"], atol=1e-6)


def test_home_pose_is_the_driver_pose(hand: AllegroHand):
    np.testing.assert_allclose(np.degrees(hand.home.numpy())[12:], [60, 25, 15, 45])
    assert len(HOME_POSE) == N_JOINTS


@pytest.mark.parametrize("dtype", [torch.float64, torch.float32])
def test_fk_and_jacobian_match_pytorch_kinematics(hand: AllegroHand, dtype):
    q16 = _random_q16(hand, 64, seed=1)
    ref = hand.fingertips_pk(q16)  # (B, F, 3)
    ref_jac = hand.jacobian_pk(hand.split(q16))  # (B, F, 3, J)
    if dtype == torch.float64:
        got, jac = hand.fingertips(q16), hand.jacobian_f(hand.split(q16))
        tol = 1e-9
    else:
        h32 = AllegroHand(dtype=torch.float32)
        got, jac = h32.fingertips(q16).double(), h32.jacobian_f(h32.split(q16)).double()
        tol = 2e-6
    assert (got - ref).abs().max().item() < tol
    assert (jac - ref_jac).abs().max().item() < tol


def test_jacobian_matches_finite_differences(hand: AllegroHand):
    qf = hand.split(_random_q16(hand, 8, seed=2))
    jac = hand.jacobian_f(qf)
    eps = 1e-6
    for j in range(4):
        dq = torch.zeros_like(qf)
        dq[..., j] = eps
        fd = (hand.fingertips_f(qf + dq) - hand.fingertips_f(qf - dq)) / (2 * eps)  # (B, F, 3)
        assert (fd - jac[..., j]).abs().max().item() < 1e-8


def test_batched_equals_loop_and_numpy(hand: AllegroHand):
    q16 = _random_q16(hand, 16, seed=3)
    batched = hand.fingertips(q16)
    for b in range(16):
        assert torch.allclose(hand.fingertips(q16[b]), batched[b : b + 1], atol=1e-15)
    np.testing.assert_allclose(hand.fingertips_numpy(q16.numpy()), batched.numpy(), atol=1e-15)
    assert hand.fingertips_numpy(q16[0].numpy()).shape == (3, 3)


def test_tensor_functions_script(hand: AllegroHand):
    qf = hand.split(_random_q16(hand, 4, seed=4))
    s_fk = torch.jit.script(fk_tensor)
    s_jac = torch.jit.script(fk_jacobian_tensor)
    assert torch.equal(s_fk(qf, *hand.params.astuple()), fk_tensor(qf, *hand.params.astuple()))
    assert torch.allclose(s_jac(qf, *hand.params.astuple())[1], hand.jacobian_f(qf))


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
    with pytest.raises(FileNotFoundError, match="expected the Allegro URDF"):
        AllegroHand(urdf_path="/nonexistent/hand.urdf")


def test_limit_margin(hand: AllegroHand):
    qf = hand.q_rest_f[None].clone()
    assert torch.allclose(hand.limit_margin_f(qf), (0.5 * (hand.upper_f - hand.lower_f)).amin(-1)[None])
    qf[0, 1, 2] = hand.upper_f[1, 2] + 0.1
    assert hand.limit_margin_f(qf)[0, 1].item() == pytest.approx(-0.1)
