"""The hybrid epoch without autograd: cache-sized chunks, closed-form premise gradients.

For banks whose MFs never vanish (gbell, gauss: ``membership.n_grad_terms > 0``)
under the product T-norm, on a grid or a scatter rule base without ``NOT``
(``rules.supports_kernel()``), an epoch is two passes over the training data,
split once per fit into chunks small enough to stay in the CPU caches:

1. per chunk: the grades (a grid) or log grades (a scatter base) and the pieces
   of their gradient
   (:meth:`~anfis_torch.membership.MembershipFunction.training_grades`), the
   normalised strengths (``rules.normalized_strengths``),
   the design rows ``wbar_r [x, 1]`` and their Gram sums; then the caller solves
   the least squares;
2. per chunk: rule outputs ``f`` and errors ``e = yhat - y``, then
   ``d SSE / d log w_r = 2 e wbar_r (f_r - yhat)`` (the normalisation's backward
   in closed form), ``d SSE / d log mu`` (``rules.grade_sensitivity``)
   and one batched product with the gradient pieces, which
   :meth:`~anfis_torch.membership.MembershipFunction.premise_grads` turns into
   the premise gradients.

The result is the autograd gradient of the same SSE (the tests compare them),
in about a third of the memory passes, and without an autograd graph.

Memory.  Nothing of the size of the data set is allocated per epoch: what pass 1
hands to pass 2 (``wbar`` and the gradient pieces) lives in buffers allocated
once per fit, and the design matrix exists one chunk at a time.  Large
allocations repeated every epoch are fresh pages from the kernel each time;
on a shared two-core VM those page faults, taken by two threads at once, made
the first epochs of a fit take seconds each.

Centred basis.  Fingertip inputs sit far from the origin (0.05 to 0.11 m), so
the regressors ``[x, 1]`` are nearly collinear and ``A^T A`` is ill conditioned.
The rows are formed as ``wbar_r [(x - mid) / half, 1]``, with ``mid`` and
``half`` the midpoint and half-width of each input's training range, and the
sums are mapped back exactly (``A = A' T``, so ``A^T A = T^T A'^T A' T``; applied to the
distinct pair sums, :func:`pair_basis`) before the solve: solvers and ridge see the
sums of the regressors ``[x, 1]``.
With well-conditioned rows a float32 model forms each chunk's Gram product in
float32 (the float64 copy of the design matrix is gone) and accumulates the
chunks in float64; a float64 model works in float64 throughout.

Rule bases.  The MF supplies :meth:`training_grades` / :meth:`premise_grads`, the
rule base (:class:`~anfis_torch.rules.RuleBase`) ``normalized_strengths``,
``strength_pairs``, ``pair_index`` and ``grade_sensitivity``; nothing here assumes
more of a rule base than those.  A grid normalises each input's grades and
factors the strength pairs over the inputs; a scatter base (rule ``r`` owns
MF ``r`` of every input) sums log grades, normalises by a softmax over its
active rules, forms its ``R (R + 1) / 2`` strength pairs directly, and its
``d yhat / d log mu[d, r]`` is rule ``r``'s alone; with Gaussian MFs (MATLAB's
genfis2/genfis3) a rule's log strength is a quadratic form of the inputs, so
:class:`GaussScatter` forms the strengths and the premise sums as matrix
products, without grades or pieces per MF and sample.  Tri/trap MFs, the ``min``
T-norm and ``NOT`` antecedents train through autograd instead.  Both
results are sums over samples, so data-parallel ranks can all-reduce them: the
Gram sums (``GramAccumulator.all_reduce_``, as the caller does before the solve)
and the premise-gradient sums (``sums`` in :meth:`FusedEpoch.backward`, before
:meth:`premise_grads`, which is linear).
"""

from __future__ import annotations

import os
import threading
from concurrent.futures import ThreadPoolExecutor
from typing import List, Optional, Sequence, Tuple

import torch
from torch import Tensor

from . import native as native_lib
from .lse import GramAccumulator
from .membership import GaussMF
from .model import ANFIS
from .rules import ScatterRules, symmetric_pairs

__all__ = ["supports_fused", "default_chunk_size", "regressor_basis", "pair_basis", "gram_index", "GaussScatter", "FusedEpoch"]

