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
    k, o, k_lim = 0.3e-3, 1.0e-3, 0.1e-3  # s per system and epoch, per fit and epoch, at the limit
    batched = s * e * k + e * o
    loop = s * e * (k + o)
    text = bench.ratio_bound([(1, torch.float32, True, batched, loop)], {torch.float32: k_lim * s * e})
    line = text.splitlines()[1]
    assert "k 0.300 ms, o 1.000 ms, k at the limit 0.100 ms" in line
    now, best = loop / batched, (k_lim + o) / (k_lim + o / s)
    assert f"ratio {now:.1f}x now, at most {best:.1f}x" in line
