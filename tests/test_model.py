import pytest
import torch

from anfis_torch import ANFIS, grid_rule_index
from anfis_torch.rules import normalize_firing

requires_cuda = pytest.mark.skipif(not torch.cuda.is_available(), reason="needs a CUDA device")

MFS = ["gbell", "gauss", "tri", "trap"]


def _random_model(S, D, M, mf="gbell", order=1, dtype=torch.float64, seed=0):
    g = torch.Generator().manual_seed(seed)
    model = ANFIS(S, D, M, mf=mf, order=order, dtype=dtype)
    x = torch.rand(64, S, D, generator=g, dtype=dtype) * 4 - 2
    model.init_from_data(x)
    with torch.no_grad():
        st = model.membership.stacked()
        model.membership.load_stacked_(st * (1 + 0.2 * torch.rand(st.shape, generator=g, dtype=dtype)))
        model.consequent.theta.copy_(torch.randn(model.consequent.theta.shape, generator=g, dtype=dtype))
    return model


def _single(model, s):
    """System s of a bank, rebuilt as its own 1-system ANFIS."""
    one = ANFIS(1, model.n_inputs, model.n_mfs, mf=model.mf_type, order=model.order,
                dtype=model.consequent.theta.dtype)
    one.membership.load_stacked_(model.membership.stacked()[s:s + 1])
    with torch.no_grad():
        one.consequent.theta.copy_(model.consequent.theta[s:s + 1])
    return one


def _naive_forward(model, x):
    """Plain loops over samples, systems and rules with the MATLAB rule index (evalfis)."""
    B, S, D = x.shape
    mu = model.membership_grades(x)  # (B, S, D, M)
    idx = grid_rule_index(D, model.n_mfs)
    theta = model.consequent.theta
    out = torch.zeros(B, S, dtype=x.dtype)
    for b in range(B):
        for s in range(S):
            num = den = 0.0
            for r in range(idx.shape[0]):
                w = 1.0
                for d in range(D):
                    w = w * mu[b, s, d, idx[r, d]]
                f = theta[s, r, -1] + (theta[s, r, :D] * x[b, s]).sum() if model.order == 1 else theta[s, r, 0]
                num, den = num + w * f, den + w
            out[b, s] = num / den
    return out


@pytest.mark.parametrize("mf", MFS)
@pytest.mark.parametrize("S,D,M", [(1, 1, 3), (4, 3, 2), (3, 2, 3)])
def test_batched_equals_separate_systems(mf, S, D, M):
    model = _random_model(S, D, M, mf)
    x = torch.rand(17, S, D, dtype=torch.float64) * 4 - 2
    y = model(x)
    assert y.shape == (17, S)
    for s in range(S):
        ys = _single(model, s)(x[:, s])
        torch.testing.assert_close(y[:, s:s + 1], ys, atol=1e-10, rtol=0)


@pytest.mark.parametrize("order", [0, 1])
def test_forward_equals_naive_loop(order):
    model = _random_model(3, 3, 2, order=order)
    x = torch.rand(9, 3, 3, dtype=torch.float64) * 4 - 2
    torch.testing.assert_close(model(x), _naive_forward(model, x), atol=1e-12, rtol=0)


def test_rule_order_is_matlab():
    idx = grid_rule_index(3, 2)
    assert idx.tolist()[:3] == [[0, 0, 0], [0, 0, 1], [0, 1, 0]]
    assert idx.tolist()[-1] == [1, 1, 1]
    model = _random_model(2, 3, 3)
    x = torch.rand(5, 2, 3, dtype=torch.float64)
    mu = model.membership_grades(x)  # (B, S, D, M)
    gathered = torch.ones(5, 2, 27, dtype=torch.float64)
    ridx = grid_rule_index(3, 3)
    for d in range(3):
        gathered = gathered * mu[:, :, d, :][..., ridx[:, d]]
    torch.testing.assert_close(model.normalized_firing(x), normalize_firing(gathered.permute(1, 2, 0)).permute(2, 0, 1))


def test_shared_input_equals_repeated_input():
    model = _random_model(5, 3, 2)
    x = torch.rand(11, 3, dtype=torch.float64)
    torch.testing.assert_close(model(x), model(x.unsqueeze(1).expand(-1, 5, -1)))


def test_design_matrix_reproduces_output():
    model = _random_model(4, 3, 2)
    x = torch.rand(8, 4, 3, dtype=torch.float64)
    a = model.design_matrix(x)  # (B, S, RP)
    assert a.shape == (8, 4, 8 * 4)
    torch.testing.assert_close((a * model.consequent.theta.reshape(4, -1)).sum(-1), model(x))


@pytest.mark.parametrize("mf", ["gbell", "gauss"])
def test_premise_gradients_gradcheck(mf):
    model = _random_model(2, 2, 2, mf)
    x = torch.rand(6, 2, 2, dtype=torch.float64) * 3 - 1.5
    names = model.membership.param_names
    params = [p.detach().clone().requires_grad_(True) for p in model.premise_parameters()]

    def f(*ps):
        mf_mod = model.membership
        saved = {n: mf_mod._parameters[n] for n in names}
        try:
            for n, p in zip(names, ps):
                mf_mod._parameters[n] = p
            return model(x)
        finally:
            for n in names:
                mf_mod._parameters[n] = saved[n]

    assert torch.autograd.gradcheck(f, tuple(params), eps=1e-6, atol=1e-7)


@pytest.mark.parametrize("mf", MFS)
@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
def test_torchscript_equals_eager(mf, dtype):
    model = _random_model(3, 3, 2, mf, dtype=torch.float64).to(dtype)
    scripted = torch.jit.script(model)
    for x in (torch.rand(7, 3, dtype=dtype), torch.rand(7, 3, 3, dtype=dtype)):
        torch.testing.assert_close(scripted(x), model(x), atol=0, rtol=0)


def test_float32_close_to_float64():
    m64 = _random_model(3, 3, 2)
    m32 = _random_model(3, 3, 2).to(torch.float32)
    x = torch.rand(20, 3, 3, dtype=torch.float64)
    torch.testing.assert_close(m32(x.float()).double(), m64(x), atol=1e-5, rtol=1e-5)


def test_shape_errors_name_expected_shape():
    model = ANFIS(4, 3, 2)
    with pytest.raises(ValueError, match=r"expected x of shape \(B, 3\) or \(B, 4, 3\), got \[5, 2\]"):
        model(torch.zeros(5, 2))
    with pytest.raises(ValueError, match="expected mf"):
        ANFIS(1, 1, 2, mf="bell")
    with pytest.raises(ValueError, match="expected order 0 or 1"):
        ANFIS(1, 1, 2, order=2)


def test_zero_range_input_is_rejected():
    x = torch.rand(10, 3)
    x[:, 1] = 0.5
    with pytest.raises(ValueError, match="input 1 of system 0 has zero range"):
        ANFIS(1, 3, 2).init_from_data(x)


def test_no_rule_firing_gives_zero_not_nan():
    model = _random_model(1, 1, 2, "tri")
    y = model(torch.tensor([[1e6]], dtype=torch.float64))
    assert torch.isfinite(y).all() and y.item() == 0.0


@requires_cuda
def test_cuda_matches_cpu():
    model = _random_model(3, 3, 2)
    x = torch.rand(10, 3, 3, dtype=torch.float64)
    torch.testing.assert_close(model.cuda()(x.cuda()).cpu(), model.cpu()(x))
