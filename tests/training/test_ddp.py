"""The Lightning module under ``strategy=ddp``: 2 CPU processes (gloo) against 1 process.

The two processes are started the way ``torchrun`` starts them (``LOCAL_RANK`` set, the
process group made before the trainer), by :func:`anfis_torch.distributed.run_local`, and
each builds the same trainer from ``configs/trainer/ddp.yaml``; the reference is the same
config on one process (``trainer=default``).  Chunks of 140 samples give the ranks
shares of different sizes (``normal``: 4 and 3 chunks) and banks where rank 1 has no
chunk at all (``pp_x_neg``: one chunk), which must still take part in every sum.

The two ranks add their sums in another order than one process does, and the IK bank's
least squares amplifies that rounding: with the default ridge (1e-10) its consequents
(up to ~300 rad/m) move by 3e-6 between two chunkings on *one* process already (its
outputs by 5e-11 rad).  The IK ridge here (1e-5) makes the system well conditioned, so
the parameters must agree to 1e-10 of each tensor's scale and the outputs to 1e-10.
The PP banks fit their smoke data to ~1e-10 m, so Adam barely moves them and their best
epochs are ties decided by rounding: those are compared through the parameters.
``python train.py trainer=ddp`` itself (Lightning's own launcher, rank 0 writes the run)
is the slow test at the end.
"""

import json
import os
import subprocess
import sys
import time
from pathlib import Path

import pytest
import torch
from hydra.utils import instantiate

from anfis_torch.distributed import run_local

from .conftest import compose_train, fit_module

ROOT = Path(__file__).resolve().parents[2]
# (data.pp_reversed=false: one PP bank then has a single chunk, which rank 1 goes without; the four
# objects alone, data.extra_objects=0: the shares below are sized on their data, and with the smoke
# run's extra object the IK bank's consequents of 2 ranks and of 1 part by 1.02e-10 of their scale,
# the Gram sums' order of rounding, against the 1e-10 checked)
CHUNK = 140
OVERRIDES = ["experiment=smoke", f"data.chunk={CHUNK}", "logger=none", "trainer.max_epochs=4", "model.ridge=1e-5",
             "data.pp_reversed=false", "data.extra_objects=0"]


def _check_shares(cache):
    """The smoke data give the ranks shares of different sizes, and rank 1 no chunk of one bank."""
    dm = instantiate(compose_train(OVERRIDES + [f"run_dir={cache}", f"data.cache_dir={cache}"]).data)
    dm.setup("fit")
    n = {k: -(-len(x) // CHUNK) for k, (x, _) in dm.arrays["train"].items()}  # chunks per bank
    assert n["normal"] % 2 == 1 and n["pp_x_neg"] == 1, n  # uneven shares; rank 1 without a chunk


@pytest.mark.filterwarnings("ignore:You called `self.log")
def test_ddp_two_processes_equal_one_process(tmp_path, smoke_cache):
    cache = smoke_cache
    _check_shares(cache)
    t = time.perf_counter()
    ranks = run_local(fit_module, 2, OVERRIDES + ["trainer=ddp"], tmp_path / "ddp", cache, timeout=120.0)
    seconds = time.perf_counter() - t
    ref_states, ref_hist, ref_out, ref_world = fit_module(OVERRIDES, tmp_path / "one", cache)
    assert ref_world == 1 and [r[3] for r in ranks] == [2, 2]
    (s0, h0, o0, _), (s1, h1, _, _) = ranks
    from anfis_torch.training.datamodule import BANK_NAMES

    assert set(s0) == set(ref_states) == set(BANK_NAMES)
    for bank, ref in ref_states.items():
        for name, want in ref.items():
            assert torch.equal(s0[bank][name], s1[bank][name]), (bank, name)  # the ranks agree bit for bit
            scale = float(want.abs().max()) or 1.0
            torch.testing.assert_close(s0[bank][name], want, rtol=0, atol=1e-10 * scale, msg=f"{bank}.{name}")
        torch.testing.assert_close(o0[bank], ref_out[bank], rtol=0, atol=1e-10, msg=f"{bank} outputs")
        (tr, va, be), (tr1, va1, be1) = h0[bank], h1[bank]
        torch.testing.assert_close(tr, ref_hist[bank][0], rtol=0, atol=1e-10)
        if ref_hist[bank][1] is None:  # a bank without validation samples (smoke data: pp_y_*)
            assert va is None and va1 is None, bank
        else:
            torch.testing.assert_close(va, ref_hist[bank][1], rtol=0, atol=1e-10)
            assert torch.equal(va, va1), bank
        assert torch.equal(tr, tr1) and torch.equal(be, be1), bank
    assert torch.equal(h0["ik"][2], ref_hist["ik"][2])
    assert seconds < 60, f"the 2-process Lightning fit took {seconds:.0f} s"


@pytest.mark.slow
def test_train_py_with_trainer_ddp_writes_one_run(tmp_path, smoke_cache):
    """``python train.py trainer=ddp``: Lightning starts the second process; rank 0 alone writes the run."""
    out = tmp_path / "out"
    env = {**os.environ, "PYTHONPATH": str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", "")}
    proc = subprocess.run([sys.executable, str(ROOT / "train.py"), "trainer=ddp", *OVERRIDES, "physics.enabled=false",
                           f"hydra.run.dir={out}", f"data.cache_dir={smoke_cache}"],
                          cwd=tmp_path, env=env, capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert "sync_dist" not in proc.stderr  # the metrics are reduced already: no advice to reduce them again
    report = json.loads((out / "report.json").read_text())
    assert (out / "planner.pt").exists() and report["train_seconds"] > 0
    assert proc.stdout.count("IK mean MSE") == 1  # one report, from rank 0
    ckpt = torch.load(out / "checkpoints" / "last.ckpt", weights_only=False)  # whole: rank 1 never wrote it
    assert ckpt["hybrid_restored"] and set(ckpt["hybrid"]) == set(report["best_epoch"])
