"""The native training kernel (anfis_torch.native, native_epoch.c) against the torch kernel; its
fallback and its cache."""

import os
import subprocess
import sys
import warnings
from pathlib import Path

import pytest
import torch

from anfis_torch import ANFIS, native
from anfis_torch.fused import FusedEpoch
from anfis_torch.hybrid import fit_hybrid

REPO = Path(__file__).resolve().parents[1]


def _lib():
    lib = native.load()
    if lib is None:
        pytest.skip(f"native kernel unavailable here: {native.unavailable_reason()}")
    return lib


def _bank(S, D, M, order=1, dtype=torch.float64, seed=0, n=517):
    """Perturbed premises, inputs far from the origin, theta random (pass 2 needs no solve)."""
    g = torch.Generator().manual_seed(seed)
    x = torch.rand(n, S, D, generator=g, dtype=torch.float64) * 0.06 + 0.05
    y = torch.sin(x.sum(-1) * 40) + 0.1 * torch.randn(n, S, generator=g, dtype=torch.float64)
    model = ANFIS(S, D, M, order=order, dtype=dtype).init_from_data(x.to(dtype))
    with torch.no_grad():
        st = model.membership.stacked()
        model.membership.load_stacked_(st * (1 + 0.2 * torch.rand(st.shape, generator=g, dtype=torch.float64).to(dtype)))
        model.consequent.theta.copy_(torch.randn(model.consequent.theta.shape, generator=g, dtype=torch.float64))
    return model, x.to(dtype), y.to(dtype)


def _epoch(model, x, y, nat):
    """Gram sums, SSE and premise gradients of one kernel at the model's premises and theta."""
    fe = FusedEpoch(model, x, y, native=nat)
    assert (fe.native is not None) == nat
    gram = fe.gram()
    for p in model.premise_parameters():
        p.grad = None
    sse = fe.backward()
    return [gram.ata, gram.aty, sse] + [p.grad.clone() for p in model.premise_parameters()]


def _rel(a, b):
    return float((a.double() - b.double()).abs().max() / b.double().abs().max())


def _hard_inputs(model, x):
    """Inputs far from every MF (the shift), exactly at a centre (the floor), and b < 1."""
    with torch.no_grad():
        x[:4] += 1e3  # every grade underflows unshifted
        x[4:6] -= 1e5
        x[6:9, 0, 0] = model.membership.c[0, 0, 0]  # t = 0: t^2 floored
        model.membership.b[-1].mul_(0.3)  # b < 1 on the last system: s / t masked at the floor
    return x


@pytest.mark.parametrize("S,D,M,order", [(3, 3, 2, 1), (2, 2, 3, 1), (1, 1, 4, 1), (2, 4, 2, 0), (2, 3, 3, 1)])
def test_native_equals_the_torch_kernel_in_float64(S, D, M, order):
    _lib()
    model, x, y = _bank(S, D, M, order)
    x = _hard_inputs(model, x)
    want = _epoch(model, x, y, False)
    got = _epoch(model, x, y, True)
    names = ["ata", "aty", "sse"] + model.membership.param_names
    for name, g, w in zip(names, got, want):
        assert g.dtype == w.dtype and g.shape == w.shape, name
        assert torch.isfinite(g).all(), name
        assert _rel(g, w) <= 1e-12, (name, _rel(g, w))


def test_native_kept_and_recomputed_pass_2_agree():
    _lib()
    model, x, y = _bank(3, 3, 2)
    x = _hard_inputs(model, x)
    runs = []
    for keep in (True, False):
        fe = FusedEpoch(model, x, y, keep=keep, native=True)
        assert (fe.kept_native is not None) == keep  # pass 1 keeps log t^2 and the grades
        fe.gram()
        for p in model.premise_parameters():
            p.grad = None
        runs.append([fe.backward()] + [p.grad.clone() for p in model.premise_parameters()])
    for a, b in zip(*runs):
        torch.testing.assert_close(a, b, rtol=1e-14, atol=0)
    fe = FusedEpoch(model, x, y, native=True)
    with pytest.raises(RuntimeError, match="no gram"):
        fe.backward()  # keep=True: nothing kept yet
    fe.gram()
    with torch.no_grad():
        model.membership.c.add_(1e-3)
    with pytest.raises(RuntimeError, match="premises changed since gram"):
        fe.backward()


