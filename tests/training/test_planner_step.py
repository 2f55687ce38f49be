"""The planner step the deploy loop calls (``plan``) gives what it gave before it was made fast.

``golden/planner_step/banks.pt`` holds the banks of a default training run
(``python train.py``, float64, PP in the centroid frame, residual PP) and
``cases.pt`` 64 fingertip sets (half inside the training range, half up to 30 %
beyond it, so that most reasons of the checks occur) with the outputs of every
bank's ``plan`` as the implementation before the speed-up (commit f711019:
separate IK and N calls, the unfused checks) wrote them.  The checks' kernels
are compared with a naive per-finger restatement on states that fail each check.
"""

from __future__ import annotations

from pathlib import Path

import pytest
import torch

from anfis_torch.fis import load_banks_checkpoint
from anfis_torch.hand import AllegroHand
from anfis_torch.planning import ANFISPlanner, AnalyticalSettings, Feasibility
from anfis_torch.training.datamodule import PP_BANKS

GOLDEN = Path(__file__).resolve().parents[1] / "golden" / "planner_step"


@pytest.fixture(scope="module")
def golden():
    banks, _ = load_banks_checkpoint(GOLDEN / "banks.pt")
    cases = torch.load(GOLDEN / "cases.pt", weights_only=True)
    planner = ANFISPlanner([banks[n] for n in PP_BANKS], banks["ik"], cases["pp_residual"], cases["input_lower"],
                           cases["input_upper"], pp_frame=cases["pp_frame"], normal_bank=banks["normal"],
                           feasibility=Feasibility(AllegroHand(dtype=torch.float64), AnalyticalSettings()),
                           backward="bank")  # the golden steps are the banks' own (both senses)
    return planner.eval(), cases


def _assert_step(got, want):
    for g, w, name in zip(got[:3], want[:3], ("fingertips", "joints", "normals")):
        torch.testing.assert_close(g, w, atol=1e-13, rtol=0, msg=lambda m: f"{name}: {m}")
    assert torch.equal(got[3], want[3]), f"reasons {got[3].tolist()} != {want[3].tolist()}"


def test_plan_equals_the_golden_step(golden, tmp_path):
    from anfis_torch.training.export import export_planner

    planner, cases = golden
    assert planner.ikn_stacked  # the IK and N banks of a default run stack into one call
    scripted = export_planner(planner, tmp_path / "planner.pt")
    x = cases["fingertips"]
    reasons = set()
    with torch.no_grad():
        for axis in range(3):
            for sense in (-1, 1):
                want = cases[f"{axis}{sense:+d}"]
                reasons |= set(want[3].tolist())
                _assert_step(planner.plan(x, axis, sense), want)
                _assert_step(scripted.plan(x, axis, sense), want)
                got = planner.plan_bank(x, torch.tensor(2 * axis + (sense > 0)))
                _assert_step(got, want)
                torch.testing.assert_close(got[4], planner.normals(x), atol=1e-13, rtol=0)
                # batch 1, as the deploy loop calls it
                for i in (0, 40, 63):
                    _assert_step(scripted.plan(x[i:i + 1], axis, sense), [w[i:i + 1] for w in want])
                # forward and normals alone agree with plan (forward to the last bit: the same bank call)
                nxt, q = scripted(x, axis, sense)
                step = scripted.plan(x, axis, sense)
                assert torch.equal(nxt, step[0]) and torch.equal(q, step[1])
                torch.testing.assert_close(scripted.normals(want[0]), want[2], atol=1e-13, rtol=0)
    assert {0, 2, 3, 6}.issubset(reasons)  # the golden cases exercise several checks


