"""Jittered IK samples from the hand alone (anfis_torch/data/ik_workspace.py)."""

import numpy as np
import pytest
import torch

from anfis_torch.data.ik_workspace import jittered_ik_samples
from anfis_torch.hand import AllegroHand


@pytest.fixture(scope="module")
def hand():
    return AllegroHand(dtype=torch.float64)


def _samples(hand, n, seed=0):
    g = torch.Generator().manual_seed(seed)
    lo, hi = hand.lower_f, hand.upper_f
    q = lo + (hi - lo) * (0.3 + 0.4 * torch.rand(n, 3, 4, generator=g, dtype=torch.float64))  # inside the limits
    return hand.fingertips_f(q).numpy(), q.numpy()


def test_jittered_samples_are_reached_fingertips_and_their_joints(hand):
    p, q = _samples(hand, 40)
    pj, qj = jittered_ik_samples(hand, p, q, copies=3, jitter_m=0.004, seed=1)
    assert 0.5 * 3 * len(p) < len(pj) <= 3 * len(p)
    np.testing.assert_allclose(hand.fingertips_f(torch.as_tensor(qj)).numpy(), pj, atol=1e-12)  # FK(q) = p
    lo, hi = hand.lower_f.numpy(), hand.upper_f.numpy()
    assert ((qj > lo) & (qj < hi)).all()
    # the jitter moved them: a few mm from the source fingertips, not zero, not far
    src = np.repeat(p, 3, 0)
    d = np.linalg.norm(pj[:, None] - src[None], axis=-1).min(1).mean(0) * 1000  # nearest source, per finger, mm
    assert (d > 1.0).all() and (d < 12.0).all(), d
    # same seed, same samples; another seed, others
    pj2, _ = jittered_ik_samples(hand, p, q, copies=3, jitter_m=0.004, seed=1)
    pj3, _ = jittered_ik_samples(hand, p, q, copies=3, jitter_m=0.004, seed=2)
    np.testing.assert_array_equal(pj, pj2)
    assert pj3.shape != pj.shape or not np.allclose(pj3, pj)


def test_the_posture_is_the_ik_posture_of_the_data(hand):
    """Without jitter the samples are the sources themselves: the IK, warm-started at a sample's joints,
    keeps the posture the data carry (the IK's own), not another solution of the redundant finger."""
    res = hand.ik(torch.as_tensor(_samples(hand, 10)[0]))  # data made as the generator makes it: by this IK
    p, q = res.p.numpy(), res.q.numpy()
    pj, qj = jittered_ik_samples(hand, p, q, copies=1, jitter_m=0.0, seed=0)
    assert len(pj) == len(p)
    np.testing.assert_allclose(qj, q, atol=1e-4)


def test_rows_that_reach_a_limit_or_miss_are_dropped(hand):
    p, q = _samples(hand, 8)
    far = p + np.array([0.0, 0.0, 0.5])  # half a metre out: no finger reaches it
    pj, _ = jittered_ik_samples(hand, far, q, copies=2, jitter_m=0.001, seed=0)
    assert len(pj) == 0


def test_bad_arguments_are_refused(hand):
    p, q = _samples(hand, 2)
    with pytest.raises(ValueError, match="expected p"):
        jittered_ik_samples(hand, p[:, :2], q, 1, 0.001, 0)
    with pytest.raises(ValueError, match="copies >= 0"):
        jittered_ik_samples(hand, p, q, -1, 0.001, 0)
    assert jittered_ik_samples(hand, p, q, 0, 0.001, 0)[0].shape == (0, 3, 3)
