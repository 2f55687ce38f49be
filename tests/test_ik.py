"""Batched DLS IK: convergence on random reachable targets, limits, warm start, redundancy resolution."""

from __future__ import annotations

import pytest
import torch

from anfis_torch.hand import AllegroHand, IKSettings, solve_ik


@pytest.fixture(scope="module")
def hand() -> AllegroHand:
    return AllegroHand()


def _random_qf(hand: AllegroHand, n: int, seed: int) -> torch.Tensor:
    g = torch.Generator().manual_seed(seed)
    u = torch.rand(n, 3, 4, generator=g, dtype=torch.float64)
    return hand.lower_f + (hand.upper_f - hand.lower_f) * u


@pytest.fixture(scope="module")
def cold(hand: AllegroHand):
    q_true = _random_qf(hand, 1000, seed=0)
    target = hand.fingertips_f(q_true)  # (1000, F, 3) reachable inside the limits
    return q_true, target, hand.ik(target)  # cold start from the rest posture


def test_cold_ik_converges_on_1000_random_reachable_targets(cold):
    _, _, res = cold
    rate = res.converged.double().mean(0)  # (F,)
    assert bool((rate >= 0.99).all()), f"expected >= 99 % converged per finger, got {rate.tolist()}"
    assert bool((res.residual[res.converged] <= 1e-4).all())


def test_ik_never_leaves_the_limits(hand: AllegroHand, cold):
    _, _, res = cold
    assert bool((res.q >= hand.lower_f).all()) and bool((res.q <= hand.upper_f).all())


def test_ik_result_is_consistent(hand: AllegroHand, cold):
    _, target, res = cold
    assert res.q.shape == (1000, 3, 4) and res.residual.shape == (1000, 3) and res.converged.dtype == torch.bool
    assert torch.allclose(hand.fingertips_f(res.q), res.p, atol=1e-14)
    assert torch.allclose((target - res.p).norm(dim=-1), res.residual)
    assert 0 < res.iterations <= IKSettings().max_iters


def test_unreachable_target_reports_residual(hand: AllegroHand):
    target = torch.tensor([[[0.30, 0.0, 0.0], [0.1, 0.03, -0.02], [0.1, 0.0, 0.06]]], dtype=torch.float64)
    res = hand.ik(target)
    assert not bool(res.converged[0, 0])
    assert res.residual[0, 0].item() > 0.1
    assert bool((res.q >= hand.lower_f).all()) and bool((res.q <= hand.upper_f).all())


def test_redundancy_resolved_independently_of_the_warm_start(hand: AllegroHand):
    # starting at the true joints or at the rest posture lands on the same joints (same basin)
    q_true = _random_qf(hand, 200, seed=7)
    target = hand.fingertips_f(q_true)
    a = hand.ik(target)
    b = hand.ik(target, q0=q_true)
    inside = (a.q - hand.lower_f).amin(-1).gt(0.05) & (hand.upper_f - a.q).amin(-1).gt(0.05)  # (B, F)
    same = ((a.q - b.q).abs().amax(-1) < 1e-4) | ~inside
    assert same.double().mean().item() >= 0.97
    # a warm start near the solution (a 0.5 deg step) reproduces the cold solution closely
    c = hand.ik(target + 1e-4, q0=a.q)
    d = hand.ik(target + 1e-4)
    close = (c.q - d.q).abs().amax(-1) < 1e-4
    assert close.double().mean().item() >= 0.99


def test_ik_joints_minimise_distance_to_rest_posture(hand: AllegroHand):
    # at the solution the rest-posture error has no component along the self-motion (null space)
    target = hand.fingertips_f(hand.q_rest_f[None] + 0.1)
    res = hand.ik(target, settings=IKSettings(step_tol=1e-9, max_iters=300))
    jac = hand.jacobian_f(res.q)[0]  # (F, 3, J)
    for f in range(3):
        null = torch.linalg.svd(jac[f]).Vh[-1]  # (J,) self-motion direction
        grad = res.q[0, f] - hand.q_rest_f[f]
        assert abs(float(null @ grad)) < 1e-6


def test_float32_ik(hand: AllegroHand):
    h32 = AllegroHand(dtype=torch.float32)
    target = hand.fingertips_f(_random_qf(hand, 50, seed=3)).float()
    res = h32.ik(target, settings=IKSettings(step_tol=1e-4))
    assert res.q.dtype == torch.float32
    assert res.converged.double().mean().item() >= 0.95


def test_solve_ik_shape_errors(hand: AllegroHand):
    with pytest.raises(ValueError, match=r"expected target of shape \(B, 3, 3\), got \(2, 3\)"):
        solve_ik(hand.chain, torch.zeros(2, 3), hand.q_rest_f, hand.q_rest_f, hand.lower_f, hand.upper_f)