def test_inverse_backward_steps_undo_the_forward_steps(golden, tmp_path):
    """backward="inverse" (the default): a backward step is the fingertips the forward bank takes to the
    input (to rounding), so five 10 deg out-and-back cycles return to the start; forward steps are the
    bank's own; plan, plan_bank, forward and the TorchScript file agree."""
    from anfis_torch.training.evaluation import cycle_drift
    from anfis_torch.training.export import export_planner

    banks_planner, cases = golden
    planner = ANFISPlanner(list(_pp_banks()), banks_planner.ik, cases["pp_residual"], cases["input_lower"],
                           cases["input_upper"], pp_frame=cases["pp_frame"], normal_bank=banks_planner.normal,
                           feasibility=banks_planner.feasibility).eval()
    scripted = export_planner(planner, tmp_path / "planner.pt")
    x = cases["fingertips"]
    with torch.no_grad():
        for axis in range(3):
            back = planner.plan(x, axis, -1)
            fwd_of_back = planner(back[0], axis, 1)[0]
            torch.testing.assert_close(fwd_of_back, x, atol=2e-9, rtol=0)  # PP+(y) = x: measured 0.6 nm
            own = banks_planner(x, axis, -1)[0]
            assert (back[0] - own).abs().max() > 1e-7  # not the backward bank's step
            _assert_step(planner.plan(x, axis, 1), cases[f"{axis}+1"])  # forward: the bank's, unchanged
            for got in (scripted.plan(x, axis, -1), planner.plan_bank(x, torch.tensor(2 * axis))):
                for g, w in zip(got[:4], back):
                    torch.testing.assert_close(g, w, atol=1e-13, rtol=0)
            nxt, q = scripted(x, axis, -1)
            assert torch.equal(nxt, scripted.plan(x, axis, -1)[0]) and torch.equal(q, scripted.plan(x, axis, -1)[1])
            # five 10 deg out-and-back cycles (evaluation.cycle_drift, mm) against the same loop written out
            drift = cycle_drift(planner, x[:8], axis)
            p = x[:8]
            for _ in range(5):
                for sense in (1, -1):
                    for _ in range(20):
                        p = planner(p, axis, sense)[0]
            torch.testing.assert_close(drift, (p - x[:8]).norm(dim=-1).amax(-1) * 1000, atol=1e-12, rtol=0)
            assert drift.max() < 1e-5, drift  # under 10 nm
            # the two banks do not undo each other: the same cycles drift the grasp
            assert cycle_drift(banks_planner, x[:8], axis).max() > 0.1  # measured: about a millimetre


def _pp_banks():
    banks, _ = load_banks_checkpoint(GOLDEN / "banks.pt")
    return [banks[n] for n in PP_BANKS]


def test_unstackable_banks_are_called_one_by_one(golden):
    """A normal bank of another structure than the IK bank cannot share its call: same results."""
    from anfis_torch import ANFIS

    planner, _ = golden
    g = torch.Generator().manual_seed(3)
    other = ANFIS(9, 3, 3, dtype=torch.float64)  # 3 MFs per input: another structure
    other.init_from_data(torch.rand(50, 9, 3, generator=g, dtype=torch.float64) * 0.1 - 0.05)
    pp = planner.pp
    split = ANFISPlanner([_sub(pp, 9 * k, 9) for k in range(6)], planner.ik, True, planner.input_lower,
                         planner.input_upper, pp_frame="centroid", normal_bank=other, feasibility=planner.feasibility)
    assert not split.ikn_stacked
    x = golden[1]["fingertips"][:8]
    with torch.no_grad():
        nxt, q, n, r = split.plan(x, 2, 1)
        want_nxt, want_q = split(x, 2, 1)
        assert torch.equal(nxt, want_nxt) and torch.equal(q, want_q)
        torch.testing.assert_close(n, split.normals(nxt), atol=0, rtol=0)
        assert torch.equal(r, split.feasibility(nxt, q, n))
        torch.testing.assert_close(split.plan_bank(x, torch.tensor(5))[4], split.normals(x), atol=0, rtol=0)


def _sub(bank, start, n):
    """Systems ``start .. start + n`` of a grid bank as their own bank."""
    from anfis_torch import ANFIS

    out = ANFIS(n, bank.n_inputs, bank.config()["n_mfs"], mf=bank.mf_type, dtype=bank.consequent.theta.dtype)
    out.membership.load_stacked_(bank.membership.stacked()[start:start + n])
    with torch.no_grad():
        out.consequent.theta.copy_(bank.consequent.theta[start:start + n])
    return out


def _naive_friction_margin(p, inward, cos_cone, reg=0.05):
    """The force-closure friction margin as first written: per-finger projections, a solve, an eigh."""
    eye = torch.eye(3, dtype=p.dtype)
    out = []
    for b in range(p.shape[0]):
        a = reg * eye + sum(eye - torch.outer(n, n) for n in inward[b])
        g = p[b].mean(0)
        c = torch.linalg.solve(a, sum((eye - torch.outer(n, n)) @ x for n, x in zip(inward[b], p[b])) + reg * g)
        axis = torch.linalg.eigh(inward[b].T @ inward[b])[1][:, 2]
        fits = []
        for direction in ([c - x for x in p[b]], [torch.sign(n @ axis) * axis for n in inward[b]]):
            fits.append(min(float(d @ n / max(float(d.norm()), 1e-12)) - cos_cone for d, n in zip(direction, inward[b])))
        out.append(max(fits))
    return torch.tensor(out, dtype=p.dtype)


