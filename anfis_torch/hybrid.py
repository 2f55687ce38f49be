"""Jang's hybrid learning rule for a batched ANFIS bank (docs/architecture.md, "The core's maths").

One epoch, for all ``S`` systems at once:

1. premises fixed: accumulate the Gram sums of the consequent design matrix
   over the training mini-batches and solve the ridge least squares
   (:mod:`anfis_torch.lse`);
2. consequents fixed: a forward/backward pass over the same data gives the
   training RMSE per system (measured, as in MATLAB, after the LSE and before
   the gradient step) and the full-batch premise gradient;
3. validation RMSE at the same parameters; each system remembers its
   parameters from its own best epoch;
4. premise step (:mod:`anfis_torch.premise`), then MF validity is restored.

Steps 1 and 2 run on the training kernel of :mod:`anfis_torch.fused` where the
bank has one (gbell or gauss MFs: closed-form premise gradients, cache-sized
chunks, no autograd graph), and through autograd otherwise (tri, trap).

:class:`HybridLearner` holds those steps as methods so the Lightning module
drives exactly the same code; :func:`fit_hybrid` is the plain loop.

Data that do not fit in memory stream: :func:`fit_hybrid` also takes a
re-iterable source of ``(x, y)`` chunks, read twice per epoch (Gram sums, then
gradient), so memory is bounded by one chunk whatever ``N``.

Data-parallel: under a ``torch.distributed`` process group each process passes
its own shard (tensors or a chunk source); the input range, the Gram sums, the
SSE with the premise gradient and the validation SSE are all-reduced
(:mod:`anfis_torch.distributed`), so every process solves the same system, takes
the same step, keeps the same best epochs and ends with the same parameters as
one process fitting all the data (to rounding: the sums are added in another
order).
"""

from __future__ import annotations

import math
import sys
import time
import warnings
from dataclasses import dataclass, field
from typing import Dict, Iterable, Iterator, List, Optional, Tuple

import numpy as np
import torch
from torch import Tensor

from . import distributed as dist_utils
from .checks import check_inputs, check_targets
from .fused import FusedEpoch, supports_fused
from .lse import GramAccumulator, LinearSolver, make_solver
from .model import ANFIS
from .premise import PremiseOptimizer, make_premise_optimizer
from .rules import GridRules
from .threads import intra_op_threads, training_threads

__all__ = ["History", "HybridLearner", "fit_hybrid", "iterate_batches"]

Batch = Tuple[Tensor, Tensor]


@dataclass
class History:
    """Per-epoch, per-system training record.

    Attributes:
        train_rmse: ``(E, S)`` training RMSE after each epoch's least squares.
        val_rmse: ``(E, S)`` validation RMSE at the same parameters, or ``None``.
        step_size: ``(E, S)`` premise step size (Jang ``k``) or learning rate used.
        best_epoch: ``(S,)`` epoch whose parameters each system keeps.
        restored: what ``best_epoch`` refers to: ``"val"``, ``"train"`` or ``"last"``.
        seconds: wall time of the fit.
        epoch_seconds: ``(E,)`` wall time of each epoch (least squares, gradient, validation,
            premise step), or ``None`` where the driver does not time epochs.
    """

    train_rmse: Tensor
    val_rmse: Optional[Tensor]
    step_size: Tensor
    best_epoch: Tensor
    restored: str
    seconds: float
    epoch_seconds: Optional[Tensor] = None
    epochs: int = field(init=False)

    def __post_init__(self) -> None:
        self.epochs = int(self.train_rmse.shape[0])

    def to_dict(self) -> Dict[str, object]:
        """Plain lists, for JSON."""
        return {
            "train_rmse": self.train_rmse.tolist(),
            "val_rmse": None if self.val_rmse is None else self.val_rmse.tolist(),
            "step_size": self.step_size.tolist(),
            "best_epoch": self.best_epoch.tolist(),
            "restored": self.restored,
            "seconds": self.seconds,
            "epoch_seconds": None if self.epoch_seconds is None else self.epoch_seconds.tolist(),
        }


def iterate_batches(x: Tensor, y: Tensor, batch_size: Optional[int]) -> Iterator[Batch]:
    """Contiguous mini-batches of ``x (N, ...)`` and ``y (N, S)`` (all at once for ``None``)."""
    n = x.shape[0]
    step = n if batch_size is None or batch_size >= n else int(batch_size)
    for i in range(0, n, step):
        yield x[i:i + step], y[i:i + step]


