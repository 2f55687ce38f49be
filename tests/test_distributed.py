"""Data-parallel hybrid learning: 2 processes (gloo on the loopback) against 1 process.

One spawn of two processes runs every case (starting them costs seconds on a
loaded 2-core machine); the same worker on one process is the reference.  The
sums are added in another order on two ranks, so the results agree to rounding,
amplified by the conditioning of the least squares: inputs in [-1, 1] keep the
Gram matrices of ``[x, 1]`` well conditioned (with offsets like the fingertips'
the consequents move by 1e-9 between any two chunkings, on one process too).
"""

import time

import pytest
import torch

from anfis_torch import ANFIS
from anfis_torch.distributed import DistributedRunError, run_local
from anfis_torch.hybrid import _ArrayChunks as _Chunks, fit_hybrid  # stands in for a file read in blocks

N, NV, S, D, M = 900, 300, 3, 2, 3

#: name -> fit_hybrid settings of one case
CASES = {
    "kernel adam, validation": dict(mf="gbell", optimizer="adam", lr=0.05, batch_size=128, val=True),
    "kernel jang, restore last": dict(mf="gauss", optimizer="jang", scaled=True, restore="last"),
    "autograd (trap), streamed": dict(mf="trap", optimizer="adam", lr=0.05, streamed=True, val=True),
    "kernel, streamed, shared input": dict(mf="gbell", optimizer="adam", lr=0.05, streamed=True, shared=True),
}


def _data(n, seed, shared=False):
    g = torch.Generator().manual_seed(seed)
    x = torch.rand(n, S, D, generator=g, dtype=torch.float64) * 2 - 1
    if shared:
        x = x[:, :1].expand(n, S, D)  # one input for every system
    w = torch.tensor([[2.0, -1.5], [0.5, 3.0], [-2.5, 1.0]], dtype=torch.float64)  # (S, D)
    y = torch.sin((x * w).sum(-1)) + 0.3 * x[..., 0] ** 2  # (N, S)
    return (x[:, 0] if shared else x), y  # x (N, D) shared or (N, S, D)


def _shard(t, rank, world):
    n = t.shape[0]
    return t[n * rank // world:n * (rank + 1) // world]


def _fit_cases(rank: int, world: int):
    """Every case on this rank's shard: ``{case: (parameters, train_rmse, val_rmse, best_epoch)}``;
    plus what a mismatch of settings between the ranks raises."""
    out = {}
    for name, case in CASES.items():
        case = dict(case)
        streamed, val, shared = case.pop("streamed", False), case.pop("val", False), case.pop("shared", False)
        mf = case.pop("mf")
        x, y = _data(N, 0, shared)
        xv, yv = _data(NV, 1, shared)
        x, y, xv, yv = (_shard(t, rank, world) for t in (x, y, xv, yv))
        model = ANFIS(S, D, M, mf=mf, dtype=torch.float64)
        kw = dict(epochs=6, progress=False, threads=1, **case)
        if val:
            kw.update(x_val=_Chunks(xv, yv, 70), y_val=None) if streamed else kw.update(x_val=xv, y_val=yv)
        h = fit_hybrid(model, _Chunks(x, y, 101), **kw) if streamed else fit_hybrid(model, x, y, **kw)
        out[name] = ({k: v.clone() for k, v in model.state_dict().items()}, h.train_rmse, h.val_rmse,
                     h.best_epoch)
    if world > 1:
        x, y = _data(N, 0)
        try:
            fit_hybrid(ANFIS(S, D, M, dtype=torch.float64), _shard(x, rank, world), _shard(y, rank, world),
                       epochs=3 + rank, progress=False, threads=1)
            out["mismatch"] = "no error"
        except ValueError as exc:
            out["mismatch"] = str(exc)
    return out


def _raise_on_rank_1():
    import torch.distributed as dist

    if dist.get_rank() == 1:
        raise KeyError("deliberate failure on rank 1")
    dist.barrier()


def _rank_1_hangs():
    import torch.distributed as dist

    if dist.get_rank() == 1:
        time.sleep(120)
    dist.barrier()


def test_two_processes_equal_one_process():
    t = time.perf_counter()
    ranks = run_local(_fit_cases_rank, 2, timeout=120.0)
    seconds = time.perf_counter() - t
    ref = _fit_cases(0, 1)
    for name in CASES:
        (p0, tr0, va0, be0), (p1, tr1, va1, be1) = ranks[0][name], ranks[1][name]
        pr, trr, var, ber = ref[name]
        for k in pr:  # every rank holds the same parameters, bit for bit ...
            assert torch.equal(p0[k], p1[k]), (name, k)
            # ... and they are those of one process fitting all the data, to rounding
            scale = float(pr[k].abs().max()) or 1.0  # 1e-10 of the tensor's largest entry (consequents ~10-100)
            diff = float((p0[k] - pr[k]).abs().max())
            assert diff <= 1e-10 * scale, f"{name}: {k} differs by {diff:.2e} (scale {scale:.2e})"
        torch.testing.assert_close(tr0, trr, rtol=0, atol=1e-10)
        assert torch.equal(tr0, tr1) and torch.equal(be0, be1) and torch.equal(be0, ber), name
        if var is not None:
            torch.testing.assert_close(va0, var, rtol=0, atol=1e-10)
            assert torch.equal(va0, va1), name
    for r in (0, 1):
        assert "expected every one of the 2 ranks to run the same fit_hybrid, got epochs from 3 to 4" \
            in ranks[r]["mismatch"]
    assert seconds < 60, f"the 2-process run took {seconds:.0f} s"


def _fit_cases_rank():
    import torch.distributed as dist

    return _fit_cases(dist.get_rank(), dist.get_world_size())


def test_a_failing_rank_is_named_with_its_traceback():
    with pytest.raises(DistributedRunError, match=r"rank 1 of 2 raised:(.|\n)*deliberate failure on rank 1"):
        run_local(_raise_on_rank_1, 2, timeout=180.0)  # returns at rank 1's error; the deadline is for a loaded machine


@pytest.mark.slow
def test_a_rank_that_does_not_answer_times_out_with_a_message():
    t = time.perf_counter()
    with pytest.raises(DistributedRunError, match=r"ranks \[.*\] of 2 gave no result within 20 s"):
        run_local(_rank_1_hangs, 2, timeout=20.0)
    assert time.perf_counter() - t < 45


def test_the_rank_that_failed_for_itself_is_named_first():
    """Rank 0's report (its peer went away) can reach the parent before rank 1's own error."""
    import queue as queue_mod

    from anfis_torch.distributed import _first_cause

    class _Dead:
        def is_alive(self):
            return False

    reports = queue_mod.Queue()
    reports.put((1, "error", "Traceback ...\nKeyError: 'deliberate failure on rank 1'\n"))
    err = _first_cause(2, {0: "Traceback ...\nRuntimeError: [gloo] Connection closed by peer [127.0.0.1]:1\n"},
                       reports, [_Dead(), _Dead()], {}, grace=2.0)
    msg = str(err)
    assert msg.startswith("rank 1 of 2 raised:\nTraceback ...\nKeyError: 'deliberate failure on rank 1'")
    assert "(rank 0 raised too: RuntimeError: [gloo] Connection closed by peer" in msg