def _naive_check_state(p, q, pad, residual, area0, t, opt, inward, contact_err):
    """check_state as first written, one state and one check at a time (first failing check wins)."""
    from anfis_torch.geometry import grasp_area, tip_distances
    from anfis_torch.planning.analytical import StopReason as R

    fric = _naive_friction_margin(p, inward, opt.cos_cone)
    codes = []
    for b in range(p.shape[0]):
        margin = torch.minimum(q[b] - t.lower, t.upper - q[b]).amin(-1)
        palm_gap = ((p[b] - t.palm_c).abs() - t.palm_h).clamp_min(0.0).norm(dim=-1)
        failed = [(bool((residual[b] > opt.ik_tol).any()), R.IK_RESIDUAL),
                  (bool((margin < opt.joint_margin).any()), R.JOINT_LIMIT),
                  (bool(fric[b] < 0), R.FRICTION),
                  (area0 is not None and bool(grasp_area(p[b]) < opt.min_area_ratio * area0[b]), R.DEGENERATE),
                  (bool((tip_distances(p[b]) < opt.min_dist).any()), R.COLLISION),
                  (bool((palm_gap < opt.tip_radius).any()), R.PALM),
                  (bool(((inward[b] * pad[b]).sum(-1) < opt.cos_cap).any()), R.FINGERTIP_EDGE),
                  (contact_err is not None and bool((contact_err[b] > opt.contact_tol).any()), R.CONTACT)]
        codes.append(next((int(r) for bad, r in failed if bad), 0))
    return torch.tensor(codes)


def test_checks_equal_a_naive_restatement(golden):
    """The vectorised checks (one eigendecomposition, one comparison per kind) against the checks one
    by one, on states near the golden ones scattered so that every check fails somewhere."""
    from anfis_torch.geometry import grasp_area
    from anfis_torch.hand import fk_pose
    from anfis_torch.planning.analytical import PlannerTensors, check_state, friction_margin

    planner, cases = golden
    f = planner.feasibility
    g = torch.Generator().manual_seed(1)
    nxt, q, n, reason = cases["2+1"]
    ok = reason == 0  # feasible states; each copy below breaks one check, by a random amount
    kinds = 9
    k = kinds * int(ok.sum())
    p, q, inward = nxt[ok].repeat(kinds, 1, 1), q[ok].repeat(kinds, 1, 1), -n[ok].repeat(kinds, 1, 1)
    kind = torch.arange(k) % kinds
    u = torch.rand(k, generator=g, dtype=torch.float64)
    residual = 1e-4 * torch.rand(k, 3, generator=g, dtype=torch.float64)
    residual[kind == 1, 0] += 2e-3 * u[kind == 1]
    q[kind == 2, 1, 2] = f.upper[1, 2] - 0.05 * u[kind == 2]  # the margin is 0.02 rad
    sel = (kind == 3) | (kind == 7)
    inward[sel] = torch.nn.functional.normalize(inward[sel] + 1.5 * u[sel, None, None] * torch.randn(
        int(sel.sum()), 3, 3, generator=g, dtype=torch.float64), dim=-1)
    p[kind == 5, 1] = p[kind == 5, 0] + 0.03 * u[kind == 5, None]
    p[kind == 6, 2] = f.palm_c + 2.0 * (u[kind == 6, None] - 0.5) * f.palm_h
    area0 = grasp_area(p) * torch.where(kind == 4, 1.0 + 6.0 * u, 0.5)  # degenerate below 0.3 of it
    err = 1e-4 * torch.rand(k, 3, generator=g, dtype=torch.float64) * (kind == 8)[:, None]
    _, rot = fk_pose(q, f.chain())
    pad = (rot @ f.pad)[..., 0]
    t = PlannerTensors(f.q_rest, f.lower, f.upper, f.pad, f.palm_c, f.palm_h)
    opt = AnalyticalSettings().options()
    torch.testing.assert_close(friction_margin(p, inward, opt.cos_cone, True),
                               _naive_friction_margin(p, inward, opt.cos_cone), atol=1e-12, rtol=0)
    for a0, e in ((area0, err), (None, None)):
        got = check_state(p, q, rot, residual, a0, t, opt, inward, inward, e)
        assert torch.equal(got, _naive_check_state(p, q, pad, residual, a0, t, opt, inward, e))
        if a0 is not None:
            assert set(got.tolist()) == {0, 2, 3, 4, 5, 6, 7, 8, 9}, sorted(set(got.tolist()))