class HybridLearner:
    """The steps of a hybrid epoch on one :class:`ANFIS` bank.

    Args:
        model: the bank (its premises are updated in place).
        optimizer: a :class:`PremiseOptimizer` over ``model.premise_parameters()``.
        solver: consequent least-squares solver.
        restore: ``"best"`` (each system keeps its best epoch: validation error when
            validation data are given, otherwise training error, like MATLAB's
            ``chkFIS`` / ``fis``) or ``"last"``.
        kernel: run :meth:`accumulate` and :meth:`backward_batch` on the training kernel
            (default ``None``: where the bank has one); ``False``: through autograd.
        distributed: all-reduce the sums over the default ``torch.distributed`` group (each
            process holds a shard of the data); default ``None``: when a group of more than
            one process is initialised.  Every rank must then call the same steps.
    """

    def __init__(self, model: ANFIS, optimizer: PremiseOptimizer, solver: LinearSolver,
                 restore: str = "best", kernel: Optional[bool] = None,
                 distributed: Optional[bool] = None) -> None:
        if restore not in ("best", "last"):
            raise ValueError(f"expected restore 'best' or 'last', got {restore!r}")
        if kernel and not supports_fused(model):
            raise ValueError(f"expected kernel=None or False for mf={model.mf_type!r}, tnorm={model.tnorm!r}, "
                             f"NOT={model.rules.has_not}: only gbell and gauss MFs under the product T-norm, "
                             "without NOT antecedents, have the training kernel")
        self.use_kernel = supports_fused(model) if kernel is None else bool(kernel)
        self.distributed = dist_utils.active() if distributed is None else bool(distributed)
        if self.distributed and not dist_utils.active():
            raise RuntimeError("expected an initialised torch.distributed process group of more than one "
                               "process for distributed=True, got none")
        self.model = model
        self.optimizer = optimizer
        self.solver = solver
        self.restore = restore
        self.train_rmse: List[Tensor] = []
        self.val_rmse: List[Tensor] = []
        self.step_sizes: List[Tensor] = []
        s = model.n_systems
        self.best_error = torch.full((s,), math.inf, dtype=torch.float64,
                                     device=model.input_lower.device)
        self.best_epoch = torch.zeros(s, dtype=torch.long, device=model.input_lower.device)
        self.best_state: Optional[List[Tensor]] = None
        self.selected_on = "train"  # what judged the best epoch: "train" or "val"

    # -- step 1: least squares -------------------------------------------------
    def new_gram(self) -> GramAccumulator:
        m = self.model
        return GramAccumulator(m.n_systems, m.n_consequent_params, device=m.input_lower.device)

    @torch.no_grad()
    def accumulate(self, gram: GramAccumulator, x: Tensor, y: Tensor) -> None:
        """Add one mini-batch ``x (B, D) | (B, S, D)``, ``y (B, S)`` to the Gram sums."""
        if self.use_kernel:
            FusedEpoch(self.model, x, y, keep=False).gram(into=gram)
        else:
            gram.add(self.model.design_matrix_t(x), y)

    def reduce_gram(self, gram: GramAccumulator) -> None:
        """Sum the Gram sums over the ranks (data-parallel; a no-op on one process)."""
        if self.distributed:
            gram.all_reduce_()

    @torch.no_grad()
    def solve(self, gram: GramAccumulator) -> None:
        """Install the least-squares consequents ``theta (S, R, P)`` from the sums."""
        theta = self.solver(gram.ata, gram.aty)  # (S, R*P) float64
        c = self.model.consequent.theta
        c.copy_(theta.reshape(c.shape).to(c.dtype))

    def solve_consequents(self, batches: Iterable[Batch]) -> None:
        gram = self.new_gram()
        for x, y in batches:
            self.accumulate(gram, x, y)
        self.reduce_gram(gram)
        self.solve(gram)

    def streamed_epoch(self, batches: Iterable[Batch]) -> Tuple[Tensor, int]:
        """Steps 1 and 2 reading ``batches`` twice (any size: one chunk in memory at a time):
        Gram sums and solve, then the SSE ``(S,)`` (float64) after the least squares, with
        its premise gradient added to ``p.grad``; returns ``(sse, samples)`` of these batches."""
        self.solve_consequents(batches)
        sse = torch.zeros(self.model.n_systems, dtype=torch.float64, device=self.model.input_lower.device)
        n = 0
        for x, y in batches:
            sse += self.backward_batch(x, y).to(torch.float64)
            n += x.shape[0]
        return sse, n

    @torch.no_grad()
    def reduce_epoch(self, sse: Tensor, n: int, gradients: bool = True) -> Tuple[Tensor, int]:
        """Sum an epoch's SSE ``(S,)``, its sample count and (``gradients``) the premise
        gradients in ``p.grad`` over the ranks, in one collective; returns ``(sse, n)``
        (unchanged on one process)."""
        if not self.distributed:
            return sse, n
        sse = sse.to(torch.float64).clone()
        count = torch.tensor([float(n)], dtype=torch.float64, device=sse.device)
        grads: List[Tensor] = []
        if gradients:
            for p in self.model.premise_parameters():
                if p.grad is None:
                    p.grad = torch.zeros_like(p)
                grads.append(p.grad)
        dist_utils.all_reduce_sum_([sse, count] + grads)
        return sse, int(count.item())

    def kernel_epoch(self, kernel: FusedEpoch) -> Tensor:
        """Steps 1 and 2 on the training kernel: Gram sums, solve, then the SSE ``(S,)``
        after the least squares, with its premise gradient added to ``p.grad``."""
        gram = kernel.gram()
        self.reduce_gram(gram)
        self.solve(gram)
        return kernel.backward()

    def fused_epoch(self, batches: Iterable[Batch]) -> Tensor:
        """Steps 1 and 2 through autograd with one forward pass: the firing strengths do not depend
        on the consequents, so they are computed once (with their graph), feed the
        Gram sums, and after the solve carry the output gradient back to the
        premises.  Returns the training SSE ``(S,)`` after the least squares.
        Memory holds the graph of all ``batches``; use the two-pass methods for
        data that do not fit."""
        m = self.model
        gram = self.new_gram()
        kept = []
        for x, y in batches:
            xt = m._transpose_input(x)  # (S, D, B)
            wbar = m._firing(xt)  # (S, R, B), with graph
            gram.add(m.consequent.design_matrix(wbar.detach(), xt), y)
            kept.append((wbar, xt, y))
        self.reduce_gram(gram)
        self.solve(gram)
        total = torch.zeros(m.n_systems, dtype=torch.float64, device=m.input_lower.device)
        loss = None
        for wbar, xt, y in kept:
            err = m.consequent(wbar, xt).t() - y  # (B, S)
            sse = (err * err).sum(0)  # (S,)
            total += sse.detach().to(torch.float64)
            loss = sse.sum() if loss is None else loss + sse.sum()
        if loss is not None:
            loss.backward()
        return total

    # -- step 2: gradient ---------------------------------------------------------
    def zero_grad(self) -> None:
        for p in self.model.premise_parameters():
            p.grad = None

    def backward_batch(self, x: Tensor, y: Tensor) -> Tensor:
        """Accumulate ``d SSE / d premises`` for a mini-batch; returns its SSE ``(S,)``
        (float64 on the training kernel, the model dtype through autograd)."""
        if self.use_kernel:
            return FusedEpoch(self.model, x, y, keep=False).backward()
        err = self.model(x) - y  # (B, S)
        sse = (err * err).sum(0)  # (S,)
        sse.sum().backward()  # systems are independent: each gets its own gradient
        return sse.detach()

    @torch.no_grad()
    def sse(self, batches: Iterable[Batch]) -> Tuple[Tensor, int]:
        """Sum of squared errors ``(S,)`` and sample count over ``batches``."""
        total = torch.zeros(self.model.n_systems, dtype=torch.float64,
                            device=self.model.input_lower.device)
        n = 0
        for x, y in batches:
            err = (self.model(x) - y).to(torch.float64)
            total += (err * err).sum(0)
            n += x.shape[0]
        return total, n

    # -- steps 3-4: bookkeeping and premise update ---------------------------
    def _state(self) -> List[Tensor]:
        return [p.detach().clone() for p in self.model.premise_parameters()] + \
            [self.model.consequent.theta.detach().clone()]

    @torch.no_grad()
    def record(self, train_rmse: Tensor, val_rmse: Optional[Tensor], select_on_val: bool = True) -> None:
        """Log the epoch's errors ``(S,)`` and keep each system's best parameters, judged
        on the validation error when there is one and ``select_on_val``, else on training."""
        epoch = len(self.train_rmse)
        self.selected_on = "val" if val_rmse is not None and select_on_val else "train"
        self.train_rmse.append(train_rmse.detach().to(torch.float64).cpu())
        if val_rmse is not None:
            self.val_rmse.append(val_rmse.detach().to(torch.float64).cpu())
        self.step_sizes.append(self.optimizer.step_size.detach().to(torch.float64).cpu().clone())
        score = (val_rmse if self.selected_on == "val" else train_rmse).to(self.best_error)
        better = score < self.best_error  # (S,) strict: ties keep the earlier epoch
        if self.best_state is None:
            better = torch.ones_like(better)
        if bool(better.any()):
            current = self._state()
            if self.best_state is None:
                self.best_state = current
            else:
                for best, cur in zip(self.best_state, current):
                    mask = better.view(-1, *([1] * (cur.dim() - 1)))
                    best.copy_(torch.where(mask, cur, best))
            self.best_error = torch.where(better, score, self.best_error)
            self.best_epoch = torch.where(better, torch.full_like(self.best_epoch, epoch),
                                          self.best_epoch)

    def premise_step(self, train_rmse: Tensor) -> None:
        self.optimizer.step(train_rmse)
        self.model.project_()
        self.zero_grad()

    @torch.no_grad()
    def finish(self, batches: Optional[Iterable[Batch]] = None) -> None:
        """Install each system's best parameters (``restore="best"``) or, for
        ``"last"``, re-solve the consequents for the final premises."""
        if self.restore == "best" and self.best_state is not None:
            params = self.model.premise_parameters() + [self.model.consequent.theta]
            for p, best in zip(params, self.best_state):
                p.copy_(best)
        elif self.restore == "last" and batches is not None:
            self.solve_consequents(batches)
            self.best_epoch = torch.full_like(self.best_epoch, max(len(self.train_rmse) - 1, 0))

    def history(self, seconds: float) -> History:
        if not self.train_rmse:
            raise RuntimeError("no epoch was run: expected at least one epoch before history()")
        restored = "last" if self.restore == "last" else self.selected_on
        return History(
            train_rmse=torch.stack(self.train_rmse),
            val_rmse=torch.stack(self.val_rmse) if self.val_rmse else None,
            step_size=torch.stack(self.step_sizes),
            best_epoch=self.best_epoch.cpu().clone(),
            restored=restored,
            seconds=seconds,
        )