def _own_math(lib, which: int, x: torch.Tensor) -> torch.Tensor:
    """The kernel's own ``exp`` (which 0) or ``log`` (which 1) of ``x`` (float32 or float64)."""
    x = x.contiguous()
    y = torch.empty_like(x)
    lib.lib.anfis_math(which, int(x.dtype == torch.float32), x.data_ptr(), y.data_ptr(), x.numel())
    return y


def _ulps(got: torch.Tensor, ref: torch.Tensor) -> torch.Tensor:
    """|got - ref| in units of the last place of ``ref`` rounded to ``got``'s type (ref in float64)."""
    finfo = torch.finfo(got.dtype)
    spacing = torch.nextafter(ref.to(got.dtype).abs(), torch.tensor(finfo.max, dtype=got.dtype)).double() \
        - ref.to(got.dtype).abs().double()
    return (got.double() - ref).abs() / spacing


@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
def test_own_exp_and_log_are_within_about_one_ulp_and_keep_ieee_edges(dtype):
    """Both types' exp and log are the kernel's own (inlined, vectorised), over the ranges the
    grades reach: float32 within 1.1 ulp of float64's; float64 at most one ulp from the correctly
    rounded value (numpy's 80-bit long double, rounded to float64); overflow, underflow, inf and
    nan as libm's.  (Measured: float32 exp 1.04, log 0.72 ulp; float64 1 and 1.)"""
    import numpy as np

    lib = _lib()
    g = torch.Generator().manual_seed(0)
    top = 88.0 if dtype == torch.float32 else 709.0
    bottom = -87.0 if dtype == torch.float32 else -708.0  # normal results: the subnormals below
    x = torch.cat([torch.rand(200_000, generator=g, dtype=torch.float64) * (top - bottom) + bottom,
                   torch.rand(100_000, generator=g, dtype=torch.float64) * 2 - 1]).to(dtype)
    q = torch.cat([10 ** (torch.rand(200_000, generator=g, dtype=torch.float64) * 68 - 30),
                   torch.rand(100_000, generator=g, dtype=torch.float64) * 1.5 + 0.5]).to(dtype)
    q = q[q != 1]
    if dtype == torch.float32:
        ref_e, ref_l = torch.exp(x.double()), torch.log(q.double())
    else:  # long double (80-bit x87) carries 11 more bits than float64
        ref_e = torch.from_numpy(np.exp(x.numpy().astype(np.longdouble)).astype(np.float64))
        ref_l = torch.from_numpy(np.log(q.numpy().astype(np.longdouble)).astype(np.float64))
        if np.finfo(np.longdouble).nmant <= 52:
            pytest.skip("no extended long double here for a float64 reference")
    ue, ul = _ulps(_own_math(lib, 0, x), ref_e), _ulps(_own_math(lib, 1, q), ref_l)
    assert float(ue.max()) <= 1.1, float(ue.max())
    assert float(ul.max()) <= 1.1, float(ul.max())
    big = torch.tensor([top + 2, 1e30, float("inf")], dtype=dtype)
    small = torch.tensor([bottom - 100, -1e30, -float("inf")], dtype=dtype)
    assert torch.isinf(_own_math(lib, 0, big)).all()
    assert (_own_math(lib, 0, small) == 0).all()
    assert torch.isnan(_own_math(lib, 0, torch.tensor([float("nan")], dtype=dtype))).all()
    edge = _own_math(lib, 1, torch.tensor([1.0, float("inf"), float("nan")], dtype=dtype))
    assert edge[0] == 0 and torch.isinf(edge[1]) and torch.isnan(edge[2])


