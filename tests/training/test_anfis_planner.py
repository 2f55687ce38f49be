
import pytest
import torch

from anfis_torch import ANFIS
from anfis_torch.planning import PP_FRAMES, ANFISPlanner, pp_key, pp_origin


def _random_bank(s, seed):
    g = torch.Generator().manual_seed(seed)
    bank = ANFIS(s, 3, 2, dtype=torch.float64)
    bank.init_from_data(torch.rand(50, s, 3, generator=g, dtype=torch.float64) * 0.1)
    with torch.no_grad():
        bank.consequent.theta.copy_(torch.randn(bank.consequent.theta.shape, generator=g, dtype=torch.float64) * 0.01)
    return bank


@pytest.fixture
def parts():
    pp = [_random_bank(9, k) for k in range(6)]
    ik = _random_bank(12, 99)
    return pp, ik


@pytest.mark.parametrize("frame", PP_FRAMES)
@pytest.mark.parametrize("residual", [True, False])
def test_planner_equals_banks_evaluated_one_by_one(parts, frame, residual):
    pp, ik = parts
    planner = ANFISPlanner(pp, ik, residual, torch.zeros(3, 3), torch.full((3, 3), 0.1), pp_frame=frame,
                           backward="bank")  # every bank's own step (the inverse backward step: test_planner_step)
    p = torch.rand(7, 3, 3, dtype=torch.float64) * 0.1
    origin = pp_origin(p, frame)
    for axis in range(3):
        for sense in (-1, 1):
            nxt, q = planner(p, axis, sense)
            bank = pp[pp_key(axis, sense)]
            want = torch.zeros(7, 3, 3, dtype=torch.float64)
            for f in range(3):
                for c in range(3):
                    out = bank((p - origin)[:, f].unsqueeze(1).expand(-1, 9, -1))[:, 3 * f + c]
                    want[:, f, c] = out + (p[:, f, c] if residual else origin[:, 0, c])
            torch.testing.assert_close(nxt, want, atol=1e-12, rtol=0)
            q_want = torch.stack([ik(nxt[:, f])[:, 4 * f:4 * f + 4] for f in range(3)], 1)
            torch.testing.assert_close(q, q_want, atol=1e-12, rtol=0)


def test_scripted_and_frozen_equal_eager(parts, tmp_path):
    from anfis_torch.training.export import export_planner

    pp, ik = parts
    planner = ANFISPlanner(pp, ik, True, torch.zeros(3, 3), torch.ones(3, 3), pp_frame="centroid")
    frozen = export_planner(planner, tmp_path / "planner.pt")
    loaded = torch.jit.load(str(tmp_path / "planner.pt"))
    p = torch.rand(5, 3, 3, dtype=torch.float64) * 0.1
    for axis, sense in ((0, 1), (1, -1), (2, 1)):
        want = planner(p, axis, sense)
        for mod in (torch.jit.script(planner), frozen, loaded):
            got = mod(p, axis, sense)
            torch.testing.assert_close(got[0], want[0], atol=1e-15, rtol=0)
            torch.testing.assert_close(got[1], want[1], atol=1e-15, rtol=0)
    torch.testing.assert_close(loaded.input_upper, torch.ones(3, 3, dtype=torch.float64))


def test_planner_rejects_bad_inputs(parts):
    pp, ik = parts
    with pytest.raises(ValueError, match="expected 6 PP banks"):
        ANFISPlanner(pp[:5], ik, True, torch.zeros(3, 3), torch.ones(3, 3))
    with pytest.raises(ValueError, match="expected an IK bank of 12 systems"):
        ANFISPlanner(pp, pp[0], True, torch.zeros(3, 3), torch.ones(3, 3))
    with pytest.raises(ValueError, match="expected backward in"):
        ANFISPlanner(pp, ik, True, torch.zeros(3, 3), torch.ones(3, 3), backward="mirror")
    planner = ANFISPlanner(pp, ik, True, torch.zeros(3, 3), torch.ones(3, 3))
    with pytest.raises(ValueError, match=r"expected fingertips of shape \(B, 3, 3\)"):
        planner(torch.zeros(2, 3, 4, dtype=torch.float64), 0, 1)
    with pytest.raises(ValueError, match="expected axis in"):
        planner(torch.zeros(2, 3, 3, dtype=torch.float64), 0, 0)