def _progress(total: int, enabled: Optional[bool]):
    """A tqdm bar when stderr is a terminal (or when forced), else a no-op."""
    show = sys.stderr.isatty() if enabled is None else enabled
    if not show:
        return None
    from tqdm.auto import tqdm

    return tqdm(total=total, desc="hybrid", unit="epoch", leave=False)


class _ArrayChunks:
    """Contiguous chunks of in-memory ``x (N, ...)``, ``y (N, S)``; re-iterable."""

    def __init__(self, x: Tensor, y: Tensor, batch_size: Optional[int]) -> None:
        self.x, self.y, self.batch_size = x, y, batch_size

    def __iter__(self) -> Iterator[Batch]:
        return iterate_batches(self.x, self.y, self.batch_size)


def _is_source(x) -> bool:
    """Whether ``x`` is a chunk source rather than one array of samples."""
    return not isinstance(x, (Tensor, np.ndarray, list, tuple)) and hasattr(x, "__iter__")


class _CheckedChunks:
    """A chunk source's ``(x, y)`` chunks, checked and converted to the model's dtype and
    device as they come; re-iterable like the source."""

    def __init__(self, source, model: ANFIS, name: str) -> None:
        if iter(source) is source:
            raise TypeError(f"expected {name} to be re-iterable (each epoch reads it twice), got a one-shot "
                            f"iterator ({type(source).__name__}): give a class whose __iter__ starts a new pass")
        self.source, self.model, self.name = source, model, name

    def __iter__(self) -> Iterator[Batch]:
        m = self.model
        ref = m.consequent.theta
        for i, item in enumerate(self.source):
            if not (isinstance(item, (tuple, list)) and len(item) == 2):
                raise TypeError(f"expected chunk {i} of {self.name} as a pair (x, y), got {type(item).__name__}")
            xb = check_inputs(item[0], m, f"{self.name} chunk {i} x", dtype=ref.dtype, device=ref.device)
            yb = check_targets(item[1], xb.shape[0], m.n_systems, f"{self.name} chunk {i} y",
                               dtype=ref.dtype, device=ref.device)
            yield xb, yb


