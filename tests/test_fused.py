"""The training kernel (anfis_torch.fused) against autograd, the model's forward and the plain Gram sums."""

import pytest
import torch

from anfis_torch import ANFIS
from anfis_torch.fused import FusedEpoch, gram_index, pair_basis, regressor_basis, supports_fused
from anfis_torch.hybrid import HybridLearner, fit_hybrid, iterate_batches
from anfis_torch.lse import CholeskySolver, GramAccumulator
from anfis_torch.premise import AdamPremise
from anfis_torch.rules import GridRules


def _bank(S, D, M, mf="gbell", order=1, dtype=torch.float64, seed=0, n=300, offset=0.05, span=0.06):
    """A bank with perturbed premises and data far from the origin (like fingertips)."""
    g = torch.Generator().manual_seed(seed)
    x = torch.rand(n, S, D, generator=g, dtype=torch.float64) * span + offset
    y = torch.sin(x.sum(-1) * 40) + 0.1 * torch.randn(n, S, generator=g, dtype=torch.float64)
    model = ANFIS(S, D, M, mf=mf, order=order, dtype=dtype).init_from_data(x.to(dtype))
    with torch.no_grad():
        st = model.membership.stacked()
        model.membership.load_stacked_(st * (1 + 0.2 * torch.rand(st.shape, generator=g, dtype=torch.float64).to(dtype)))
    return model, x.to(dtype), y.to(dtype)


def _autograd_epoch(model, x, y):
    """Reference: the autograd fused epoch; (theta, SSE, grads)."""
    ref = HybridLearner(model, AdamPremise(model.premise_parameters()), CholeskySolver(1e-10))
    ref.zero_grad()
    sse = ref.fused_epoch([(x, y)])
    grads = [p.grad.clone() for p in model.premise_parameters()]
    ref.zero_grad()
    return model.consequent.theta.clone(), sse, grads


def _kernel_epoch(model, x, y, **kw):
    learner = HybridLearner(model, AdamPremise(model.premise_parameters()), CholeskySolver(1e-10))
    learner.zero_grad()
    sse = learner.kernel_epoch(FusedEpoch(model, x, y, **kw))
    grads = [p.grad.clone() for p in model.premise_parameters()]
    learner.zero_grad()
    return model.consequent.theta.clone(), sse, grads


@pytest.mark.parametrize("mf", ["gbell", "gauss"])
@pytest.mark.parametrize("order", [0, 1])
@pytest.mark.parametrize("S,D,M", [(3, 3, 2), (2, 2, 3), (1, 1, 4), (2, 4, 2)])
def test_closed_form_gradient_equals_autograd(mf, order, S, D, M):
    model, x, y = _bank(S, D, M, mf, order)
    theta, sse_ref, g_ref = _autograd_epoch(model, x, y)
    # the gradient formula alone, at the same consequents
    fe = FusedEpoch(model, x, y, chunk_size=77, keep=False)  # uneven chunks
    for p in model.premise_parameters():
        p.grad = None
    sse = fe.backward()
    torch.testing.assert_close(sse, sse_ref, rtol=1e-12, atol=0)
    for p, want in zip(model.premise_parameters(), g_ref):
        torch.testing.assert_close(p.grad, want, rtol=0, atol=1e-11 * float(want.abs().max()))
    # the whole epoch: least squares on the kernel's Gram sums, then the gradient
    _, sse, g = _kernel_epoch(model, x, y, chunk_size=77)
    torch.testing.assert_close(sse, sse_ref, rtol=1e-10, atol=0)
    for got, want in zip(g, g_ref):
        torch.testing.assert_close(got, want, rtol=0, atol=1e-8 * float(want.abs().max()))


def test_float32_kernel_is_close_to_the_float64_truth():
    # float32 chunks of centred rows, float64 across chunks: errors of float32 size
    m64, x, y = _bank(3, 3, 2, n=2000)
    _, sse64, g64 = _autograd_epoch(m64, x, y)
    m32 = ANFIS(3, 3, 2, dtype=torch.float32)
    m32.load_state_dict(m64.state_dict())
    _, sse32, g32 = _kernel_epoch(m32, x.float(), y.float())
    torch.testing.assert_close(sse32, sse64, rtol=1e-4, atol=0)
    for got, want in zip(g32, g64):
        torch.testing.assert_close(got.double(), want, rtol=0, atol=1e-3 * float(want.abs().max()))