@pytest.mark.parametrize("S,D,M", [(3, 3, 2), (2, 2, 3)])
def test_native_equals_the_torch_kernel_in_float32(S, D, M):
    _lib()
    model, x, y = _bank(S, D, M, dtype=torch.float32, n=2000)
    x = _hard_inputs(model, x)
    want = _epoch(model, x, y, False)
    got = _epoch(model, x, y, True)
    for g, w in zip(got, want):
        assert torch.isfinite(g).all()
        assert _rel(g, w) <= 2e-5, _rel(g, w)


def test_fit_on_the_native_kernel_equals_the_torch_kernel_fit(monkeypatch):
    _lib()
    runs = []
    for switch in ("1", "0"):
        monkeypatch.setenv("ANFIS_NATIVE", switch)
        model, x, y = _bank(3, 3, 2, n=400, seed=3)
        runs.append(fit_hybrid(model, x, y, epochs=10, progress=False).train_rmse)
    torch.testing.assert_close(runs[0], runs[1], rtol=1e-10, atol=0)


@pytest.mark.parametrize("dtype", [torch.float64, torch.float32])
def test_native_runs_split_over_threads_give_the_same_bits(dtype):
    """With 2 or 3 threads the C passes run over runs of systems in parallel: every system on its
    own, so the epoch's sums and the whole fit are those of one thread to the bit."""
    _lib()
    runs, before = {}, torch.get_num_threads()
    for threads in (1, 2, 3):
        with torch.no_grad():
            torch.set_num_threads(threads)
            try:
                model, x, y = _bank(5, 3, 2, dtype=dtype, n=700, seed=4)
                x = _hard_inputs(model, x)
                epoch = _epoch(model, x, y, True)
            finally:
                torch.set_num_threads(before)
        model, x, y = _bank(5, 3, 2, dtype=dtype, n=700, seed=5)
        hist = fit_hybrid(model, x, y, epochs=4, progress=False, threads=threads)
        runs[threads] = epoch + [hist.train_rmse] + [p.detach().clone() for p in model.parameters()]
    for threads in (2, 3):
        for a, b in zip(runs[threads], runs[1]):
            assert torch.equal(a, b), threads


def test_banks_outside_the_common_case_stay_on_torch():
    _lib()
    for kw in (dict(mf="gauss"), dict(n_mfs=[2, 3, 2])):
        model = ANFIS(2, 3, kw.pop("n_mfs", 2), dtype=torch.float64, **kw)
        assert not native.supports_native(model)
        x = torch.rand(50, 2, 3, dtype=torch.float64)
        assert FusedEpoch(model, x, torch.rand(50, 2, dtype=torch.float64)).native is None
        with pytest.raises(RuntimeError, match="expected a bank the native kernel covers"):
            FusedEpoch(model, x, torch.rand(50, 2, dtype=torch.float64), native=True)


def _fresh_loader(monkeypatch, cache):
    monkeypatch.setenv("ANFIS_CACHE", str(cache))
    monkeypatch.setattr(native, "_loaded", {})
    monkeypatch.setattr(native, "_reported", set())


def test_env_switch_falls_back_and_says_why(monkeypatch, caplog):
    model, x, y = _bank(2, 3, 2)
    want = _epoch(model, x, y, False)
    monkeypatch.setenv("ANFIS_NATIVE", "0")
    monkeypatch.setattr(native, "_reported", set())
    with caplog.at_level("INFO", logger="anfis_torch.native"):
        got = _epoch(model, x, y, False)  # native=None: the switch wins, the torch kernel runs
        fe = FusedEpoch(model, x, y)
    assert fe.native is None and native.unavailable_reason() == "ANFIS_NATIVE=0"
    assert [r.getMessage() for r in caplog.records].count(
        "anfis_torch: native training kernel off (ANFIS_NATIVE=0); using the torch kernel") == 1
    for g, w in zip(got, want):
        assert torch.equal(g, w)
    with pytest.raises(RuntimeError, match="expected the native kernel for native=True, got none: ANFIS_NATIVE=0"):
        FusedEpoch(model, x, y, native=True)


