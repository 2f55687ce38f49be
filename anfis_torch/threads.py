"""Intra-op threads for training, safe on a shared machine.

torch's CPU threads are OpenMP threads (libgomp in the Linux wheels).  By
default an OpenMP thread that reaches the end of a parallel region spins,
waiting for the others, before it sleeps.  When another process keeps a core
busy, one of torch's threads is descheduled; every parallel region then waits
for it while the spinning thread burns its own time slice, until the scheduler
steps in.  A hybrid epoch runs thousands of parallel regions (each chunk's
ops), so on a 2-core machine with one busy neighbour the first 2-thread fit of
the paper's workload took 24 to 81 s instead of 2 s (benchmarks/bench_train.py
``--busy`` measures it).  With ``OMP_WAIT_POLICY=PASSIVE`` a waiting thread
sleeps at once and the other one gets the core: 2 threads are then faster than
1 even beside a busy process.

The policy is read once, when torch loads its OpenMP runtime (``import
torch``).  So:

* importing :mod:`anfis_torch` before torch sets ``OMP_WAIT_POLICY=PASSIVE``
  (unless the variable is already set: the user's choice wins);
* :func:`training_threads` picks the threads of a fit: what the caller asked
  for; with ``None``, 1 thread when OpenMP spins (torch was imported first
  without the variable), because spinning threads can stall every op, and
  otherwise the process setting (``torch.get_num_threads()``) capped at the
  cores that other processes leave free when the fit starts
  (:func:`free_cores`): beside processes that keep every core busy, a second
  thread only adds wake-ups (measured 10 to 20 % slower); and at the bank's number of
  systems, which the kernels split an epoch over (a single system's fit ran 13-32 %
  slower on 2 threads);
* :func:`intra_op_threads` applies a count for the duration of a fit.

Where torch must be imported first, set ``OMP_WAIT_POLICY=PASSIVE`` in the
environment (or ``torch.set_num_threads(1)``).
"""

from __future__ import annotations

import os
import statistics
import sys
import time
from contextlib import contextmanager
from typing import Iterator, Mapping, Optional

__all__ = ["openmp_waits_passively", "free_cores", "training_threads", "intra_op_threads"]

_TORCH_LOADED_FIRST = "torch" in sys.modules
if not _TORCH_LOADED_FIRST:
    os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")
#: the environment as the OpenMP runtime saw it (or will see it) when torch loaded
_ENV_AT_LOAD = {k: os.environ[k] for k in ("OMP_WAIT_POLICY", "GOMP_SPINCOUNT") if k in os.environ}


def openmp_waits_passively(env: Optional[Mapping[str, str]] = None) -> bool:
    """Whether waiting OpenMP threads sleep instead of spinning, given the environment
    the runtime read (default: this process's, as it was when torch loaded)."""
    env = _ENV_AT_LOAD if env is None else env
    policy = env.get("OMP_WAIT_POLICY", "").strip().upper()
    if policy in ("PASSIVE", "ACTIVE"):
        return policy == "PASSIVE"
    spin = env.get("GOMP_SPINCOUNT", "").strip()
    return spin.isdigit() and int(spin) <= 10_000  # a few microseconds of spinning at most


def _cores() -> int:
    try:
        return len(os.sched_getaffinity(0))
    except (AttributeError, OSError):
        return os.cpu_count() or 1


def _runnable_others() -> Optional[float]:
    """Runnable tasks other than this one right now (Linux ``/proc/loadavg``), median of a
    few samples 1 ms apart; ``None`` where that file does not exist."""
    samples = []
    for i in range(5):
        try:
            with open("/proc/loadavg") as fh:
                running = int(fh.read().split()[3].split("/")[0])
        except (OSError, ValueError, IndexError):
            return None
        samples.append(running - 1)  # the reader itself is running
        if i < 4:
            time.sleep(0.001)
    return float(statistics.median(samples))


def free_cores() -> int:
    """Cores that other processes leave free now (at least 1): the cores this process may
    use minus the other runnable tasks (the 1-minute load average where ``/proc/loadavg``
    does not exist)."""
    others = _runnable_others()
    if others is None:
        others = os.getloadavg()[0] if hasattr(os, "getloadavg") else 0.0
    return max(1, _cores() - int(round(others)))


def training_threads(requested: Optional[int] = None, systems: Optional[int] = None) -> int:
    """Intra-op threads for a fit: ``requested`` if given (>= 1); else 1 when OpenMP spins,
    and otherwise ``torch.get_num_threads()`` capped at :func:`free_cores` and at ``systems``
    (the bank's S, where given): the training kernels split an epoch over the systems, and a
    single system's fit gains nothing from a second thread but its wake-ups (measured on the
    paper's data, 10 epochs, 2 cores: S = 1 13 % (native kernel) and 32 % (torch kernel)
    slower on 2 threads, S = 2 the same, S = 21 12-33 % faster)."""
    if requested is not None:
        if int(requested) < 1:
            raise ValueError(f"expected threads >= 1 or None, got {requested}")
        return int(requested)
    if systems is not None and int(systems) < 1:
        raise ValueError(f"expected systems >= 1 or None, got {systems}")
    import torch

    if not openmp_waits_passively():
        return 1
    n = torch.get_num_threads()
    if systems is not None:
        n = min(n, int(systems))
    return n if n == 1 else min(n, free_cores())


@contextmanager
def intra_op_threads(n: int) -> Iterator[int]:
    """Run the block with ``torch.set_num_threads(n)``, then restore the previous count."""
    import torch

    before = torch.get_num_threads()
    if n != before:
        torch.set_num_threads(n)
    try:
        yield n
    finally:
        if torch.get_num_threads() != before:
            torch.set_num_threads(before)
