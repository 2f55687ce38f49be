import math

import numpy as np
import pytest
import torch

from anfis_torch.membership import GaussMF, GBellMF, TrapMF, TriMF, grid_width, make_membership


def _np_grades(kind, params, x):
    """Direct formulas of MATLAB's gbellmf/gaussmf/trimf/trapmf for scalar parameters."""
    if kind == "gbell":
        a, b, c = params
        return 1.0 / (1.0 + np.abs((x - c) / a) ** (2 * b))
    if kind == "gauss":
        s, c = params
        return np.exp(-((x - c) ** 2) / (2 * s * s))
    if kind == "tri":
        a, b, c = params
        return np.maximum(np.minimum((x - a) / (b - a), (c - x) / (c - b)), 0)
    a, b, c, d = params
    return np.maximum(np.minimum(np.minimum((x - a) / (b - a), 1.0), (d - x) / (d - c)), 0)


@pytest.mark.parametrize("kind", ["gbell", "gauss", "tri", "trap"])
def test_grades_match_formula(kind):
    S, D, M, B = 2, 3, 4, 50
    mf = make_membership(kind, S, D, M, dtype=torch.float64)
    lo = torch.rand(S, D, dtype=torch.float64) - 1
    hi = lo + 0.5 + torch.rand(S, D, dtype=torch.float64)
    mf.init_grid_(lo, hi)
    xt = lo.unsqueeze(-1) - 0.3 + (hi - lo + 0.6).unsqueeze(-1) * torch.rand(S, D, B, dtype=torch.float64)
    mu = mf(xt)
    assert mu.shape == (S, D, M, B)
    stacked = mf.stacked().numpy()
    for s in range(S):
        for d in range(D):
            for m in range(M):
                want = _np_grades(kind, stacked[s, d, m], xt[s, d].numpy())
                np.testing.assert_allclose(mu[s, d, m].detach().numpy(), want, rtol=1e-12, atol=1e-15)


def test_genfis_grid_values_match_matlab():
    # Jang's Example 2: inputs on [1, 6], 2 MFs -> a = 2.5, b = 2, c = 1 and 6
    mf = GBellMF(1, 3, 2, dtype=torch.float64)
    mf.init_grid_(torch.ones(1, 3, dtype=torch.float64), torch.full((1, 3), 6.0, dtype=torch.float64))
    assert torch.allclose(mf.a, torch.full_like(mf.a, 2.5))
    assert torch.allclose(mf.b, torch.full_like(mf.b, 2.0))
    assert mf.c[0, 0].tolist() == [1.0, 6.0]
    # Example 1: [-10, 10], 4 MFs -> a = 3.3333, c = -10, -3.33, 3.33, 10
    mf4 = GBellMF(1, 1, 4, dtype=torch.float64)
    mf4.init_grid_(torch.full((1, 1), -10.0, dtype=torch.float64), torch.full((1, 1), 10.0, dtype=torch.float64))
    assert mf4.a[0, 0, 0].item() == pytest.approx(10 / 3)
    np.testing.assert_allclose(mf4.c[0, 0].detach().numpy(), [-10, -10 / 3, 10 / 3, 10])
    g = GaussMF(1, 1, 4, dtype=torch.float64)
    g.init_grid_(torch.full((1, 1), -10.0, dtype=torch.float64), torch.full((1, 1), 10.0, dtype=torch.float64))
    assert g.sigma[0, 0, 0].item() == pytest.approx((10 / 3) / math.sqrt(2 * math.log(2)))
    t = TrapMF(1, 1, 2, dtype=torch.float64)
    t.init_grid_(torch.zeros(1, 1, dtype=torch.float64), torch.ones(1, 1, dtype=torch.float64))
    np.testing.assert_allclose(t.stacked()[0, 0, 0].numpy(), [-0.7, -0.3, 0.3, 0.7])


def test_grid_width_single_mf():
    c, w = grid_width(torch.zeros(1, 1), torch.full((1, 1), 4.0), 1)
    assert c.item() == 2.0 and w.item() == 4.0


def test_project_keeps_parameters_valid():
    mf = GBellMF(2, 2, 2, dtype=torch.float64)
    with torch.no_grad():
        mf.a.fill_(-1.0)
        mf.b.fill_(-3.0)
    mf.project_()
    assert (mf.a > 0).all() and (mf.b > 0).all()
    tri = TriMF(1, 1, 2, dtype=torch.float64)
    tri.load_stacked_(torch.tensor([[[[3.0, 1.0, 2.0], [0.0, -1.0, 1.0]]]], dtype=torch.float64))
    st = tri.stacked()
    assert (st[..., 1:] >= st[..., :-1]).all()


def test_gbell_gradient_finite_on_centre():
    # A training point exactly on a centre (genfis puts centres on the data min/max)
    mf = GBellMF(1, 1, 2, dtype=torch.float64)
    mf.init_grid_(torch.zeros(1, 1, dtype=torch.float64), torch.ones(1, 1, dtype=torch.float64))
    with torch.no_grad():
        mf.b.fill_(0.4)  # b < 0.5: the naive |t|^(2b) derivative is infinite at t = 0
    xt = torch.tensor([[[0.0, 1.0, 0.5]]], dtype=torch.float64)
    mf(xt).sum().backward()
    for p in mf.premise_parameters():
        assert torch.isfinite(p.grad).all()


def test_zero_width_triangle_is_a_step():
    tri = TriMF(1, 1, 1, dtype=torch.float64)
    tri.load_stacked_(torch.tensor([[[[0.0, 0.0, 1.0]]]], dtype=torch.float64))
    mu = tri(torch.tensor([[[-0.1, 0.0, 0.5, 1.0]]], dtype=torch.float64))
    assert mu[0, 0, 0].tolist() == [0.0, 1.0, 0.5, 0.0]


def test_unknown_mf_name():
    with pytest.raises(ValueError, match="expected mf to be one of"):
        make_membership("sigmoid", 1, 1, 2)