@pytest.mark.parametrize("kind", ["false", "fails"])
def test_a_failing_compiler_falls_back_and_says_why(monkeypatch, tmp_path, kind):
    model, x, y = _bank(2, 3, 2)
    want = _epoch(model, x, y, False)
    if kind == "false":
        cc, why = "/bin/false", "--version exited with 1"
    else:  # runs, but every build fails
        cc = tmp_path / "fakecc"
        cc.write_text('#!/bin/sh\nif [ "$1" = "--version" ]; then echo fakecc 1.0; exit 0; fi\n'
                      'echo "fakecc: error: cannot build" >&2\nexit 1\n')
        cc.chmod(0o755)
        why = "failed: fakecc: error: cannot build"
    _fresh_loader(monkeypatch, tmp_path / "cache")
    monkeypatch.setenv("CC", str(cc))
    with pytest.warns(RuntimeWarning, match="native training kernel off .*" + why.replace("(", r"\(")):
        fe = FusedEpoch(model, x, y)
    assert fe.native is None
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # said once per process, not per epoch
        got = _epoch(model, x, y, False)
        assert FusedEpoch(model, x, y).native is None
    for g, w in zip(got, want):
        assert torch.equal(g, w)
    leftovers = list((tmp_path / "cache").glob("*")) if (tmp_path / "cache").exists() else []
    assert leftovers == [], leftovers  # no half-built files left behind


def test_cache_builds_once_loads_after_and_rebuilds_a_broken_file(monkeypatch, tmp_path):
    _lib()  # a compiler is here
    _fresh_loader(monkeypatch, tmp_path)
    first = native.load()
    assert first is not None and first.built and first.path.parent == tmp_path
    assert sorted(p.name for p in tmp_path.iterdir()) == [first.path.name]  # no temporary left
    monkeypatch.setattr(native, "_loaded", {})  # as a new process
    again = native.load()
    assert again.path == first.path and not again.built and again.seconds < first.seconds
    # a broken file (a copy cut short): rebuilt.  Put in place by a rename: writing into the file
    # this process has mapped would crash it (the reason the cache only ever renames files in)
    broken = tmp_path / "broken"
    broken.write_bytes(b"not a library")
    os.replace(broken, first.path)
    # (a new process: this one has the old file mapped, and dlopen hands back that one by name)
    code = ("import anfis_torch.native as n; lib = n.load(); "
            "print(lib is not None and lib.built, lib is not None and lib.path)")
    env = dict(os.environ, ANFIS_CACHE=str(tmp_path), ANFIS_NATIVE="1")
    out = subprocess.run([sys.executable, "-c", code], env=env, cwd=REPO, capture_output=True, text=True,
                         timeout=300)
    assert out.stdout.split() == ["True", str(first.path)], out.stdout + out.stderr
    assert sorted(p.name for p in tmp_path.iterdir()) == [first.path.name]


def test_two_processes_building_at_once_both_get_a_whole_library(tmp_path):
    _lib()
    code = ("import anfis_torch.native as n, sys; lib = n.load(); "
            "sys.exit(0 if lib is not None and lib.lib.anfis_native_version() == n.VERSION else 3)")
    env = dict(os.environ, ANFIS_CACHE=str(tmp_path), ANFIS_NATIVE="1")
    procs = [subprocess.Popen([sys.executable, "-c", code], env=env, cwd=REPO, stderr=subprocess.PIPE, text=True)
             for _ in range(2)]
    errs = [p.communicate(timeout=300)[1] for p in procs]
    assert [p.returncode for p in procs] == [0, 0], errs
    names = sorted(p.name for p in tmp_path.iterdir())
    assert len(names) == 1 and names[0].endswith(".so"), names  # one library, no temporaries
