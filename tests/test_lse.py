import pytest
import torch

from anfis_torch import ANFIS
from anfis_torch.hybrid import HybridLearner, fit_hybrid, iterate_batches
from anfis_torch.lse import CholeskySolver, EighSolver, GramAccumulator
from anfis_torch.premise import AdamPremise


def _known_model(S=3, D=3, M=2, order=1):
    g = torch.Generator().manual_seed(1)
    model = ANFIS(S, D, M, order=order, dtype=torch.float64)
    x = torch.rand(400, S, D, generator=g, dtype=torch.float64)
    model.init_from_data(x)
    theta = torch.randn(model.consequent.theta.shape, generator=g, dtype=torch.float64)
    with torch.no_grad():
        model.consequent.theta.copy_(theta)
        y = model(x)
    return model, x, y, theta


@pytest.mark.parametrize("order", [0, 1])
@pytest.mark.parametrize("solver", [CholeskySolver(ridge=0.0), EighSolver()])
def test_least_squares_recovers_known_consequents(order, solver):
    model, x, y, theta = _known_model(order=order)
    with torch.no_grad():
        model.consequent.theta.zero_()
    learner = HybridLearner(model, AdamPremise(model.premise_parameters()), solver)
    learner.solve_consequents(iterate_batches(x, y, 97))  # streamed in uneven chunks
    torch.testing.assert_close(model.consequent.theta, theta, atol=1e-9, rtol=0)


def test_streamed_gram_equals_full_and_naive():
    model, x, y, _ = _known_model()
    full = GramAccumulator(3, model.n_consequent_params)
    full.add(model.design_matrix_t(x), y)
    parts = GramAccumulator(3, model.n_consequent_params)
    for xb, yb in iterate_batches(x, y, 33):
        parts.add(model.design_matrix_t(xb), yb)
    torch.testing.assert_close(parts.ata, full.ata)
    torch.testing.assert_close(parts.aty, full.aty)
    assert parts.count == full.count == 400
    a = model.design_matrix(x)  # (N, S, RP)
    for s in range(3):
        torch.testing.assert_close(full.ata[s], a[:, s].T @ a[:, s])
        torch.testing.assert_close(full.aty[s], a[:, s].T @ y[:, s])


def test_cholesky_falls_back_on_rank_deficient_system():
    k = 4
    ata = torch.zeros(2, k, k, dtype=torch.float64)
    ata[0] = torch.eye(k, dtype=torch.float64)
    v = torch.tensor([1.0, 2.0, 0.0, 0.0], dtype=torch.float64)
    ata[1] = torch.outer(v, v)  # rank 1
    aty = torch.stack([torch.ones(k, dtype=torch.float64), 3 * v])
    theta = CholeskySolver(ridge=0.0)(ata, aty)
    assert torch.isfinite(theta).all()
    torch.testing.assert_close(theta[0], torch.ones(k, dtype=torch.float64))
    torch.testing.assert_close(theta[1], 3 * v / v.dot(v))  # minimum-norm solution


def test_gram_shape_error():
    gram = GramAccumulator(2, 8)
    with pytest.raises(ValueError, match=r"expected at \(2, 8, B\)"):
        gram.add(torch.zeros(2, 7, 5), torch.zeros(5, 2))


def test_float32_model_solves_in_float64():
    model, x, y, theta = _known_model()
    model = model.float()
    with torch.no_grad():
        model.consequent.theta.zero_()
    learner = HybridLearner(model, AdamPremise(model.premise_parameters()), CholeskySolver(0.0))
    learner.solve_consequents([(x.float(), y.float())])
    torch.testing.assert_close(model.consequent.theta.double(), theta, atol=2e-3, rtol=0)


def test_fewer_samples_than_parameters_warns_and_solves():
    model = ANFIS(1, 3, 2, dtype=torch.float64)
    x = torch.rand(10, 3, dtype=torch.float64)
    y = x.sum(1, keepdim=True)
    with pytest.warns(UserWarning, match="10 samples for 32 consequent parameters"):
        hist = fit_hybrid(model, x, y, epochs=2, progress=False)
    assert torch.isfinite(hist.train_rmse).all()


def test_pooled_ridge_limits():
    from anfis_torch.lse import PooledRidgeSolver

    model, x, y, theta = _known_model()
    gram = GramAccumulator(3, model.n_consequent_params)
    gram.add(model.design_matrix_t(x), y)
    # lambda = 0: the plain least-squares solution
    torch.testing.assert_close(PooledRidgeSolver(4, 0.0)(gram.ata, gram.aty),
                               CholeskySolver(0.0)(gram.ata, gram.aty), atol=1e-8, rtol=0)
    # lambda large: every rule gets the one global linear model, which is the
    # least-squares fit of y on [x, 1]
    big = PooledRidgeSolver(4, 1e8)(gram.ata, gram.aty).reshape(3, 8, 4)
    torch.testing.assert_close(big, big[:, :1].expand_as(big), atol=1e-6, rtol=0)
    for s in range(3):
        xa = torch.cat([x[:, s], torch.ones(400, 1, dtype=torch.float64)], 1)
        ref = torch.linalg.lstsq(xa, y[:, s:s + 1]).solution[:, 0]
        torch.testing.assert_close(big[s, 0], ref, atol=1e-5, rtol=0)


def test_pooled_ridge_keeps_an_exactly_linear_target():
    from anfis_torch.lse import PooledRidgeSolver

    model, x, _, _ = _known_model()
    w = torch.tensor([[0.3, -1.0, 2.0, 0.5], [1.0, 1.0, 1.0, 0.0], [0.0, 0.0, 0.0, 4.0]], dtype=torch.float64)
    y = (x * w[:, :3]).sum(-1) + w[:, 3]  # (N, S), linear in x
    learner = HybridLearner(model, AdamPremise(model.premise_parameters()), PooledRidgeSolver(4, 1e-3))
    learner.solve_consequents([(x, y)])
    with torch.no_grad():
        x_far = x * 3 - 1  # far outside the data: a linear target must still be exact
        torch.testing.assert_close(model(x_far), (x_far * w[:, :3]).sum(-1) + w[:, 3], atol=1e-8, rtol=0)
