"""benchmarks/bench_train.py's measured split of batched / loop into the kernel and the rest."""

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


def test_measured_bound_from_the_split(bench):
    # batched: kernel 0.16 s, rest 0.07 s; loop: kernel 0.14 s (c = 0.875), rest 0.42 s
    kb, ob, kl, ol, floor = 0.16, 0.07, 0.14, 0.42, 0.05
    line = bench.measured_bound([(torch.float32, kb + ob, kb, kl + ol, kl)], {torch.float32: floor}).splitlines()[1]
    assert "batched 0.230 s = K 0.160 + O 0.070" in line and "loop 0.560 s = K 0.140 (c 0.88) + O 0.420" in line
    assert "ratio 2.4x now, at most 6.0x with K free" in line
    c = kl / kb
    assert f"{(c * floor + ol) / (floor + ob):.1f}x with K at the pair sums' floor (0.050 s)" in line
    # 8 O_b > O_l: no kernel speed reaches 8x; the rest would have to fall to O_l / 8
    assert "8x needs no kernel speed at today's O (O_b would have to fall to 0.053 s even with K free)" in line
    # with the batched rest cut to one single fit's (O_l / S): the kernel 8x then needs, against the floor
    o1 = ol / bench.S
    k1 = (ol - 8 * o1) / (8 - c)
    second = bench.measured_bound([(torch.float32, kb + ob, kb, kl + ol, kl)], {torch.float32: floor}).splitlines()[2]
    assert f"with O_b cut to one single fit's ({o1:.3f} s): at most {(c * kb + ol) / (kb + o1):.1f}x" in second
    assert f"8x then needs K_b <= {k1:.3f} s, {k1 / floor:.2f}x the pair sums' floor" in second
    assert (c * k1 + ol) / (k1 + o1) == pytest.approx(8.0)


def test_measured_bound_kernel_the_goal_needs(bench):
    kb, ob, kl, ol = 0.2, 0.01, 0.18, 0.5
    line = bench.measured_bound([(torch.float64, kb + ob, kb, kl + ol, kl)], {torch.float64: 0.1}).splitlines()[1]
    assert len(bench.measured_bound([(torch.float64, kb + ob, kb, kl + ol, kl)], {torch.float64: 0.1}).splitlines()) == 3
    c = kl / kb
    k8 = (ol - 8 * ob) / (8 - c)
    assert f"8x needs K_b <= {k8:.3f} s at today's O" in line
    assert (c * k8 + ol) / (k8 + ob) == pytest.approx(8.0)  # the kernel at that time gives the goal


def test_kernel_clock_times_the_native_calls(bench):
    from anfis_torch import ANFIS, native
    from anfis_torch import fused
    from anfis_torch.hybrid import fit_hybrid

    if native.load() is None:
        pytest.skip(f"native kernel unavailable: {native.unavailable_reason()}")
    orig = fused._native_call
    g = torch.Generator().manual_seed(0)
    x = torch.rand(300, 2, 3, generator=g, dtype=torch.float64)
    y = torch.rand(300, 2, generator=g, dtype=torch.float64)
    with bench.kernel_clock() as clock:
        fit_hybrid(ANFIS(2, 3, 2, dtype=torch.float64), x, y, epochs=2, progress=False, threads=1)
        assert clock.seconds > 0
        clock.reset()
        assert clock.seconds == 0
    assert fused._native_call is orig  # put back


def test_pair_counts_are_the_kernels(bench):
    """U and NP are the sizes the kernels' pair sums have for the benchmark's bank."""
    from anfis_torch import ANFIS
    from anfis_torch.fused import FusedEpoch

    model = ANFIS(1, bench.D, bench.M, dtype=torch.float64)
    x = torch.rand(50, bench.D, dtype=torch.float64)
    fe = FusedEpoch(model, x, torch.rand(50, 1, dtype=torch.float64), native=False)
    assert model.rules.n_strength_pairs == bench.U
    assert fe.n_reg + model.consequent.n_params == bench.NP


def test_against_builds_a_tree_kernel_that_gives_the_packages_sums(bench, tmp_path):
    """--against's build of a tree's C passes (here the package's own source) computes what the
    package's library does: the same pair sums, to the bit."""
    from pathlib import Path

    from anfis_torch import ANFIS, native
    from anfis_torch.fused import FusedEpoch

    if native.load() is None:
        pytest.skip(f"native kernel unavailable: {native.unavailable_reason()}")
    lib = bench._build_kernel(str(Path(native.__file__).resolve().parent), str(tmp_path / "k.so"))
    g = torch.Generator().manual_seed(0)
    x = torch.rand(700, 2, 3, generator=g, dtype=torch.float64) * 0.06 + 0.05
    y = torch.rand(700, 2, generator=g, dtype=torch.float64)
    model = ANFIS(2, 3, 2, dtype=torch.float64).init_from_data(x)
    want = FusedEpoch(model, x, y).gram().ata
    saved = native.load
    native.load = lambda: lib
    try:
        fe = FusedEpoch(model, x, y)
        assert fe.native is lib
        got = fe.gram().ata
    finally:
        native.load = saved
    assert torch.equal(got, want)
    with pytest.raises(SystemExit, match="native_epoch.c"):
        bench._build_kernel(str(tmp_path / "nowhere"), str(tmp_path / "n.so"))