_pool_lock = threading.Lock()
#: (pool, its size, the pid that made it): a forked child has the parent's pool object but
#: none of its threads, so it makes its own
_pool: List[Optional[Tuple[ThreadPoolExecutor, int, int]]] = [None]


def _native_pool() -> ThreadPoolExecutor:
    """The threads that run the native kernel's other parts (one pool per process, grown on demand)."""
    with _pool_lock:
        want = max(1, torch.get_num_threads() - 1)
        cur = _pool[0]
        if cur is None or cur[2] != os.getpid() or cur[1] < want:
            if cur is not None and cur[2] == os.getpid():
                cur[0].shutdown(wait=False)
            _pool[0] = (ThreadPoolExecutor(max_workers=want, thread_name_prefix="anfis-native"), want, os.getpid())
        return _pool[0][0]


def _native_call(fn, sizes: Sequence[int], per_system: Sequence[Optional[Tensor]], mask: int,
                 tail: Sequence[Optional[Tensor]]) -> int:
    """One native pass over all S systems, split into ``torch.get_num_threads()`` runs of systems.

    The C passes treat every system on its own (its own sums, its own blocks), so a run over
    systems ``s0 .. s1`` is the same arithmetic as that part of one run over all: the results are
    the same to the bit.  ctypes releases the GIL for the call, so the runs proceed in parallel,
    each in its own thread (the caller's thread takes the first).

    Args:
        fn: the C function; sizes: ``(S, D, M, P, N)``; per_system: tensors whose first dimension
            is S (contiguous), passed before ``mask``; tail: the same after it; ``None``: NULL.

    Returns:
        0, or the first nonzero return code of a run.
    """
    n_sys = int(sizes[0])
    parts = max(1, min(torch.get_num_threads(), n_sys))
    bounds = [n_sys * i // parts for i in range(parts + 1)]

    def ptr(t: Optional[Tensor], s0: int) -> Optional[int]:
        return None if t is None else t.data_ptr() + s0 * t.stride(0) * t.element_size()

    def run(i: int) -> int:
        s0, s1 = bounds[i], bounds[i + 1]
        return fn(s1 - s0, *sizes[1:], *(ptr(t, s0) for t in per_system), mask, *(ptr(t, s0) for t in tail))

    if parts == 1:
        return run(0)
    futures = [_native_pool().submit(run, i) for i in range(1, parts)]
    codes = [run(0)] + [f.result() for f in futures]
    return next((c for c in codes if c != 0), 0)

#: bytes of one chunk's largest working tensor.  Smaller chunks stay in L2 but pay the
#: per-op overhead more often; on a 2-core Xeon (1 MiB L2) 2 to 4 MiB measured fastest.
CHUNK_BYTES = 4 * 1024 * 1024


def supports_fused(model: ANFIS) -> bool:
    """Whether ``model`` has the closed-form training kernel: gbell or gauss MFs, product
    T-norm, a grid or a scatter base without ``NOT`` antecedents."""
    return model.membership.n_grad_terms > 0 and model.rules.supports_kernel()


def default_chunk_size(model: ANFIS, n: int) -> int:
    """Samples per chunk so that the chunk's largest tensor (strength pairs ``(S, U, B)``
    or gradient pieces ``(S, D, M, K, B)``) stays near :data:`CHUNK_BYTES`."""
    el = model.consequent.theta.element_size()
    pieces = 2 * model.n_inputs if _gauss_scatter(model) else \
        model.n_inputs * model.n_mfs * model.membership.n_grad_terms  # (GaussScatter: [x'^2, x'] only)
    per_sample = model.n_systems * max(model.rules.n_strength_pairs, model.n_rules, pieces)
    return max(32, min(n, CHUNK_BYTES // (per_sample * el)))


def _centring(model: ANFIS) -> Tuple[Tensor, Tensor]:
    """Midpoint and half-width of each input's range, ``(S, D)`` each (width 1 where empty)."""
    lo, hi = model.input_lower, model.input_upper
    half = (hi - lo) / 2
    return (lo + hi) / 2, torch.where(half > 0, half, torch.ones_like(half))


def _rule_basis(model: ANFIS) -> Tensor:
    """``(S, P, P)``: the block of :func:`regressor_basis` (the same for every rule)."""
    mid, half = _centring(model)
    s, d = mid.shape
    p = model.consequent.n_params
    block = torch.eye(p, dtype=mid.dtype, device=mid.device).repeat(s, 1, 1)  # (S, P, P)
    if model.order == 1:
        block[:, range(d), range(d)] = half
        block[:, d, :d] = mid
    return block


def regressor_basis(model: ANFIS) -> Tensor:
    """``T (S, R*P, R*P)`` with design rows ``a = a' T``, where ``a'`` are the rows of the
    centred regressors ``[(x - mid) / half, 1]`` (block diagonal, one ``(P, P)`` block per rule)."""
    block = _rule_basis(model)  # (S, P, P)
    s = block.shape[0]
    eye_r = torch.eye(model.n_rules, dtype=block.dtype, device=block.device)
    k = model.n_consequent_params
    return torch.einsum("rt,spq->srptq", eye_r, block).reshape(s, k, k)


def pair_basis(model: ANFIS) -> Tensor:
    """``L (S, NP, NP)``, ``NP = P (P + 1) / 2 + P``: the pair sums of the centred regressors
    ``x'`` (``x'_p x'_q`` for ``p <= q``, then ``x'_p y``) times ``L`` are those of the plain
    regressors ``x = x' B`` (``B`` the block of :func:`regressor_basis`): ``x_p x_q = sum_ab
    x'_a x'_b B_ap B_bq`` and ``x_p y = sum_a x'_a y B_ap``.  The same linear map as
    ``T^T (.) T`` on the Gram matrix, applied to the ``U x NP`` distinct sums before the gather
    instead of the ``RP x RP`` matrix after it (float64)."""
    return _pair_map(_rule_basis(model).to(torch.float64))


def _pair_map(block: Tensor) -> Tensor:
    """:func:`pair_basis` from the block ``B (S, P, P)`` (float64)."""
    p = block.shape[-1]
    first, second, _ = symmetric_pairs(p)  # (NR,): the pairs a <= b, and p <= q
    ba, bb = block[:, first], block[:, second]  # (S, NR, P): rows B_a., B_b. of each pair
    # L[(a, b), (p, q)] = B_ap B_bq + B_bp B_aq for a < b, B_ap B_aq for a = b
    lr = ba[:, :, first] * bb[:, :, second] + bb[:, :, first] * ba[:, :, second]  # (S, NR, NR)
    lr = torch.where((first == second)[None, :, None], lr / 2, lr)
    nr = first.numel()
    out = torch.zeros(block.shape[0], nr + p, nr + p, dtype=torch.float64, device=block.device)
    out[:, :nr, :nr] = lr
    out[:, nr:, nr:] = block  # L_y[a, p] = B_ap
    return out


def _basis_maps(model: ANFIS) -> Tuple[Tensor, Tensor]:
    """What the epoch maps between the centred and the plain regressors with (float64): the pair
    sums' map ``L (S, NP, NP)`` (:func:`pair_basis`) and ``B^T (S, P, P)``, which takes each rule's
    consequents to the centred basis (``theta'_r = theta_r B^T`` as rows)."""
    block = _rule_basis(model).to(torch.float64)  # (S, P, P): B
    return _pair_map(block), block.transpose(1, 2).contiguous()


def gram_index(model: ANFIS) -> Tensor:
    """``(R*P, R*P)`` positions in the flattened ``(U, P (P + 1) / 2)`` pair sums of every Gram
    entry: entry ``(r P + p, r' P + q)`` is the sum of ``wbar_r wbar_r' x_p x_q``."""
    _, _, reg_pair = symmetric_pairs(model.consequent.n_params)  # (P, P)
    n_reg = reg_pair.max().item() + 1
    rule_pair = model.rules.pair_index.cpu()  # (R, R)
    idx = rule_pair[:, None, :, None] * n_reg + reg_pair[None, :, None, :]  # (R, P, R, P)
    k = model.n_consequent_params
    return idx.reshape(k, k).to(model.input_lower.device)


class GaussScatter:
    """Gaussian MFs on a scatter base: strengths and premise sums as matrix products.

    Rule ``r`` owns one Gaussian per input, so its log strength is a quadratic form in
    the inputs: with centred inputs ``x' = (x - mid) / half``, ``c' = (c - mid) / half``,
    ``q = (half / sigma)^2`` and ``u[d, r]`` whether the rule uses input ``d``,

        log w_r = -1/2 sum_d u q (x'_d - c'_rd)^2 = -1/2 (W_r . [x'^2, x'] + C_r),

    ``W_r = [u q, -2 u q c']``, ``C_r = sum_d u q c'^2``: one ``(R, 2D) @ (2D, B)`` product per
    chunk instead of ``D R`` grades and gradient pieces per sample.  Pass 2 needs only
    ``G = sum_b g [x'^2, x']`` and ``G0 = sum_b g`` of ``g = d SSE / d log w`` (one more
    product): the MF's pieces ``sum_b g t^2 = u q (G2 - 2 c' G1 + c'^2 G0)`` and
    ``sum_b g t = u sqrt(q) (G1 - c' G0)``, ``t = (x - c) / sigma``.  Both are formed in
    float64 whatever the model's dtype (the expansion cancels where ``|x' - c'|`` is small
    beside ``|x'|``); the inputs are centred on their training range, so at most a few
    digits go.

    Args:
        model: a bank with :class:`~anfis_torch.membership.GaussMF` MFs on a
            :class:`~anfis_torch.rules.ScatterRules` base.
        mid, half: ``(S, D)`` centre and half-width of each input's range.
    """

    def __init__(self, model: ANFIS, mid: Tensor, half: Tensor) -> None:
        self.model = model
        self.mid = mid.to(torch.float64).unsqueeze(-1)  # (S, D, 1)
        self.half = half.to(torch.float64).unsqueeze(-1)
        self.used = model.rules.used.to(torch.float64)  # (D, R, 1) -> broadcast as (D, R)
        self.form: Optional[Tuple[Tensor, Tensor, Tensor, Tensor]] = None

    def inputs(self, xt: Tensor) -> Tensor:
        """``[x'^2; x']`` of one chunk: ``xt (S, D, B) -> (S, 2D, B)`` float64."""
        xc = (xt.to(torch.float64) - self.mid) / self.half  # (S, D, B)
        return torch.cat([xc * xc, xc], 1)

    def update(self) -> None:
        """Read the premises (once per pass 1): ``W (S, R, 2D)``, ``C (S, R, 1)`` and, for pass 2,
        ``c' (S, D, R)`` and ``u q (S, D, R)``."""
        mf = self.model.membership
        c = (mf.c.detach().to(torch.float64) - self.mid) / self.half  # (S, D, R)
        q = (self.half / mf.sigma.detach().to(torch.float64)) ** 2  # (S, D, R)
        uq = q * self.used[..., 0]  # (S, D, R)
        w = torch.cat([uq, -2.0 * uq * c], 1).transpose(1, 2).contiguous()  # (S, R, 2D)
        const = (uq * c * c).sum(1).unsqueeze(-1)  # (S, R, 1)
        self.form = (w, const, c, uq)

    def log_strengths(self, xq: Tensor) -> Tensor:
        """``log w (S, R, B)`` (float64) from ``xq (S, 2D, B)``, :meth:`inputs` of a chunk."""
        w, const, _, _ = self.form
        return torch.baddbmm(const, w, xq, beta=1.0, alpha=1.0).mul_(-0.5)

    def premise_sums(self, g_sums: Tensor, g0: Tensor) -> Tensor:
        """The MF's ``sums (S, D, R, 2)`` from ``G = sum_b g [x'^2, x'] (S, R, 2D)`` and ``G0 (S, R)``."""
        _, _, c, uq = self.form
        d = c.shape[1]
        g2, g1 = g_sums[..., :d].transpose(1, 2), g_sums[..., d:].transpose(1, 2)  # (S, D, R) each
        g0 = g0.unsqueeze(1)  # (S, 1, R)
        return torch.stack([uq * (g2 - 2.0 * c * g1 + c * c * g0), uq.sqrt() * (g1 - c * g0)], -1)


def _gauss_scatter(model: ANFIS) -> bool:
    return isinstance(model.membership, GaussMF) and isinstance(model.rules, ScatterRules)


class FusedEpoch:
    """The data of one fit in the kernel's layout, and the two passes of an epoch.

    Args:
        model: a bank with :func:`supports_fused`; its input ranges (``input_lower/upper``)
            fix the centred basis for the whole fit.
        x: ``(N, D)`` or ``(N, S, D)`` inputs, y: ``(N, S)`` targets, in the model's dtype
            and device (as :func:`~anfis_torch.hybrid.fit_hybrid` checks them).
        chunk_size: samples per chunk (default :func:`default_chunk_size`).
        keep: carry ``wbar`` and the gradient pieces from pass 1 to pass 2 in buffers
            (about ``N * S * (R + D*M*K)`` numbers); ``False`` recomputes them in pass 2.
            (The native kernel keeps ``log t^2`` and the grades, ``2 N S D M`` numbers, and
            recomputes the rest.)
        native: run both passes in C (:mod:`anfis_torch.native`): default ``None`` where
            the bank qualifies (:func:`~anfis_torch.native.supports_native`) and the library
            builds or loads (else the torch kernel, the reason logged once); ``False``: the
            torch kernel; ``True``: the C kernel or a ``RuntimeError`` saying why not.
            :attr:`native` holds the library in use (``None``: the torch kernel).

    Use: ``gram = fe.gram()``, solve (install ``theta``), then ``sse = fe.backward()``,
    which adds ``d SSE / d p`` to ``p.grad`` of every premise parameter.

    The Gram sums are formed without the design matrix: entry ``(r P + p, r' P + q)``
    is ``sum_b (wbar_r wbar_r')(x_p x_q)``, one matrix product per chunk of the distinct
    strength pairs ``(S, U, B)`` (:meth:`GridRules.strength_pairs`) with the distinct
    regressor pairs ``(S, B, P (P + 1) / 2)`` (fixed for the fit; ``x'_p y`` rides along
    as ``P`` more columns, since ``sum_r' wbar_r' = 1`` gives ``A^T y`` from the same
    product), then one gather per epoch (:func:`gram_index`).  For the paper's banks
    (D = 3, M = 2) that is 27 x 14 sums per sample instead of 32 x 33.
    """

    def __init__(self, model: ANFIS, x: Tensor, y: Tensor, chunk_size: Optional[int] = None,
                 keep: bool = True, native: Optional[bool] = None) -> None:
        if not supports_fused(model):
            raise ValueError("expected a bank with gbell or gauss MFs, the product T-norm and no NOT antecedents, "
                             f"got mf={model.mf_type!r}, tnorm={model.tnorm!r}, NOT={model.rules.has_not}")
        self.model = model
        self.keep = keep
        self._kept_versions: Optional[List[int]] = None  # premise versions pass 1 saw (keep=True)
        self.native: Optional[native_lib.NativeLibrary] = None
        if native is not False:
            if native_lib.supports_native(model):
                self.native = native_lib.load()
                if self.native is None and native:
                    raise RuntimeError(f"expected the native kernel for native=True, got none: "
                                       f"{native_lib.unavailable_reason()}")
            elif native:
                raise RuntimeError("expected a bank the native kernel covers for native=True (gbell MFs on a "
                                   "full grid with one MF count, product T-norm, order 0 or 1, float32/float64 "
                                   f"on the CPU), got mf={model.mf_type!r}, rules={type(model.rules).__name__}, "
                                   f"order={model.order}, {model.consequent.theta.dtype} on "
                                   f"{model.consequent.theta.device}")
        if self.native is not None:
            self._init_native(x, y)
            return
        n = x.shape[0]
        bc = default_chunk_size(model, n) if chunk_size is None else max(1, min(int(chunk_size), n))
        n_chunks = -(-n // bc)
        bc = -(-n // n_chunks)  # chunks of nearly equal size
        self.n = n
        s, d, m = model.n_systems, model.n_inputs, model.n_mfs
        r, p, k = model.n_rules, model.consequent.n_params, model.membership.n_grad_terms
        ref = model.consequent.theta
        kw = dict(dtype=ref.dtype, device=ref.device)
        mid, half = _centring(model)
        pf, ps, _ = symmetric_pairs(p)
        pf, ps = pf.to(ref.device), ps.to(ref.device)
        with torch.no_grad():
            xt_all = model._transpose_input(x)  # (S, D, N)
            yt_all = y.t()  # (S, N)
            self.xt: List[Tensor] = []  # (S, D, B) per chunk
            self.yt: List[Tensor] = []  # (S, B)
            self.regressors: List[Tensor] = []  # (S, P, B): centred regressors [x', 1]
            # (S, B, P (P + 1) / 2 + P): x'_p x'_q (p <= q), then x'_p y
            self.reg_pairs: List[Tensor] = []
            for i in range(0, n, bc):
                xt = xt_all[:, :, i:i + bc].contiguous()
                yt = yt_all[:, i:i + bc].contiguous()
                xa = torch.ones(s, xt.shape[2], p, **kw)  # (S, B, P)
                if model.order == 1:
                    xa[:, :, :d] = ((xt - mid.unsqueeze(-1)) / half.unsqueeze(-1)).transpose(1, 2)
                self.xt.append(xt)
                self.yt.append(yt)
                self.regressors.append(xa.transpose(1, 2).contiguous())
                self.reg_pairs.append(torch.cat([xa[:, :, pf] * xa[:, :, ps], xa * yt.unsqueeze(-1)], 2))
            self.yty = (yt_all.to(torch.float64) ** 2).sum(1)  # (S,), the same every epoch
        # what pass 1 hands to pass 2: one buffer per chunk, or (keep=False) one per chunk size
        sizes = [xt.shape[2] for xt in self.xt]
        keys = list(range(len(sizes))) if keep else sizes
        self._slot = keys
        rules = model.rules
        self.nu = {key: torch.empty(s, d, m, b, **kw) if rules.uses_nu else None
                   for key, b in zip(keys, sizes)}  # (S, D, M, B): per-input normalised grades (grid)
        self.wbar = {key: torch.empty(s, r, b, **kw) for key, b in zip(keys, sizes)}  # (S, R, B)
        # Gaussian MFs on a scatter base: strengths by matrix products, no grades or pieces
        self.quadratic = GaussScatter(model, mid, half) if _gauss_scatter(model) else None
        self.xq = [self.quadratic.inputs(xt) for xt in self.xt] if self.quadratic else []  # (S, 2D, B)
        self.pieces = {key: None if self.quadratic else torch.empty(s, d, m, k, b, **kw)
                       for key, b in zip(keys, sizes)}  # (S, D, M, K, B)
        u, self.n_reg = rules.n_strength_pairs, pf.numel()
        # pass 1 scratch, one per chunk size: grades, per-input MF pairs (grid), strength pairs
        self._scratch1 = {b: (None if self.quadratic else torch.empty(s, d, m, b, **kw),
                              torch.empty(s, d, rules.pair_scratch, b, **kw) if rules.pair_scratch else None,
                              torch.empty(s, u, b, **kw)) for b in set(sizes)}
        self._pair_sums32 = None if ref.dtype == torch.float64 else torch.empty(s, u, self.n_reg + p, **kw)
        self.pair_map, self.theta_map = _basis_maps(model)  # (S, NP, NP): pair sums -> plain; (S, P, P): B^T
        self.index = gram_index(model)  # (RP, RP)

    def _init_native(self, x: Tensor, y: Tensor) -> None:
        """The native kernel's layout: all samples at once, ``x (S, D, N)`` and ``y (S, N)``
        contiguous, the centring ``mid, half (S, D)``; the C code blocks the samples itself."""
        m = self.model
        ref = m.consequent.theta
        self.n = x.shape[0]
        with torch.no_grad():
            self.x_native = m._transpose_input(x).contiguous()  # (S, D, N)
            self.y_native = y.t().contiguous()  # (S, N)
            self.yty = (self.y_native.to(torch.float64) ** 2).sum(1)  # (S,)
            mid, half = _centring(m)
            self.mid, self.half = mid.to(ref.dtype).contiguous(), half.to(ref.dtype).contiguous()
        self.xt, self.yt = [self.x_native], [self.y_native]  # one "chunk": the C code blocks it
        # keep: pass 1 writes log t^2 and the grades, (S, blocks, 2, D*M, block), so that pass 2 skips
        # log and exp (measured on the paper's workload: pass 2 about 2 ms (float32) and 9 ms (float64)
        # faster per epoch, pass 1 under 1 ms slower)
        bt = self.native.block(ref.dtype)
        self.kept_native = torch.empty(m.n_systems, -(-self.n // bt) * 2 * m.n_inputs * m.n_mfs * bt,
                                       dtype=ref.dtype) if self.keep else None
        p = m.consequent.n_params
        self.n_reg = p * (p + 1) // 2  # the regressor pairs x'_p x'_q (p <= q); the C code forms them
        self.pair_map, self.theta_map = _basis_maps(m)  # (S, NP, NP): pair sums -> plain; (S, P, P): B^T
        self.index = gram_index(m)  # (RP, RP)
        self.quadratic = None

    def _native_args(self) -> Tuple[Tuple[int, ...], List[Tensor], int]:
        """What both C passes share: the sizes ``(S, D, M, P, N)``, the per-system tensors (data,
        premises (contiguous), centring) and the floor mask."""
        m = self.model
        mf = m.membership
        a, b, c = (t.detach().contiguous() for t in (mf.a, mf.b, mf.c))
        mask = int(bool(b.min() < 1.0))  # as GBellMF.training_grades: s / t masked where t^2 is floored
        return ((m.n_systems, m.n_inputs, m.n_mfs, m.consequent.n_params, self.n),
                [self.x_native, self.y_native, a, b, c, self.mid, self.half], mask)

    @property
    def n_chunks(self) -> int:
        return len(self.xt)

    # -- pass 1 ------------------------------------------------------------------
    def _strengths(self, i: int) -> Tuple[Optional[Tensor], Tensor, Tensor]:
        """Chunk ``i``'s per-input normalised grades ``nu (S, D, M, B)`` (grid; else ``None``),
        ``wbar (S, R, B)`` and gradient pieces ``(S, D, M, K, B)``, computed into their buffers."""
        j = self._slot[i]
        xt, nu, wbar, pieces = self.xt[i], self.nu[j], self.wbar[j], self.pieces[j]
        m = self.model
        if self.quadratic is not None:
            log_w = self.quadratic.log_strengths(self.xq[i]).add_(m.rules.log_active)  # (S, R, B)
            wbar.copy_(torch.softmax(log_w, 1))
            return nu, wbar, pieces
        grades = self._scratch1[xt.shape[2]][0]
        m.membership.training_grades(xt, grades, pieces, log=m.rules.kernel_log_grades)
        m.rules.normalized_strengths(grades, nu, wbar)
        return nu, wbar, pieces

    @torch.no_grad()
    def gram(self, into: Optional[GramAccumulator] = None) -> GramAccumulator:
        """Pass 1: Gram sums of the design rows over all chunks, in the regressors ``[x, 1]``,
        added to ``into`` (default: a new accumulator), which is returned."""
        m = self.model
        s, r, p, k = m.n_systems, m.n_rules, m.consequent.n_params, m.n_consequent_params
        dev = self.pair_map.device
        pair_sums = torch.zeros(s, m.rules.n_strength_pairs, self.n_reg + p,
                                dtype=torch.float64, device=dev)  # (S, U, P(P+1)/2 + P)
        if self.quadratic is not None:
            self.quadratic.update()
        if self.native is not None:
            sizes, per_system, mask = self._native_args()
            if _native_call(self.native.gram(self.x_native.dtype), sizes, per_system, mask,
                            [pair_sums, self.kept_native]) != 0:
                raise MemoryError("native kernel: out of memory for its block buffers")
        for i in range(0 if self.native is not None else self.n_chunks):
            nu, wbar, _ = self._strengths(i)
            _, mf_pairs, pairs = self._scratch1[wbar.shape[2]]
            m.rules.strength_pairs(nu if m.rules.uses_nu else wbar, mf_pairs, pairs)  # (S, U, B)
            if self._pair_sums32 is None:
                pair_sums.baddbmm_(pairs, self.reg_pairs[i])
            else:  # float32 products of well-conditioned rows, float64 across chunks
                pair_sums.add_(torch.bmm(pairs, self.reg_pairs[i], out=self._pair_sums32))
        if self.keep:
            self._kept_versions = [p._version for p in m.premise_parameters()]
        # back to the plain regressors [x, 1] on the distinct sums: one (S, U, NP) x (S, NP, NP) product
        # (the map T^T (.) T of the Gram matrix, before the gather instead of after it: 0.2 of its
        # arithmetic, one call instead of three)
        pair_sums = torch.bmm(pair_sums, self.pair_map)  # (S, U, NP)
        # (index_select: a plain gather, several times faster than advanced indexing here)
        ata = pair_sums[:, :, :self.n_reg].reshape(s, -1).index_select(1, self.index.flatten()).view(s, k, k)
        # A^T y: sum_b wbar_r x_p y = sum over r' of the pair sums of (r, r') (sum_r' wbar_r' = 1)
        aty = pair_sums[:, :, self.n_reg:].index_select(1, m.rules.pair_index.flatten()).view(s, r, r, p).sum(2)
        aty = aty.reshape(s, k)  # (S, RP)
        gram = GramAccumulator(s, k, device=dev) if into is None else into
        gram.add_sums(ata, aty, self.yty, self.n)
        return gram

    # -- pass 2 ------------------------------------------------------------------
    @torch.no_grad()
    def backward(self) -> Tensor:
        """Pass 2, after the consequents are installed: the training SSE ``(S,)`` (float64);
        ``d SSE / d p`` is added to ``p.grad`` of every premise parameter ``p`` (as autograd
        accumulates)."""
        m = self.model
        if self.keep and self._kept_versions != [p._version for p in m.premise_parameters()]:
            raise RuntimeError("expected gram() with the current premises before backward() (keep=True "
                               "carries pass 1 over), got " + ("no gram() yet" if self._kept_versions is None
                                                             else "premises changed since gram()"))
        s, d, mm, k = m.n_systems, m.n_inputs, m.n_mfs, m.membership.n_grad_terms
        ref = m.consequent.theta
        sse = torch.zeros(s, dtype=torch.float64, device=ref.device)
        sums = torch.zeros(s, d, mm, k, dtype=ref.dtype, device=ref.device)
        # consequents in the centred basis: f_r = theta_r . [x, 1] = theta'_r . [x', 1]
        theta_c = torch.bmm(ref.detach().to(torch.float64), self.theta_map)  # (S, R, P): theta_r B^T
        theta_c = theta_c.to(ref.dtype)
        if self.native is not None:
            sums64 = torch.zeros(s, d, mm, k, dtype=torch.float64)
            theta_c = theta_c.contiguous()
            sizes, per_system, mask = self._native_args()
            if _native_call(self.native.backward(ref.dtype), sizes, per_system, mask,
                            [theta_c, sse, sums64, self.kept_native]) != 0:
                raise MemoryError("native kernel: out of memory for its block buffers")
            return self._add_grads(sse, sums64.to(ref.dtype))
        quad = self.quadratic
        if quad is not None:
            if not self.keep:
                quad.update()  # the premises as they are now
            g_sums = torch.zeros(s, m.n_rules, 2 * d, dtype=torch.float64, device=ref.device)  # (S, R, 2D)
            g0 = torch.zeros(s, m.n_rules, dtype=torch.float64, device=ref.device)  # (S, R)
        for i in range(self.n_chunks):
            if self.keep:
                nu, wbar, pieces = self.nu[i], self.wbar[i], self.pieces[i]
            else:  # recompute what pass 1 did not keep
                nu, wbar, pieces = self._strengths(i)
            xt, yt = self.xt[i], self.yt[i]
            b = xt.shape[2]
            wf = torch.bmm(theta_c, self.regressors[i]).mul_(wbar)  # (S, R, B): wbar_r f_r
            yhat = wf.sum(1)  # (S, B)
            err2 = (yhat - yt).mul_(2.0)  # (S, B): 2 e
            sse += (err2 * err2).sum(1).to(torch.float64)
            # d SSE / d log mu[d, m] = sum over rules holding (d, m) of 2 e wbar_r (f_r - yhat)
            #                       = 2 e (d yhat / d log mu)   (grid: incidence^T (wbar f) - nu yhat)
            gl = m.rules.grade_sensitivity(wf, wbar, nu, yhat)  # (S, D | 1, M, B)
            gl.mul_(err2.view(s, 1, 1, b))
            if quad is None:
                m.rules.add_premise_sums(sums, pieces, gl)
            else:  # gl (S, 1, R, B): d SSE / d log w_r
                g = gl[:, 0].to(torch.float64)
                g_sums.baddbmm_(g, self.xq[i].transpose(1, 2))
                g0 += g.sum(-1)
        sse /= 4.0  # (2 e)^2 = 4 e^2, exactly
        if quad is not None:
            sums = quad.premise_sums(g_sums, g0).to(ref.dtype)  # (S, D, R, 2)
        return self._add_grads(sse, sums)

    def _add_grads(self, sse: Tensor, sums: Tensor) -> Tensor:
        """Premise gradients from the premise sums ``(S, D, M, K)``, added to ``p.grad``; returns ``sse``."""
        m = self.model
        grads = m.membership.premise_grads(sums)
        for p, g in zip(m.premise_parameters(), grads):
            if p.grad is None:
                p.grad = g.to(p.dtype)
            else:
                p.grad.add_(g)
        return sse
