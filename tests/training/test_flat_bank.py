"""FlatBank, the planner's inference form of a bank, against the bank itself (and a naive loop)."""

from __future__ import annotations

import pytest
import torch

from anfis_torch import ANFIS
from anfis_torch.planning.flat_bank import FlatBank


def _bank(s, mf="gbell", order=1, n_mfs=2, seed=0, dtype=torch.float64, **kw):
    g = torch.Generator().manual_seed(seed)
    b = ANFIS(s, 3, n_mfs, mf=mf, order=order, dtype=dtype, **kw)
    x = torch.rand(80, s, 3, generator=g, dtype=dtype) * 0.1
    if b.is_scatter:
        b.init_from_data(x, torch.rand(80, s, generator=g, dtype=dtype))
    else:
        b.init_from_data(x)
    with torch.no_grad():
        b.consequent.theta.copy_(torch.randn(b.consequent.theta.shape, generator=g, dtype=dtype))
        if mf == "gbell":  # slopes apart from their start, so that b matters
            b.membership.b.mul_(torch.rand(b.membership.b.shape, generator=g, dtype=dtype) + 0.5)
    return b


def _columns(s, c, seed=1):
    g = torch.Generator().manual_seed(seed)
    return torch.randint(0, c, (s, 3), generator=g)


@pytest.mark.parametrize("mf,order,n_mfs", [("gbell", 1, 2), ("gbell", 0, 3), ("gauss", 1, 2)])
def test_equals_the_bank_on_gathered_columns(mf, order, n_mfs):
    bank, cols = _bank(7, mf, order, n_mfs), _columns(7, 11)
    flat = FlatBank(bank, cols, 11)
    assert flat.folded
    x = torch.rand(40, 11, dtype=torch.float64) * 0.14 - 0.02  # some beyond the data's range
    with torch.no_grad():
        want = bank(x[:, cols])  # (B, S, D): system s reads columns cols[s]
        got = flat(x)
        torch.testing.assert_close(got, want, atol=1e-12, rtol=0)
        torch.testing.assert_close(torch.jit.script(flat)(x), got, atol=0, rtol=0)
        # far from every MF the strengths underflow together: the softmax keeps them finite
        far = torch.full((2, 11), 1e6, dtype=torch.float64)
        assert torch.isfinite(flat(far)).all()
        torch.testing.assert_close(flat(far), bank(far[:, cols]), atol=1e-9, rtol=1e-12)


def test_projection_and_passthrough_fold_into_the_product():
    """``row @ projection`` is what the systems read; ``row @ passthrough`` is added to their outputs."""
    bank, cols = _bank(5, seed=3), _columns(5, 6, seed=4)
    g = torch.Generator().manual_seed(5)
    proj = torch.randn(4, 6, generator=g, dtype=torch.float64) * 0.5
    through = torch.randn(4, 5, generator=g, dtype=torch.float64)
    flat = FlatBank(bank, cols, 6, projection=proj, passthrough=through)
    rows = torch.rand(30, 4, generator=g, dtype=torch.float64) * 0.1
    with torch.no_grad():
        got = flat(rows)
        for i in range(len(rows)):  # naive: one row at a time
            feats = rows[i] @ proj
            want = bank(feats[cols].unsqueeze(0))[0] + rows[i] @ through
            torch.testing.assert_close(got[i], want, atol=1e-12, rtol=0)


def test_other_structures_take_the_bank_itself():
    """A scatter rule base has no folded form: the columns are gathered and the bank is called."""
    bank = _bank(4, partition="subclust", n_mfs=None, n_rules=3)
    cols = _columns(4, 5, seed=6)
    proj = torch.eye(5, dtype=torch.float64)[:, [4, 3, 2, 1, 0]]
    through = torch.ones(5, 4, dtype=torch.float64)
    flat = FlatBank(bank, cols, 5, projection=proj, passthrough=through)
    assert not flat.folded
    x = torch.rand(9, 5, dtype=torch.float64) * 0.1
    with torch.no_grad():
        want = bank((x @ proj)[:, cols]) + x.sum(1, keepdim=True)
        torch.testing.assert_close(flat(x), want, atol=1e-12, rtol=0)
        torch.testing.assert_close(torch.jit.script(flat)(x), want, atol=1e-12, rtol=0)


def test_float32_within_float32_rounding():
    bank, cols = _bank(6, dtype=torch.float32, seed=8), _columns(6, 9)
    x = torch.rand(20, 9) * 0.1
    with torch.no_grad():
        torch.testing.assert_close(FlatBank(bank, cols, 9)(x), bank(x[:, cols]), atol=2e-5, rtol=1e-5)


def test_bad_input_is_refused_with_what_was_expected():
    bank = _bank(3)
    with pytest.raises(ValueError, match=r"expected columns of shape \(S, D\) = \(3, 3\), got \(3, 2\)"):
        FlatBank(bank, torch.zeros(3, 2, dtype=torch.long), 4)
    with pytest.raises(ValueError, match=r"expected feature columns in \[0, 4\), got 0 .. 4"):
        FlatBank(bank, torch.tensor([[0, 1, 4]] * 3), 4)
    with pytest.raises(ValueError, match=r"expected a projection of shape \(C_in, 4\)"):
        FlatBank(bank, torch.zeros(3, 3, dtype=torch.long), 4, projection=torch.eye(3, dtype=torch.float64))
    with pytest.raises(ValueError, match=r"expected a passthrough of shape \(C_in, S\) = \(4, 3\)"):
        FlatBank(bank, torch.zeros(3, 3, dtype=torch.long), 4, passthrough=torch.zeros(4, 2))
    flat = FlatBank(bank, torch.zeros(3, 3, dtype=torch.long), 4)
    with pytest.raises(ValueError, match=r"expected features of shape \(B, 4\), got \[2, 5\]"):
        flat(torch.zeros(2, 5, dtype=torch.float64))
