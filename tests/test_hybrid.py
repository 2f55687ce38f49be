import math

import pytest
import torch

from anfis_torch import ANFIS
from anfis_torch.examples import apes, example1_sinc, example2_function
from anfis_torch.hybrid import fit_hybrid


@pytest.mark.parametrize("k0", [0.01, 0.05])
def test_jang_example1_sinc_rmse(k0):
    # Jang's normalised step in range-scaled units: k0 is a fraction of the input range
    x, z = example1_sinc()
    model = ANFIS(1, 2, 4, dtype=torch.float64)
    hist = fit_hybrid(model, x, z, epochs=250, optimizer="jang", lr=k0, scaled=True, progress=False)
    assert hist.train_rmse.shape == (250, 1)
    with torch.no_grad():
        rmse = math.sqrt(float(((model(x) - z) ** 2).mean()))
    assert rmse <= 0.02, rmse
    assert rmse == pytest.approx(float(hist.train_rmse.min()), rel=1e-9)


def test_jang_example2_apes_with_jang_rule():
    xt, yt, xc, yc = example2_function()
    model = ANFIS(1, 3, 2, dtype=torch.float64)
    hist = fit_hybrid(model, xt, yt, epochs=500, optimizer="jang", progress=False)
    with torch.no_grad():
        train_ape, check_ape = apes(model(xt), yt), apes(model(xc), yc)
    assert train_ape <= 0.05, train_ape
    assert check_ape <= 1.066, check_ape
    # the step-size rule acted: MATLAB's schedule first grows to 0.011 after epoch 5
    assert hist.step_size[5, 0].item() == pytest.approx(0.011)


def test_validation_keeps_each_systems_best_epoch():
    g = torch.Generator().manual_seed(0)
    x = torch.rand(300, 2, 2, generator=g, dtype=torch.float64)
    y = torch.stack([torch.sin(4 * x[:, 0, 0]) + x[:, 0, 1], torch.cos(3 * x[:, 1].sum(1))], 1)
    y_noisy = y + 0.3 * torch.randn(y.shape, generator=g, dtype=torch.float64)
    xv = torch.rand(200, 2, 2, generator=g, dtype=torch.float64)
    yv = torch.stack([torch.sin(4 * xv[:, 0, 0]) + xv[:, 0, 1], torch.cos(3 * xv[:, 1].sum(1))], 1)
    model = ANFIS(2, 2, 3, dtype=torch.float64)
    hist = fit_hybrid(model, x, y_noisy, x_val=xv, y_val=yv, epochs=40, lr=0.05, progress=False)
    assert hist.restored == "val" and hist.val_rmse.shape == (40, 2)
    best = hist.val_rmse.argmin(0)
    assert hist.best_epoch.tolist() == best.tolist()
    with torch.no_grad():
        final = ((model(xv) - yv) ** 2).mean(0).sqrt()
    torch.testing.assert_close(final, hist.val_rmse.min(0).values, atol=1e-10, rtol=0)


def test_streamed_fit_equals_full_batch_fit():
    g = torch.Generator().manual_seed(2)
    x = torch.rand(500, 3, dtype=torch.float64, generator=g)
    y = torch.stack([x.sum(1), (x ** 2).sum(1), x.prod(1)], 1)
    m1, m2 = ANFIS(3, 3, 2, dtype=torch.float64), ANFIS(3, 3, 2, dtype=torch.float64)
    h1 = fit_hybrid(m1, x, y, epochs=10, batch_size=None, progress=False)
    h2 = fit_hybrid(m2, x, y, epochs=10, batch_size=77, progress=False, fused_limit=0)
    torch.testing.assert_close(h1.train_rmse, h2.train_rmse, atol=1e-10, rtol=1e-8)
    torch.testing.assert_close(m1(x), m2(x), atol=1e-9, rtol=0)


def test_batched_fit_equals_separate_fits():
    g = torch.Generator().manual_seed(5)
    x = torch.rand(200, 3, 2, generator=g, dtype=torch.float64)
    y = torch.stack([torch.sin(3 * x[:, s].sum(1)) for s in range(3)], 1)
    bank = ANFIS(3, 2, 2, dtype=torch.float64)
    hb = fit_hybrid(bank, x, y, epochs=15, optimizer="jang", lr=0.05, progress=False)
    for s in range(3):
        one = ANFIS(1, 2, 2, dtype=torch.float64)
        h1 = fit_hybrid(one, x[:, s], y[:, s:s + 1], epochs=15, optimizer="jang", lr=0.05, progress=False)
        torch.testing.assert_close(hb.train_rmse[:, s], h1.train_rmse[:, 0], atol=1e-9, rtol=1e-7)
        torch.testing.assert_close(bank(x)[:, s], one(x[:, s])[:, 0], atol=1e-8, rtol=0)


def test_float32_training_runs():
    xt, yt, _, _ = example2_function(torch.float32)
    model = ANFIS(1, 3, 2, dtype=torch.float32)
    hist = fit_hybrid(model, xt, yt, epochs=50, optimizer="jang", progress=False)
    assert hist.train_rmse[-1, 0] < hist.train_rmse[0, 0]


def test_bad_inputs_get_clear_errors():
    model = ANFIS(2, 3, 2)
    x = torch.rand(50, 3)
    y = torch.rand(50, 2)
    with pytest.raises(ValueError, match=r"expected y of shape \(50, 2\), got \(50, 3\)"):
        fit_hybrid(model, x, torch.rand(50, 3))
    with pytest.raises(ValueError, match=r"expected x of shape \(N, 3\) or \(N, 2, 3\)"):
        fit_hybrid(model, torch.rand(50, 4), y)
    bad = x.clone()
    bad[7, 1] = float("nan")
    with pytest.raises(ValueError, match=r"expected finite x, got 1 NaN/inf values \(first at index \(7, 1\)\)"):
        fit_hybrid(model, bad, y)
    ybad = y.clone()
    ybad[3, 0] = float("inf")
    with pytest.raises(ValueError, match="expected finite y"):
        fit_hybrid(model, x, ybad)
    with pytest.raises(ValueError, match="expected both x_val and y_val"):
        fit_hybrid(model, x, y, x_val=x)
    with pytest.raises(ValueError, match="expected optimizer 'adam' or 'jang'"):
        fit_hybrid(model, x, y, optimizer="sgd")


def test_history_to_dict_is_json_ready():
    import json

    model = ANFIS(1, 2, 2, dtype=torch.float64)
    x = torch.rand(40, 2, dtype=torch.float64)
    hist = fit_hybrid(model, x, x.sum(1, keepdim=True), epochs=3, progress=False)
    d = json.loads(json.dumps(hist.to_dict()))
    assert len(d["train_rmse"]) == 3 and d["restored"] == "train"