def test_kept_and_recomputed_passes_agree_and_gradients_accumulate():
    model, x, y = _bank(2, 3, 2)
    _, sse_a, g_a = _kernel_epoch(model, x, y, chunk_size=64, keep=True)
    _, sse_b, g_b = _kernel_epoch(model, x, y, chunk_size=64, keep=False)
    torch.testing.assert_close(sse_a, sse_b, rtol=1e-13, atol=0)
    for a, b in zip(g_a, g_b):
        torch.testing.assert_close(a, b, rtol=1e-12, atol=1e-14)
    # backward adds to p.grad, as autograd does
    fe = FusedEpoch(model, x, y)
    with pytest.raises(RuntimeError, match="expected gram\\(\\) with the current premises before backward\\(\\).*no gram"):
        fe.backward()  # keep=True: nothing carried over yet
    fe.gram()
    for p in model.premise_parameters():
        p.grad = None
    fe.backward()
    fe.backward()
    for p, want in zip(model.premise_parameters(), g_a):
        torch.testing.assert_close(p.grad, 2 * want, rtol=1e-10, atol=1e-12)
    with torch.no_grad():
        model.membership.c.add_(1e-3)
    with pytest.raises(RuntimeError, match="premises changed since gram"):
        fe.backward()


def test_gram_equals_the_design_matrix_sums():
    model, x, y = _bank(3, 3, 2, order=1)
    direct = GramAccumulator(3, model.n_consequent_params)
    with torch.no_grad():
        direct.add(model.design_matrix_t(x), y)
    gram = FusedEpoch(model, x, y, chunk_size=100).gram()
    for got, want in ((gram.ata, direct.ata), (gram.aty, direct.aty), (gram.yty, direct.yty)):
        torch.testing.assert_close(got, want, rtol=1e-11, atol=1e-11 * float(want.abs().max()))
    assert gram.count == direct.count == 300


def test_strengths_match_the_log_domain_forward_far_from_the_data():
    # inputs 1e6 widths away: the grades of every MF underflow, the shifted ones do not
    model, x, _ = _bank(2, 3, 2, offset=0.05)
    far = torch.cat([x[:5], x[:5] + 1e3, x[:5] - 1e5])  # (15, S, D)
    fe = FusedEpoch(model, far, torch.zeros(15, 2, dtype=far.dtype), chunk_size=15, native=False)
    nu, wbar, _ = fe._strengths(0)
    want = model.normalized_firing(far).permute(1, 2, 0)  # (S, R, B)
    torch.testing.assert_close(wbar, want, rtol=0, atol=1e-12)
    assert torch.isfinite(nu).all() and torch.allclose(nu.sum(2), torch.ones(()).double())


def test_gradient_at_a_centre_with_small_slope_equals_autograd():
    # b < 1 and x exactly at a centre: the floored t^2 gives d/dc = 0, as autograd of the floor
    model, x, y = _bank(1, 2, 2)
    with torch.no_grad():
        model.membership.b.fill_(0.4)
        x[:3, 0, 0] = model.membership.c[0, 0, 0]
    _, _, g_ref = _autograd_epoch(model, x, y)
    _, _, g = _kernel_epoch(model, x, y)
    for got, want in zip(g, g_ref):
        torch.testing.assert_close(got, want, rtol=0, atol=1e-9 * float(want.abs().max()))


def test_lightning_path_methods_use_the_kernel():
    model, x, y = _bank(2, 3, 2)
    _, sse_ref, g_ref = _kernel_epoch(model, x, y)
    learner = HybridLearner(model, AdamPremise(model.premise_parameters()), CholeskySolver(1e-10))
    learner.solve_consequents(iterate_batches(x, y, 128))
    learner.zero_grad()
    sse = sum(learner.backward_batch(xb, yb) for xb, yb in iterate_batches(x, y, 128))
    torch.testing.assert_close(sse, sse_ref, rtol=1e-12, atol=0)
    for p, want in zip(model.premise_parameters(), g_ref):
        torch.testing.assert_close(p.grad, want, rtol=1e-10, atol=1e-12)


@pytest.mark.parametrize("optimizer,fused_limit", [("adam", 50_000_000), ("jang", 50_000_000), ("adam", 0)])
def test_fit_with_the_kernel_equals_the_autograd_fit(optimizer, fused_limit):
    runs = []
    for kernel in (True, False):
        model, x, y = _bank(3, 3, 2, n=400, seed=3)
        runs.append((fit_hybrid(model, x, y, epochs=12, optimizer=optimizer, progress=False, kernel=kernel,
                                batch_size=150, fused_limit=fused_limit), model(x).detach()))
    (h1, y1), (h2, y2) = runs
    # Jang's rule steps by a share of the gradient's norm and grows or shrinks that share on the trend
    # of the errors, which amplifies the two paths' last-bit differences 20-40 times every four epochs
    # (measured on an AVX-512 host, the torch kernel and the native one alike: relative 2e-13 after 2
    # epochs, 5e-11 after 8, 2e-9 after 12; outputs 1.2e-8 apart); Adam stays at 1e-13
    rtol, atol = (1e-7, 1e-6) if optimizer == "jang" else (1e-9, 1e-8)
    torch.testing.assert_close(h1.train_rmse, h2.train_rmse, rtol=rtol, atol=1e-12)
    torch.testing.assert_close(y1, y2, rtol=0, atol=atol)


