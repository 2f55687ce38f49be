"""benchmarks/bench_train.py's split of batched / loop into kernel work and overhead."""

import importlib.util
from pathlib import Path

import pytest
import torch

_PATH = Path(__file__).resolve().parents[1] / "benchmarks" / "bench_train.py"


@pytest.fixture(scope="module")
def bench():
    spec = importlib.util.spec_from_file_location("bench_train", _PATH)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def test_ratio_bound_recovers_kernel_and_overhead(bench):
    s, e = bench.S, bench.EPOCHS
    # s per system and epoch, per fit and epoch, at the full Gram's limit, at the pair sums' floor
    k, o, k_lim, k_floor = 0.3e-3, 1.0e-3, 0.1e-3, 0.04e-3
    batched = s * e * k + e * o
    loop = s * e * (k + o)
    text = bench.ratio_bound([(1, torch.float32, True, batched, loop)], {torch.float32: k_lim * s * e},
                             {torch.float32: k_floor * s * e}, goal=8.0)
    line = text.splitlines()[1]
    assert "k 0.300 ms, o 1.000 ms, k at the limit 0.100 ms" in line
    now, best, floor = loop / batched, (k_lim + o) / (k_lim + o / s), (k_floor + o) / (k_floor + o / s)
    assert f"ratio {now:.1f}x now, at most {best:.1f}x; k at the pair sums' floor 0.040 ms: at most {floor:.1f}x" in line
    # the k that gives 8x at this o, and that it does: S (k + o) / (S k + o) = 8
    k8 = o * (s - 8) / (s * 7)
    assert f"8x needs k <= {k8 * 1e3:.3f} ms" in line
    assert s * (k8 + o) / (s * k8 + o) == pytest.approx(8.0)


def test_pair_counts_are_the_kernels(bench):
    """U and NP are the sizes the kernels' pair sums have for the benchmark's bank."""
    from anfis_torch import ANFIS
    from anfis_torch.fused import FusedEpoch

    model = ANFIS(1, bench.D, bench.M, dtype=torch.float64)
    x = torch.rand(50, bench.D, dtype=torch.float64)
    fe = FusedEpoch(model, x, torch.rand(50, 1, dtype=torch.float64), native=False)
    assert model.rules.n_strength_pairs == bench.U
    assert fe.n_reg + model.consequent.n_params == bench.NP
