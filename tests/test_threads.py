"""The thread policy of fits (anfis_torch.threads)."""

import subprocess
import sys

import pytest
import torch

from anfis_torch import ANFIS
from anfis_torch.hybrid import fit_hybrid
from anfis_torch import threads
from anfis_torch.threads import free_cores, intra_op_threads, openmp_waits_passively, training_threads


@pytest.mark.parametrize("env,passive", [
    ({}, False),
    ({"OMP_WAIT_POLICY": "passive"}, True),
    ({"OMP_WAIT_POLICY": "ACTIVE"}, False),
    ({"GOMP_SPINCOUNT": "0"}, True),
    ({"GOMP_SPINCOUNT": "300000"}, False),
    ({"OMP_WAIT_POLICY": "ACTIVE", "GOMP_SPINCOUNT": "0"}, False),
])
def test_wait_policy_from_the_environment(env, passive):
    assert openmp_waits_passively(env) is passive


def test_default_threads_leave_busy_cores_alone(monkeypatch):
    monkeypatch.setattr(threads, "_ENV_AT_LOAD", {"OMP_WAIT_POLICY": "PASSIVE"})
    monkeypatch.setattr(threads, "_cores", lambda: 4)
    with intra_op_threads(4):
        for others, want in ((0.0, 4), (1.0, 3), (3.0, 1), (9.0, 1)):
            monkeypatch.setattr(threads, "_runnable_others", lambda o=others: o)
            assert free_cores() == max(1, 4 - int(others)) and training_threads() == want
            # the kernels split an epoch over the systems: no more threads than systems
            assert training_threads(systems=1) == 1 and training_threads(systems=2) == min(2, want)
            assert training_threads(systems=64) == want
        with pytest.raises(ValueError, match="expected systems >= 1 or None, got 0"):
            training_threads(systems=0)
        monkeypatch.setattr(threads, "_ENV_AT_LOAD", {})  # spinning: one thread whatever is free
        monkeypatch.setattr(threads, "_runnable_others", lambda: 0.0)
        assert training_threads() == 1


def test_importing_the_package_first_sets_the_passive_policy():
    code = ("import os, anfis_torch, torch; from anfis_torch.threads import openmp_waits_passively, training_threads; "
            "print(os.environ['OMP_WAIT_POLICY'], openmp_waits_passively(), 1 <= training_threads() <= torch.get_num_threads())")
    env = {k: v for k, v in __import__("os").environ.items() if k not in ("OMP_WAIT_POLICY", "GOMP_SPINCOUNT")}
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env, check=True).stdout.split()
    assert out == ["PASSIVE", "True", "True"]
    # torch first, no variable: OpenMP spins, so fits run on one thread
    code = "import torch, anfis_torch; from anfis_torch.threads import training_threads; print(training_threads())"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env, check=True).stdout.split()
    assert out == ["1"]


def test_requested_threads_win_and_are_restored(monkeypatch):
    from anfis_torch.hybrid import HybridLearner

    before = torch.get_num_threads()
    assert training_threads(3) == 3
    with pytest.raises(ValueError, match="expected threads >= 1 or None, got 0"):
        training_threads(0)
    with intra_op_threads(before + 1):
        assert torch.get_num_threads() == before + 1
    assert torch.get_num_threads() == before
    seen = []
    record = HybridLearner.record
    monkeypatch.setattr(HybridLearner, "record", lambda self, *a, **k: (seen.append(torch.get_num_threads()),
                                                                         record(self, *a, **k)))
    x = torch.rand(50, 2, dtype=torch.float64)
    fit_hybrid(ANFIS(1, 2, 2, dtype=torch.float64), x, x.sum(1, keepdim=True), epochs=2, progress=False,
               threads=before + 1)
    assert seen == [before + 1] * 2 and torch.get_num_threads() == before


def test_a_single_system_fits_on_one_thread_by_default(monkeypatch):
    """threads=None: no more threads than the bank has systems (the kernels split over them)."""
    from anfis_torch.hybrid import HybridLearner

    monkeypatch.setattr(threads, "_ENV_AT_LOAD", {"OMP_WAIT_POLICY": "PASSIVE"})
    monkeypatch.setattr(threads, "free_cores", lambda: 2)
    seen = []
    record = HybridLearner.record
    monkeypatch.setattr(HybridLearner, "record", lambda self, *a, **k: (seen.append(torch.get_num_threads()),
                                                                         record(self, *a, **k)))
    x = torch.rand(50, 2, dtype=torch.float64)
    with intra_op_threads(2):
        fit_hybrid(ANFIS(1, 2, 2, dtype=torch.float64), x, x.sum(1, keepdim=True), epochs=1, progress=False)
        fit_hybrid(ANFIS(3, 2, 2, dtype=torch.float64), x, x.sum(1, keepdim=True).expand(-1, 3), epochs=1,
                   progress=False)
        assert torch.get_num_threads() == 2
    assert seen == [1, 2]