def test_shared_input_layout_and_refusals():
    model, x, y = _bank(3, 2, 2)
    shared = x[:, 0]  # (N, D), one input for every system
    fit_a = fit_hybrid(ANFIS(3, 2, 2, dtype=torch.float64), shared, y, epochs=3, progress=False)
    fit_b = fit_hybrid(ANFIS(3, 2, 2, dtype=torch.float64), shared, y, epochs=3, progress=False, kernel=False)
    torch.testing.assert_close(fit_a.train_rmse, fit_b.train_rmse, rtol=1e-9, atol=1e-12)
    tri = ANFIS(2, 2, 2, mf="tri", dtype=torch.float64)
    assert not supports_fused(tri) and supports_fused(model)
    with pytest.raises(ValueError, match="expected kernel=None or False for mf='tri'"):
        fit_hybrid(tri, x[:, :2], y[:, :2], epochs=1, kernel=True)
    with pytest.raises(ValueError, match="expected a bank with gbell or gauss MFs"):
        FusedEpoch(tri, x[:, :2], y[:, :2])


def test_strength_pairs_index_every_rule_pair():
    rules = GridRules(2, 3).double()
    nu = torch.rand(2, 2, 3, 5, dtype=torch.float64)
    nu = nu / nu.sum(2, keepdim=True)
    wbar = rules(nu)  # (S, R, B)
    pairs = rules.strength_pairs(nu, torch.empty(2, 2, 6, 5, dtype=torch.float64),
                                 torch.empty(2, rules.n_strength_pairs, 5, dtype=torch.float64))
    assert rules.n_strength_pairs == 36  # (3 * 4 / 2)**2, not 9**2
    torch.testing.assert_close(pairs[:, rules.pair_index], wbar.unsqueeze(2) * wbar.unsqueeze(1))


def test_pair_basis_maps_centred_pair_sums_to_the_plain_ones():
    """Per sample and system: the centred regressors' pairs x'_p x'_q (p <= q) and x'_p y, times
    pair_basis, are the plain regressors' [x, 1] pairs and x_p y (the map gram() applies to the sums)."""
    from anfis_torch.rules import symmetric_pairs

    model, x, _ = _bank(2, 3, 2)
    y = torch.randn(x.shape[0], 2, generator=torch.Generator().manual_seed(3), dtype=torch.float64)
    lo, hi = model.input_lower, model.input_upper
    xc = (x.transpose(0, 1) - (lo + hi).unsqueeze(1) / 2) / ((hi - lo).unsqueeze(1) / 2)  # (S, N, D)
    ones = torch.ones_like(xc[..., :1])
    first, second, _ = symmetric_pairs(4)

    def pairs(xa):  # (S, N, NP)
        return torch.cat([xa[..., first] * xa[..., second], xa * y.t().unsqueeze(-1)], -1)

    centred = pairs(torch.cat([xc, ones], -1))
    plain = pairs(torch.cat([x.transpose(0, 1), ones], -1))
    torch.testing.assert_close(torch.bmm(centred, pair_basis(model)), plain, rtol=0, atol=1e-13)


def test_basis_maps_centred_rows_to_the_design_rows():
    model, x, _ = _bank(2, 3, 2)
    t = regressor_basis(model)  # (S, RP, RP): a = a' T
    a = model.design_matrix(x).detach().transpose(0, 1)  # (S, N, RP)
    lo, hi = model.input_lower, model.input_upper
    xc = (x.transpose(0, 1) - (lo + hi).unsqueeze(1) / 2) / ((hi - lo).unsqueeze(1) / 2)  # (S, N, D)
    wbar = model.normalized_firing(x).detach().transpose(0, 1)  # (S, N, R)
    xa = torch.cat([xc, torch.ones_like(xc[..., :1])], -1)  # (S, N, P)
    a_centred = (wbar.unsqueeze(-1) * xa.unsqueeze(-2)).flatten(2)  # (S, N, RP)
    torch.testing.assert_close(a_centred @ t, a, rtol=0, atol=1e-13)
    idx = gram_index(model)
    assert idx.shape == (32, 32) and bool((idx == idx.T).all())