def _input_range(model: ANFIS, batches: Iterable[Batch]) -> Tuple[Tensor, Tensor, int]:
    """Each input's smallest and largest value ``(S, D)`` over ``batches``, and their samples
    (``+inf`` / ``-inf`` where there are none)."""
    ref = model.input_lower
    lo = torch.full(ref.shape, math.inf, dtype=ref.dtype, device=ref.device)
    hi = torch.full(ref.shape, -math.inf, dtype=ref.dtype, device=ref.device)
    n = 0
    for xb, _ in batches:
        xt = model._transpose_input(xb)  # (S, D, B)
        torch.minimum(lo, xt.amin(-1), out=lo)
        torch.maximum(hi, xt.amax(-1), out=hi)
        n += xb.shape[0]
    return lo, hi, n


def fit_hybrid(
    model: ANFIS,
    x,
    y=None,
    *,
    epochs: int = 30,
    optimizer: str | PremiseOptimizer = "adam",
    lr: Optional[float] = None,
    scaled: Optional[bool] = None,
    x_val=None,
    y_val=None,
    batch_size: Optional[int] | str = "auto",
    fused_limit: int = 50_000_000,
    solver: str | LinearSolver = "cholesky",
    ridge: float = 1e-10,
    restore: str = "best",
    error_goal: float = 0.0,
    init: bool = True,
    progress: Optional[bool] = None,
    kernel: Optional[bool] = None,
    threads: Optional[int] = None,
    distributed: Optional[bool] = None,
) -> History:
    """Train ``model`` in place by the hybrid rule and return its :class:`History`.

    Args:
        model: an :class:`ANFIS` bank of ``S`` systems with ``D`` inputs.
        x: ``(N, D)`` shared input or ``(N, S, D)`` one input per system; or a chunk
            source (below), with ``y=None``.
        y: ``(N, S)`` targets (``(N,)`` when ``S == 1``).
        epochs: hybrid epochs (MATLAB ``EpochNumber``).
        optimizer: ``"adam"`` (default), ``"jang"`` or a :class:`PremiseOptimizer`.
        lr: Adam learning rate (default 0.01) or Jang initial step (default 0.01).
        scaled: optimise in range-scaled coordinates (default: Adam yes, Jang no,
            which reproduces MATLAB's raw-unit steps).
        x_val, y_val: optional validation (MATLAB checking) data, same layout (a chunk
            source with ``y_val=None``).
        batch_size: chunk size for streaming the Gram sums and the gradient (the
            result equals the full-batch one: the premise step uses the gradient
            summed over all chunks); ``"auto"`` (default) = chunks that stay in the
            CPU cache (:func:`anfis_torch.fused.default_chunk_size`, 1024 samples
            without the training kernel); ``None`` = all at once.
        fused_limit: when ``N * S * R`` is at most this, what the least squares
            computed is kept for the gradient pass (the training kernel's strengths
            and gradient pieces, or the autograd graph); above it, the gradient pass
            recomputes them chunk by chunk.
        solver: ``"cholesky"``, ``"eigh"``, ``"pooled"`` (ridge toward the pooled linear
            model) or a :class:`LinearSolver`.
        ridge: relative ridge for the built-in solvers.
        restore: ``"best"`` (per system, best validation epoch, or best training
            epoch without validation data) or ``"last"``.
        error_goal: stop once every system's training RMSE is at or below it.
        init: initialise the bank from the data first: MATLAB ``genfis`` grid partition on
            ``x``, or ``genfis2`` / ``genfis3`` clustering of ``[x, y]`` for ``subclust`` / ``fcm``
            banks (:meth:`ANFIS.init_from_data`); ``False`` trains from the bank's own premises.
        progress: show a progress bar (default: when stderr is a terminal).
        kernel: run steps 1-2 on the training kernel of :mod:`anfis_torch.fused`
            (default ``None``: where the bank has one, i.e. gbell or gauss MFs);
            ``False`` uses autograd (the reference the kernel is tested against).
        threads: torch intra-op threads during the fit (restored after); ``None``:
            :func:`anfis_torch.threads.training_threads` (the process setting capped at the
            free cores and at the bank's systems, or 1 thread where OpenMP spins, which
            stalls on a shared machine).
        distributed: data-parallel over the default ``torch.distributed`` process group:
            each process passes its own shard of the data (any sizes, chunk sources
            too), calls ``fit_hybrid`` with the same settings, and gets the parameters
            of one fit on all the shards together, the same on every rank.  Default
            ``None``: when a group of more than one process is initialised.  Ranks that
            disagree on the bank, ``epochs``, ``restore``, ``error_goal``, ``init`` or
            on having validation data get a ``ValueError`` on every rank (no hang).

    Chunk sources (data that do not fit in memory): any re-iterable object whose every
    iteration yields the whole data set as chunks ``(x (B, D) | (B, S, D), y (B, S))``,
    e.g. a class whose ``__iter__`` reads a file block by block (a generator runs only
    once and is refused).  Each epoch reads it twice (Gram sums, then gradient), and
    ``init=True`` once more first (the input range); one chunk is in memory at a time,
    converted to the model's dtype and device as it comes.  The result equals the
    in-memory fit of the same samples (to rounding).  Where the training kernel
    applies, each chunk is split further into cache-sized pieces.
    """
    with intra_op_threads(training_threads(threads, systems=model.n_systems)):
        return _fit_hybrid(model, x, y, epochs=epochs, optimizer=optimizer, lr=lr, scaled=scaled,
                           x_val=x_val, y_val=y_val, batch_size=batch_size, fused_limit=fused_limit,
                           solver=solver, ridge=ridge, restore=restore, error_goal=error_goal, init=init,
                           progress=progress, kernel=kernel, distributed=distributed)


