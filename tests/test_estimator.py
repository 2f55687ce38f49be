import numpy as np
import pytest
import torch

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
