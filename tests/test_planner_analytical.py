"""Analytical planner, rigid contact model: rigid rotation, feasibility checks, stop reasons, batched
rollouts (the rolling model, the default, is tested in test_rolling.py)."""

from __future__ import annotations

import math

import pytest
import torch

from anfis_torch.data import DEFAULT_OBJECTS, sample_grasps
from anfis_torch.geometry import axis_rotation, grasp_area, tip_distances
from anfis_torch.hand import AllegroHand
from anfis_torch.planning import AnalyticalPlanner, AnalyticalSettings, StopReason


@pytest.fixture(scope="module")
def hand() -> AllegroHand:
    return AllegroHand()


@pytest.fixture(scope="module")
def planner(hand: AllegroHand) -> AnalyticalPlanner:
    return AnalyticalPlanner(hand, AnalyticalSettings(contact="rigid"))


@pytest.fixture(scope="module")
def grasps(hand: AllegroHand, planner: AnalyticalPlanner):
    """Two feasible grasps of every object: (8, F, 3) tips, (8, F, J) joints."""
    ps, qs = [], []
    for i, spec in enumerate(DEFAULT_OBJECTS):
        g = sample_grasps(hand, planner, spec, 2, torch.Generator().manual_seed(100 + i))
        assert bool(g.found.all())
        ps.append(g.p)
        qs.append(g.q)
    return torch.cat(ps), torch.cat(qs)


@pytest.fixture(scope="module")
def rollouts(planner: AnalyticalPlanner, grasps):
    p0, q0 = grasps
    b = p0.shape[0]
    axis = torch.arange(3).repeat_interleave(2 * b)  # every grasp about X, Y, Z, both senses
    sense = torch.tensor([1, -1]).repeat_interleave(b).repeat(3)
    return planner.rollout(p0.repeat(6, 1, 1), q0.repeat(6, 1, 1), axis, sense)


def test_every_accepted_step_is_rigid_and_inside_the_limits(hand: AllegroHand, rollouts):
    r = rollouts
    assert int(r.n_steps.sum()) > 100
    d0 = tip_distances(r.p[:, 0])  # (B, 3)
    for b in range(r.p.shape[0]):
        n = int(r.n_steps[b])
        p = r.p[b, : n + 1]  # (n + 1, F, 3) accepted states
        q = r.q[b, : n + 1]
        assert (tip_distances(p) - d0[b]).abs().max().item() <= 1e-4
        assert bool((q >= hand.lower_f).all()) and bool((q <= hand.upper_f).all())
        margin = hand.limit_margin_f(q[1:]) if n else torch.ones(1)
        assert bool((margin >= AnalyticalSettings().joint_margin).all())


def test_accepted_steps_follow_the_rotation_about_the_centroid(rollouts):
    r = rollouts
    step = math.radians(0.5)
    for b in range(0, r.p.shape[0], 5):
        for k in range(int(r.n_steps[b])):
            p = r.p[b, k][None]
            rot = axis_rotation(r.axis[b : b + 1], r.sense[b : b + 1].double() * step)[0]
            g = p.mean(1, keepdim=True)
            expected = g + (p - g) @ rot.T
            assert (r.p[b, k + 1] - expected[0]).norm(dim=-1).max().item() <= 1e-4


def test_every_run_has_a_stop_reason_and_respects_theta_max(rollouts):
    r = rollouts
    assert bool((r.reason != StopReason.ACCEPTED).all())
    max_steps = torch.tensor([70, 36, 120])[r.axis]
    assert bool((r.n_steps <= max_steps).all())
    assert bool(((r.reason == StopReason.MAX_ANGLE) == (r.n_steps == max_steps)).all())


def test_thumb_pivot_keeps_the_thumb_fixed(hand: AllegroHand, grasps):
    planner = AnalyticalPlanner(hand, AnalyticalSettings(pivot="thumb", contact="rigid"))
    p0, q0 = grasps
    res = planner.step(p0, q0, 2, 1)
    assert bool(res.ok.any())
    assert (res.p_next[res.ok, 1] - p0[res.ok, 1]).norm(dim=-1).max().item() <= 1e-6


def test_step_is_batched_like_a_loop_and_deterministic(planner: AnalyticalPlanner, grasps):
    p0, q0 = grasps
    axis = torch.tensor([0, 1, 2, 0, 1, 2, 0, 1])
    sense = torch.tensor([1, -1, 1, -1, 1, -1, 1, -1])
    batch = planner.step(p0, q0, axis, sense)
    for b in range(p0.shape[0]):
        one = planner.step(p0[b : b + 1], q0[b : b + 1], int(axis[b]), int(sense[b]))
        assert torch.allclose(one.q_next[0], batch.q_next[b], atol=1e-9)
        assert int(one.reason[0]) == int(batch.reason[b])
    again = planner.step(p0, q0, axis, sense)
    assert torch.equal(again.q_next, batch.q_next)


