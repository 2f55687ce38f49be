"""Contact spin: how far a fingertip turns about its contact normal relative to the object."""

from __future__ import annotations

import math

import pytest
import torch

from anfis_torch.hand import AllegroHand
from anfis_torch.training.evaluation import Run, contact_spin


def _run(joints: torch.Tensor, normals: torch.Tensor, n_steps: list[int]) -> Run:
    b, t1 = joints.shape[:2]
    z = torch.zeros(b, t1, 3, 3, dtype=torch.float64)
    return Run(z, joints, z, normals, torch.tensor(n_steps), torch.zeros(b, dtype=torch.int64))


@pytest.fixture(scope="module")
def hand() -> AllegroHand:
    return AllegroHand(dtype=torch.float64)


def test_still_fingers_spin_against_the_object_by_the_normals_share_of_the_step(hand):
    """Joints that do not move: the relative turn is the object's inverse step, whose twist about
    a normal at angle phi to the axis is 2 atan(tan(-step/2) cos phi) (written out here)."""
    step, axis, sense = 0.5, 2, -1
    q = torch.full((2, 4, 3, 4), 0.3, dtype=torch.float64)  # (B, T+1, F, J): still
    phis = torch.tensor([0.0, 60.0, 90.0], dtype=torch.float64)  # one per finger
    normals = torch.stack([torch.zeros(3), phis.deg2rad().sin(), phis.deg2rad().cos()], -1)  # Z is axis 2
    normals = normals[None, None].expand(2, 4, 3, 3).double()
    spin = contact_spin(hand, _run(q, normals, [3, 1]), axis, sense, step)  # (2, 3, 3)
    want = torch.rad2deg(2 * torch.atan(math.tan(math.radians(-sense * step) / 2) * phis.deg2rad().cos()))
    torch.testing.assert_close(spin[0], want.expand(3, 3), rtol=0, atol=1e-12)
    assert spin[1, 0].isfinite().all() and spin[1, 1:].isnan().all()  # past the second run's stop


def test_a_joint_turning_the_tip_about_the_normal_is_its_spin_with_sign(hand):
    """The index's abduction joint turned by delta (the other fingers still), the object still and
    the normal along that joint's axis (found by finite differences of FK): the index spins by
    +delta, the others by 0."""
    q0 = torch.tensor([0.1, 0.4, 0.5, 0.3], dtype=torch.float64).expand(3, 4)
    delta = 0.02  # rad
    q1 = q0.clone()
    q1[0, 0] += delta
    _, r0 = hand.tip_pose_f(q0[None])
    _, r1 = hand.tip_pose_f(q1[None])
    w = r1[0, 0] @ r0[0, 0].t()
    k = torch.stack([w[2, 1] - w[1, 2], w[0, 2] - w[2, 0], w[1, 0] - w[0, 1]])
    k = k / k.norm()  # the joint's axis, palm frame
    q = torch.stack([q0, q1])[None]  # (1, 2, F, J)
    spin = contact_spin(hand, _run(q, k.expand(1, 2, 3, 3), [1]), 2, 1, 0.0)
    torch.testing.assert_close(spin[0, 0], torch.tensor([math.degrees(delta), 0.0, 0.0], dtype=torch.float64),
                               rtol=0, atol=1e-9)
    spin = contact_spin(hand, _run(q, (-k).expand(1, 2, 3, 3), [1]), 2, 1, 0.0)  # the opposite normal
    assert float(spin[0, 0, 0]) == pytest.approx(-math.degrees(delta), abs=1e-9)
