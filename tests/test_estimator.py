import numpy as np
import pytest

from anfis_torch.estimator import ANFISRegressor


def test_fit_predict_score_single_output():
    rng = np.random.default_rng(0)
    X = rng.uniform(-1, 1, size=(300, 2))
    y = np.sin(2 * X[:, 0]) * X[:, 1]
    reg = ANFISRegressor(n_mfs=3, epochs=40, progress=False).fit(X, y)
    pred = reg.predict(X)
    assert pred.shape == (300,)
    assert reg.score(X, y) > 0.99
    assert reg.history_.train_rmse.shape == (40, 1)


def test_several_outputs_are_independent_systems():
    rng = np.random.default_rng(1)
    X = rng.uniform(0, 1, size=(200, 3))
    Y = np.stack([X.sum(1), X[:, 0] * X[:, 1]], 1)
    reg = ANFISRegressor(epochs=20, progress=False).fit(X.tolist(), Y)  # lists are accepted
    assert reg.model_.n_systems == 2
    assert reg.predict(X).shape == (200, 2)
    assert reg.score(X, Y) > 0.99


def test_validation_data_and_errors():
    rng = np.random.default_rng(2)
    X = rng.uniform(0, 1, size=(100, 2))
    y = X.sum(1)
    reg = ANFISRegressor(epochs=5, progress=False)
    with pytest.raises(RuntimeError, match="not fitted"):
        reg.predict(X)
    reg.fit(X, y, X_val=X[:20], y_val=y[:20])
    assert reg.history_.restored == "val"
    with pytest.raises(ValueError, match="expected X with 2 features, got 3"):
        reg.predict(np.zeros((4, 3)))
    with pytest.raises(ValueError, match=r"expected y of shape \(100,\) or \(100, S\)"):
        ANFISRegressor(epochs=1).fit(X, y[:50])
    with pytest.raises(TypeError, match="expected X to be a tensor, array or nested list"):
        ANFISRegressor(epochs=1).fit([["a", "b"]], [1.0])


@pytest.mark.parametrize("partition, n_rules", [("subclust", None), ("subclust", 8), ("fcm", 8)])
def test_clustered_partitions_fit_many_inputs(partition, n_rules):
    """8 inputs: a 2-MF grid would have 256 rules; a clustered base has one rule per cluster."""
    rng = np.random.default_rng(3)
    z = rng.uniform(0, 1, size=(600, 2))
    X = np.tanh(z @ rng.normal(size=(2, 8))) + 0.01 * rng.normal(size=(600, 8))  # 8 inputs, 2-D data
    y = np.sin(3 * z[:, 0]) + z[:, 1] ** 2
    reg = ANFISRegressor(partition=partition, n_rules=n_rules, epochs=20, progress=False).fit(X, y)
    model = reg.model_
    assert model.partition == partition and model.mf_type == "gauss" and model.n_inputs == 8
    if n_rules is not None:
        assert model.n_rules == n_rules
    assert model.n_rules < 40
    assert reg.score(X, y) > 0.98
    assert reg.history_.train_rmse[-1, 0] <= reg.history_.train_rmse[0, 0]


def test_grid_with_a_count_per_input():
    rng = np.random.default_rng(4)
    X = rng.uniform(-1, 1, size=(300, 3))
    y = np.sin(3 * X[:, 0]) + X[:, 1] * X[:, 2]
    reg = ANFISRegressor(n_mfs=[4, 2, 2], epochs=20, progress=False).fit(X, y)
    assert reg.model_.n_rules == 16 and reg.model_.mf_counts == [4, 2, 2]
    assert reg.score(X, y) > 0.98
    with pytest.raises(ValueError, match="3 MF counts"):
        ANFISRegressor(n_mfs=[4, 2], epochs=1).fit(X, y)