def _fit_hybrid(model: ANFIS, x, y, *, epochs, optimizer, lr, scaled, x_val, y_val, batch_size,
                fused_limit, solver, ridge, restore, error_goal, init, progress, kernel, distributed) -> History:
    """:func:`fit_hybrid` under its thread setting."""
    p0 = model.consequent.theta
    streamed = _is_source(x)
    if streamed:
        if y is not None:
            raise ValueError("expected y=None with a chunk source x (its chunks carry the targets), "
                             f"got y of type {type(y).__name__}")
        source = _CheckedChunks(x, model, "x")
    else:
        if y is None:
            raise ValueError("expected targets y for array inputs x, got None")
        x = check_inputs(x, model, "x", dtype=p0.dtype, device=p0.device)
        y = check_targets(y, x.shape[0], model.n_systems, "y", dtype=p0.dtype, device=p0.device)
    has_val = x_val is not None or y_val is not None
    val_source = None
    if has_val and _is_source(x_val):
        if y_val is not None:
            raise ValueError("expected y_val=None with a chunk source x_val, "
                             f"got y_val of type {type(y_val).__name__}")
        val_source = _CheckedChunks(x_val, model, "x_val")
    elif has_val:
        if x_val is None or y_val is None:
            raise ValueError("expected both x_val and y_val, got only one of them")
        x_val = check_inputs(x_val, model, "x_val", dtype=p0.dtype, device=p0.device)
        y_val = check_targets(y_val, x_val.shape[0], model.n_systems, "y_val",
                              dtype=p0.dtype, device=p0.device)
    if epochs < 1:
        raise ValueError(f"expected epochs >= 1, got {epochs}")
    if batch_size is not None and not isinstance(batch_size, int) and batch_size != "auto":
        raise ValueError(f"expected batch_size an int, None or 'auto', got {batch_size!r}")
    use_dist = dist_utils.active() if distributed is None else bool(distributed)
    if use_dist:
        dist_utils.check_same({"n_systems": model.n_systems, "n_inputs": model.n_inputs, "n_mfs": model.n_mfs,
                               "n_rules": model.n_rules, "consequent parameters": model.n_consequent_params,
                               "epochs": epochs, "restore last": restore == "last", "error_goal": error_goal,
                               "init": bool(init), "validation data": has_val}, "fit_hybrid")
    chunk = 1024 if batch_size == "auto" else batch_size

    def batches() -> Iterable[Batch]:
        return source if streamed else _ArrayChunks(x, y, chunk)

    def val_batches() -> Iterable[Batch]:
        return val_source if val_source is not None else _ArrayChunks(x_val, y_val, chunk)

    n_local = None if streamed else x.shape[0]
    if init:
        if not streamed and not use_dist:
            model.init_from_data(x, y)  # y: only clustering initialisers (subclust, fcm) use it
        else:
            if not isinstance(model.rules, GridRules):
                raise ValueError("expected a grid rule base for init=True of a streamed or data-parallel fit "
                                 "(genfis on a grid needs only each input's range); got "
                                 f"{type(model.rules).__name__}: initialise the model first and pass init=False")
            lo, hi, n_local = _input_range(model, batches())
            if use_dist:
                dist_utils.all_reduce_range_(lo, hi)
            if not bool((lo <= hi).all()):
                raise ValueError("expected training data, got a chunk source with no samples"
                                 + (" on any rank" if use_dist else ""))
            model.init_from_data(torch.stack([lo, hi]))  # (2, S, D): the range is all genfis uses
    if n_local is not None:
        n_total = n_local
        if use_dist:
            count = torch.tensor([float(n_local)], dtype=torch.float64, device=p0.device)
            dist_utils.all_reduce_sum_([count])
            n_total = int(count.item())
        if n_total < model.n_consequent_params:
            warnings.warn(f"{n_total} samples for {model.n_consequent_params} consequent parameters "
                          "per system: the least squares is under-determined and only the ridge "
                          "makes it solvable", stacklevel=3)

    if isinstance(optimizer, str):
        use_scaled = (optimizer == "adam") if scaled is None else scaled
        params = model.premise_parameters()
        span = (model.input_upper - model.input_lower).to(p0.dtype)  # (S, D)
        scales = model.membership.scale_tensors(span)
        kwargs = {"scaled": use_scaled} if optimizer == "jang" else {}
        if optimizer == "adam" and not use_scaled:
            scales = None
        optimizer = make_premise_optimizer(optimizer, params, scales, lr=lr, **kwargs)
    solver = make_solver(solver, ridge, model.consequent.n_params) if isinstance(solver, str) else solver
    learner = HybridLearner(model, optimizer, solver, restore=restore, kernel=kernel, distributed=use_dist)

    bar = _progress(epochs, progress) if dist_utils.rank_and_world()[0] == 0 else None
    start = time.perf_counter()
    fused = not streamed and x.shape[0] * model.n_systems * model.n_rules <= fused_limit
    epoch_kernel = None
    if learner.use_kernel and not streamed:
        epoch_kernel = FusedEpoch(model, x, y, chunk_size=None if batch_size == "auto" else
                                  (x.shape[0] if batch_size is None else batch_size), keep=fused)
    epoch_seconds: List[float] = []
    for _ in range(epochs):
        t_epoch = time.perf_counter()
        learner.zero_grad()
        if epoch_kernel is not None:
            sse, n_seen = learner.kernel_epoch(epoch_kernel), x.shape[0]
        elif fused:
            sse, n_seen = learner.fused_epoch(batches()), x.shape[0]
        else:  # two reads of the chunks: the Gram sums, then the gradient
            sse, n_seen = learner.streamed_epoch(batches())
        sse, n_seen = learner.reduce_epoch(sse, n_seen)
        if n_seen == 0:
            raise ValueError("expected training data, got a chunk source with no samples"
                             + (" on any rank" if use_dist else ""))
        train_rmse = (sse / n_seen).sqrt()
        val_rmse = None
        if has_val:
            vsse, nv = learner.reduce_epoch(*learner.sse(val_batches()), gradients=False)
            if nv == 0:
                raise ValueError("expected validation data, got a chunk source with no samples")
            val_rmse = (vsse / nv).sqrt()
        learner.record(train_rmse, val_rmse)
        if bar is not None:
            bar.update(1)
            bar.set_postfix(train=f"{float(train_rmse.max()):.3g}")
        if float(train_rmse.max()) <= error_goal:
            epoch_seconds.append(time.perf_counter() - t_epoch)
            break
        learner.premise_step(train_rmse)
        epoch_seconds.append(time.perf_counter() - t_epoch)
    learner.finish(batches())
    if bar is not None:
        bar.close()
    hist = learner.history(time.perf_counter() - start)
    hist.epoch_seconds = torch.tensor(epoch_seconds, dtype=torch.float64)
    return hist