def test_max_angle_stop(hand: AllegroHand, grasps):
    planner = AnalyticalPlanner(hand, AnalyticalSettings(max_angle_deg=(2.0, 2.0, 2.0), contact="rigid"))
    p0, q0 = grasps
    r = planner.rollout(p0[:1], q0[:1], 2, -1)
    assert int(r.n_steps[0]) == 4 and int(r.reason[0]) == StopReason.MAX_ANGLE
    assert r.p.shape == (1, 5, 3, 3)


def test_rollout_cut_ends_runs_early_and_repeats_their_last_state(hand: AllegroHand, grasps):
    """``Rollout.cut`` (the data set's physics stop): a run ends where the cut comes before its own stop,
    with the cut's reason and its rows past the new end repeating the last kept state, as past a stop;
    a cut at or past a run's own stop leaves it as it was."""
    planner = AnalyticalPlanner(hand, AnalyticalSettings(max_angle_deg=(3.0, 3.0, 3.0), contact="rigid"))
    p0, q0 = grasps
    r = planner.rollout(p0[:3], q0[:3], 0, 1)
    assert r.n_steps.tolist() == [6, 6, 6]
    c = r.cut(torch.tensor([2, 6, 9]), StopReason.PHYSICS)
    assert c.n_steps.tolist() == [2, 6, 6]
    assert c.reason.tolist() == [int(StopReason.PHYSICS), int(r.reason[1]), int(r.reason[2])]
    for b, k in enumerate((2, 6, 6)):
        for t in range(r.p.shape[1]):
            assert torch.equal(c.p[b, t], r.p[b, min(t, k)]) and torch.equal(c.q[b, t], r.q[b, min(t, k)])
    assert torch.equal(c.p[1:], r.p[1:]) and c.p.shape == r.p.shape and c.normal is None


def test_checks_report_the_first_failure(hand: AllegroHand, planner: AnalyticalPlanner, grasps):
    p0, q0 = grasps
    p, q = p0[:1], q0[:1]
    area = grasp_area(p)
    ok = torch.zeros(1, 3, dtype=torch.float64)
    assert int(planner.check(p, q, ok, area)[0]) == StopReason.ACCEPTED
    assert int(planner.check(p, q, ok + 2e-4, area)[0]) == StopReason.IK_RESIDUAL
    q_lim = q.clone()
    q_lim[0, 0, 1] = hand.upper_f[0, 1] - 0.01
    assert int(planner.check(p, q_lim, ok, area)[0]) == StopReason.JOINT_LIMIT
    assert int(planner.check(p, q_lim, ok + 2e-4, area)[0]) == StopReason.IK_RESIDUAL  # priority
    assert int(planner.check(p, q, ok, area * 4)[0]) == StopReason.DEGENERATE
    p_close = p.clone()
    p_close[0, 2] = p[0, 0] + torch.tensor([0.0, -0.02, 0.0], dtype=torch.float64)
    assert StopReason(int(planner.check(p_close, q, ok, grasp_area(p_close))[0])) in (
        StopReason.FRICTION, StopReason.COLLISION,
    )  # fmt: skip
    strict = AnalyticalPlanner(hand, AnalyticalSettings(friction_mu=0.01, contact="rigid"))
    assert int(strict.check(p, q, ok, area)[0]) == StopReason.FRICTION
    p_palm = p.clone()
    p_palm[0, 1] = torch.tensor([0.0, 0.0, -0.05], dtype=torch.float64)
    loose = AnalyticalPlanner(hand, AnalyticalSettings(friction_mu=math.inf, min_area_ratio=0.0, contact="rigid"))
    assert int(loose.check(p_palm, q, ok, area)[0]) == StopReason.PALM


def test_input_errors(planner: AnalyticalPlanner, grasps):
    p0, q0 = grasps
    with pytest.raises(ValueError, match="expected axis in"):
        planner.step(p0, q0, 3, 1)
    with pytest.raises(ValueError, match="expected sense"):
        planner.step(p0, q0, 0, 0)
    with pytest.raises(ValueError, match=r"expected q of shape \(8, 3, 4\)"):
        planner.step(p0, q0[:2], 0, 1)
    with pytest.raises(ValueError, match="expected pivot"):
        AnalyticalSettings(pivot="palm")
