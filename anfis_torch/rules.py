"""Rule layers (ANFIS layers 2-3): grid and scatter rule bases, T-norm and normalisation.

Two rule bases, each shared by every system of a bank:

* :class:`GridRules`: the full grid of MATLAB ``genfis`` grid partition, with a
  number of MFs per input (``n_mfs=[4, 4, 3, 3]``: ``R = prod M_d`` rules), in
  MATLAB order (the last input varies fastest).  The MF module holds
  ``(S, D, M)`` parameters with ``M = max M_d``; an input with fewer MFs pads its
  slots with copies of its last MF, which no rule uses.
* :class:`ScatterRules`: ``R`` rules, rule ``r`` with its own MF on every input,
  as MATLAB ``genfis2`` (subtractive clustering) and ``genfis3`` (fuzzy c-means)
  build them.  The MF module holds ``(S, D, R)`` parameters: slot ``[s, d, r]`` is
  the MF of rule ``r`` on input ``d`` (the ``(S, R, D)`` premises of the rule list,
  transposed to the MF layout).  A rule may leave an input out (MATLAB's
  "don't care", antecedent index 0) or use its complement (``NOT``, a negative
  index), and a system may have fewer active rules than the bank (the others
  never fire), so that systems clustered to different rule counts share a bank.

Both offer the same tensor-only forward (``forward(mu)``: strengths,
``log_firing(log_mu)``: normalised strengths from log grades) and the pieces the
training kernel of :mod:`anfis_torch.fused` needs (see :class:`RuleBase`).  The
T-norm is the product (``prod``, MATLAB's ``AndMethod='prod'``) or the minimum
(``min``); the minimum has no log-domain form and trains through autograd.
"""

from __future__ import annotations

import math
from typing import List, Optional, Sequence, Union

import torch
from torch import Tensor, nn

__all__ = ["grid_rule_index", "rule_incidence", "symmetric_pairs", "column_pairs", "mf_counts_of",
           "RuleBase", "GridRules", "ScatterRules", "normalize_firing", "T_NORMS"]

#: T-norms (MATLAB ``AndMethod``) the rule layers implement
T_NORMS = ("prod", "min")

Counts = Union[int, Sequence[int]]


def mf_counts_of(n_inputs: int, n_mfs: Counts) -> List[int]:
    """``M_d`` per input from one count or a list of ``D`` counts, checked (each >= 1)."""
    if isinstance(n_mfs, bool):
        raise TypeError(f"expected n_mfs an int or a list of {n_inputs} ints, got {n_mfs!r}")
    if isinstance(n_mfs, int):
        counts = [int(n_mfs)] * n_inputs
    else:
        counts = [int(m) for m in n_mfs]
        if len(counts) != n_inputs:
            raise ValueError(f"expected {n_inputs} MF counts (one per input), got {len(counts)}: {list(n_mfs)}")
    if n_inputs < 1 or any(m < 1 for m in counts):
        raise ValueError(f"expected n_inputs >= 1 and every MF count >= 1, got {n_inputs} and {counts}")
    return counts


def grid_rule_index(n_inputs: int, n_mfs: Counts) -> Tensor:
    """MF index of every rule of a full grid, MATLAB order (last input varies fastest).

    Args:
        n_inputs: ``D``.
        n_mfs: ``M`` for every input, or ``[M_1, ..., M_D]``.

    Returns:
        ``(R, D)`` long tensor, ``R = prod M_d``; row ``r`` is the mixed-radix
        decomposition of ``r`` (rule 0 = ``(0, ..., 0)``, rule 1 = ``(0, ..., 0, 1)``).
    """
    counts = mf_counts_of(n_inputs, n_mfs)
    radix = torch.tensor(counts)  # (D,)
    place = torch.ones(n_inputs, dtype=torch.long)  # (D,): product of the counts to the right
    for d in range(n_inputs - 2, -1, -1):
        place[d] = place[d + 1] * counts[d + 1]
    r = torch.arange(math.prod(counts))
    return (r.unsqueeze(1) // place) % radix  # (R, D)


def rule_incidence(n_inputs: int, n_mfs: Counts, dtype: torch.dtype | None = None,
                   width: Optional[int] = None) -> Tensor:
    """``(R, D*M)`` 0/1 matrix (``M = width`` or ``max M_d``): entry ``[r, d*M + m]`` is 1 when
    rule ``r`` of the grid uses MF ``m`` of input ``d``."""
    counts = mf_counts_of(n_inputs, n_mfs)
    m = max(counts) if width is None else width
    idx = grid_rule_index(n_inputs, counts)  # (R, D)
    cols = idx + m * torch.arange(n_inputs)  # (R, D)
    e = torch.zeros(idx.shape[0], n_inputs * m, dtype=dtype)
    e.scatter_(1, cols, 1.0)
    return e


def symmetric_pairs(n: int) -> tuple[Tensor, Tensor, Tensor]:
    """Unordered pairs of ``n`` items: ``first, second (n (n + 1) / 2,)`` with
    ``first <= second``, and ``index (n, n)``, the pair number of ``(i, j)`` and ``(j, i)``."""
    first, second = (t.clone() for t in torch.triu_indices(n, n))  # own storage each, not views of one
    index = torch.empty(n, n, dtype=torch.long)
    k = torch.arange(first.numel())
    index[first, second] = k
    index[second, first] = k
    return first, second, index


def column_pairs(n: int) -> Tensor:
    """``index (n, n)`` of the unordered pairs ``(i, j)`` numbered column by column,
    ``(0,0) (0,1) (1,1) (0,2) (1,2) (2,2) ...``: the pairs of the first ``c`` items are the
    first ``c (c + 1) / 2`` numbers, whatever ``n``."""
    i = torch.arange(n)
    lo, hi = torch.minimum(i[:, None], i[None, :]), torch.maximum(i[:, None], i[None, :])
    return hi * (hi + 1) // 2 + lo  # (n, n)


class RuleBase(nn.Module):
    """What every rule base offers; see :class:`GridRules` and :class:`ScatterRules`.

    Attributes: ``n_inputs`` (D), ``n_mfs`` (M, the MF module's slots per input),
    ``mf_counts`` (``M_d``, the MFs each input really has), ``n_rules`` (R), ``tnorm``,
    ``index`` ``(R, D)`` (the MF slot of every rule and input), ``has_not`` (some rule
    uses a complement; such bases fire in the linear domain).

    The training kernel (:mod:`anfis_torch.fused`) uses, with ``B`` a chunk of samples:

    * ``kernel_log_grades``: whether the MF module writes log grades (scatter) or
      grades scaled per input (grid) for :meth:`normalized_strengths`;
    * ``uses_nu``: whether :meth:`normalized_strengths` fills the per-input normalised
      grades ``nu (S, D, M, B)`` that :meth:`strength_pairs` and
      :meth:`grade_sensitivity` read;
    * :meth:`strength_pairs`: the ``U = n_strength_pairs`` distinct products
      ``wbar_r wbar_r'``, entry ``pair_index[r, r']``; ``pair_scratch`` is the size of the
      third axis of its ``(S, D, ., B)`` scratch;
    * :meth:`grade_sensitivity`: ``d yhat / d log mu`` (or a tensor that broadcasts to it),
      and :meth:`add_premise_sums`, which adds ``sum_b g phi`` of it (times ``2 e``) and the
      MF's gradient pieces ``phi (S, D, M, K, B)`` to ``sums (S, D, M, K)``.
    """

    def _check_tnorm(self, tnorm: str) -> str:
        if tnorm not in T_NORMS:
            raise ValueError(f"expected tnorm one of {T_NORMS} (MATLAB AndMethod), got {tnorm!r}")
        return tnorm

    @torch.jit.unused
    def supports_kernel(self) -> bool:
        """Whether :mod:`anfis_torch.fused` can train this rule base (product T-norm, no NOT)."""
        return self.tnorm == "prod" and not self.has_not


class GridRules(RuleBase):
    """Rule strengths of a full grid: ``w_r = T_d mu[d, index[r, d]]``.

    Args:
        n_inputs: ``D``.
        n_mfs: ``M`` for every input, or ``[M_1, ..., M_D]`` (then ``R = prod M_d``).
        dtype: of the incidence buffer.
        tnorm: ``"prod"`` (default) or ``"min"``.

    The product is built by successive outer products over the inputs (a loop
    over D, never over rules or systems), which yields exactly the MATLAB rule
    order of :func:`grid_rule_index`; the index itself is kept as a buffer for
    export and inspection.

    :meth:`log_firing` forms the same strengths in the log domain, as one matrix
    product with the rule incidence ``(R, D*M)`` (sums of log grades): fewer ops
    than the product chain, and the normalisation becomes a softmax that never
    underflows far from the data.

    The training kernel (:mod:`anfis_torch.fused`) uses two more facts of a full
    grid: the total strength is the product of the per-input totals, so
    normalising each input's grades first and chaining them gives the normalised
    strengths directly (:meth:`normalized_strengths`, ``D*M`` divisions instead
    of a softmax over ``R``); the products ``wbar_r wbar_r'`` that the Gram sums
    need factor over the inputs into products of per-input pairs of grades, of
    which there are only ``prod_d M_d (M_d + 1) / 2`` distinct ones instead of ``R**2``
    (:meth:`strength_pairs`, :attr:`pair_index`); and ``d loss / d log mu`` is the
    incidence's transpose applied to ``d loss / d log w`` (:meth:`grade_sensitivity`).
    """

    __constants__ = ["n_inputs", "n_mfs", "n_rules", "mf_counts", "uniform", "tnorm", "has_not"]

    def __init__(self, n_inputs: int, n_mfs: Counts, dtype: torch.dtype | None = None,
                 tnorm: str = "prod") -> None:
        super().__init__()
        counts = mf_counts_of(n_inputs, n_mfs)
        self.n_inputs = n_inputs
        self.mf_counts = counts
        self.n_mfs = max(counts)
        self.uniform = all(c == self.n_mfs for c in counts)
        self.n_rules = math.prod(counts)
        self.tnorm = self._check_tnorm(tnorm)
        self.has_not = False
        self.kernel_log_grades = False
        self.uses_nu = True
        m = self.n_mfs
        self.register_buffer("index", grid_rule_index(n_inputs, counts), persistent=False)
        self.register_buffer("incidence", rule_incidence(n_inputs, counts, dtype), persistent=False)
        mask = torch.zeros(n_inputs, m, 1, dtype=dtype)  # (D, M, 1): 1 for the MFs an input has
        for d, c in enumerate(counts):
            mask[d, :c] = 1.0
        self.register_buffer("mf_mask", mask, persistent=False)
        # strength pairs: per input, its MF pairs numbered column by column (a prefix per count)
        pair_counts = [c * (c + 1) // 2 for c in counts]
        self.pair_counts = pair_counts
        self.pair_scratch = m * (m + 1) // 2
        mf_pair = column_pairs(m)  # (M, M)
        idx = self.index  # (R, D)
        place = torch.ones(n_inputs, dtype=torch.long)  # mixed radix over the inputs' pair counts
        for d in range(n_inputs - 2, -1, -1):
            place[d] = place[d + 1] * pair_counts[d + 1]
        per_input = mf_pair[idx.unsqueeze(1), idx.unsqueeze(0)]  # (R, R, D)
        self.register_buffer("pair_index", (per_input * place).sum(-1), persistent=False)  # (R, R)
        self.n_strength_pairs = math.prod(pair_counts)

    def log_firing(self, log_mu: Tensor) -> Tensor:
        """Normalised strengths from log grades: ``(S, D, M, B) -> wbar (S, R, B)``."""
        s, d, m, b = log_mu.shape
        log_w = torch.matmul(self.incidence, log_mu.reshape(s, d * m, b))  # (S, R, B)
        return torch.softmax(log_w, dim=1)

    def forward(self, mu: Tensor) -> Tensor:
        """``mu: (S, D, M, B) -> w: (S, R, B)``."""
        if self.tnorm == "min":
            return self._gathered(mu).amin(2)
        return self._chain(mu, self.mf_counts, None)

    def _gathered(self, mu: Tensor) -> Tensor:
        """Every rule's grades: ``(S, D, M, B) -> (S, R, D, B)``."""
        cols = [mu[:, d].index_select(1, self.index[:, d]) for d in range(self.n_inputs)]  # (S, R, B) each
        return torch.stack(cols, 2)

    def _chain(self, t: Tensor, lengths: List[int], out: Optional[Tensor]) -> Tensor:
        """Product over the inputs of ``t[:, d, :lengths[d]]`` (``t (S, D, K, B)``), MATLAB rule
        order (the new input varies fastest), into ``out`` if given."""
        s, b = t.size(0), t.size(3)
        w = t[:, 0, :lengths[0]]  # (S, K_0, B)
        for d in range(1, self.n_inputs):
            k = lengths[d]
            if out is not None and d == self.n_inputs - 1:
                # (S, R_d, 1, B) * (S, 1, K_d, B) -> (S, R_d * K_d, B)
                torch.mul(w.unsqueeze(2), t[:, d, :k].unsqueeze(1), out=out.view(s, -1, k, b))
                return out
            w = (w.unsqueeze(2) * t[:, d, :k].unsqueeze(1)).flatten(1, 2)
        if out is not None:
            out.copy_(w)
            return out
        return w

    @torch.jit.unused
    def normalized_strengths(self, grades: Tensor, nu: Tensor, out: Tensor) -> Tensor:
        """``wbar`` from grades known up to one positive factor per input and sample.

        ``grades (S, D, M, B) -> out (S, R, B)``, written and returned; ``nu (S, D, M, B)``
        receives each input's grades divided by their sum (0 in padding slots).  Chaining
        ``nu`` gives the same ``wbar`` as :meth:`log_firing` of the logs, since the grid's
        total strength factorises.
        """
        if self.uniform:
            total = grades[:, :, 0]  # (S, D, B)
            for m in range(1, self.n_mfs):
                total = total + grades[:, :, m]
            torch.div(grades, total.unsqueeze(2), out=nu)
        else:
            total = (grades * self.mf_mask).sum(2, keepdim=True)  # (S, D, 1, B)
            torch.div(grades, total, out=nu).mul_(self.mf_mask)
        return self._chain(nu, self.mf_counts, out)

    @torch.jit.unused
    def strength_pairs(self, nu: Tensor, pairs: Tensor, out: Tensor) -> Tensor:
        """The distinct products ``wbar_r wbar_r'`` from the per-input normalised grades.

        ``nu (S, D, M, B) -> out (S, U, B)``, ``U = prod_d M_d (M_d + 1) / 2``, written and
        returned; ``pairs (S, D, M (M + 1) / 2, B)`` is scratch (each input's ``nu_m nu_m'``,
        ``m <= m'``, column by column).  ``wbar_r wbar_r'`` is entry :attr:`pair_index`
        ``[r, r']`` of the result.
        """
        k = 0
        for m in range(self.n_mfs):  # column m: pairs (0..m, m)
            torch.mul(nu[:, :, :m + 1], nu[:, :, m:m + 1], out=pairs[:, :, k:k + m + 1])
            k += m + 1
        return self._chain(pairs, self.pair_counts, out)

    @torch.jit.unused
    def grade_sensitivity(self, wf: Tensor, wbar: Tensor, nu: Tensor, yhat: Tensor) -> Tensor:
        """``d yhat / d log mu (S, D, M, B)`` from ``wf = wbar * f (S, R, B)`` and ``yhat (S, B)``.

        The rules holding MF ``m`` of input ``d`` carry ``nu[d, m]`` of the total strength, so
        ``d yhat / d log mu[d, m] = sum_{r holds (d, m)} wbar_r f_r - nu[d, m] yhat``: the
        incidence's transpose applied to ``wf``, less ``nu yhat`` (0 in padding slots).
        """
        s, _, b = wf.shape
        return self.log_grade_grad(wf).sub_(nu * yhat.view(s, 1, 1, b))

    @torch.jit.unused
    def add_premise_sums(self, sums: Tensor, pieces: Tensor, g: Tensor) -> None:
        """``sums (S, D, M, K) += sum_b pieces[..., b] g[..., b]`` with ``g (S, D, M, B)``: one
        batched product over every MF."""
        s, d, m, k, b = pieces.shape
        sums.view(s * d * m, k, 1).baddbmm_(pieces.view(s * d * m, k, b), g.reshape(s * d * m, b, 1))

    @torch.jit.unused
    def log_grade_grad(self, grad_log_w: Tensor) -> Tensor:
        """``d loss / d log mu`` from ``d loss / d log w``: ``(S, R, B) -> (S, D, M, B)``
        (the incidence's transpose applied)."""
        s, _, b = grad_log_w.shape
        g = torch.matmul(self.incidence.t(), grad_log_w)  # (D*M, R) @ (S, R, B) -> (S, D*M, B)
        return g.view(s, self.n_inputs, self.n_mfs, b)

    @torch.jit.unused
    def extra_repr(self) -> str:
        return f"D={self.n_inputs}, M={self.mf_counts}, R={self.n_rules}, tnorm={self.tnorm!r}"


class ScatterRules(RuleBase):
    """``R`` rules, rule ``r`` with its own MF (slot ``r``) on every input.

    Args:
        n_inputs: ``D``.
        n_rules: ``R``.
        n_systems: ``S`` (for the per-system active-rule mask).
        antecedent: ``(R, D)`` signs: 1 the rule uses its MF of that input, 0 it leaves
            the input out (MATLAB "don't care"), -1 it uses the complement ``1 - mu``
            (MATLAB ``NOT``); default all 1.
        active: ``(S, R)`` bool, the rules each system has (default all); a system's
            inactive rules never fire, so systems with different rule counts share a bank.
        dtype: of the float buffers.
        tnorm: ``"prod"`` (default) or ``"min"``.

    Strengths: ``w_r = T_{d used by r} g[d, r]`` with ``g = mu`` or ``1 - mu``.  In the
    log domain (product, no ``NOT``): ``log w_r = sum_d used[d, r] log mu[d, r]``, then a
    softmax over the active rules.
    """

    __constants__ = ["n_inputs", "n_mfs", "n_rules", "mf_counts", "all_used", "tnorm", "has_not"]

    def __init__(self, n_inputs: int, n_rules: int, n_systems: int = 1,
                 antecedent: Optional[Tensor] = None, active: Optional[Tensor] = None,
                 dtype: torch.dtype | None = None, tnorm: str = "prod") -> None:
        super().__init__()
        if n_inputs < 1 or n_rules < 1 or n_systems < 1:
            raise ValueError(f"expected n_inputs, n_rules, n_systems >= 1, got {n_inputs}, {n_rules}, {n_systems}")
        self.n_inputs = n_inputs
        self.n_rules = n_rules
        self.n_mfs = n_rules
        self.mf_counts = [n_rules] * n_inputs
        self.tnorm = self._check_tnorm(tnorm)
        sign = torch.ones(n_rules, n_inputs, dtype=torch.long) if antecedent is None else \
            torch.as_tensor(antecedent).to(torch.long).clone()
        if tuple(sign.shape) != (n_rules, n_inputs) or not bool(((sign >= -1) & (sign <= 1)).all()):
            raise ValueError(f"expected antecedent signs (R={n_rules}, D={n_inputs}) in {{-1, 0, 1}}, got "
                             f"shape {tuple(sign.shape)}")
        if bool((sign == 0).all(1).any()):
            r = int((sign == 0).all(1).nonzero()[0])
            raise ValueError(f"expected every rule to use at least one input, rule {r} uses none")
        on = torch.ones(n_systems, n_rules, dtype=torch.bool) if active is None else \
            torch.as_tensor(active).to(torch.bool).clone()
        if tuple(on.shape) != (n_systems, n_rules):
            raise ValueError(f"expected active of shape ({n_systems}, {n_rules}), got {tuple(on.shape)}")
        if not bool(on.any(1).all()):
            s = int((~on.any(1)).nonzero()[0])
            raise ValueError(f"expected at least one active rule per system, system {s} has none")
        self.has_not = bool((sign < 0).any())
        self.all_used = bool((sign != 0).all())
        self.kernel_log_grades = True
        self.uses_nu = False
        self.pair_scratch = 0
        self.register_buffer("sign", sign, persistent=False)  # (R, D)
        self.register_buffer("index", torch.arange(n_rules).unsqueeze(1).expand(n_rules, n_inputs).clone(),
                             persistent=False)  # (R, D): rule r uses slot r
        self.register_buffer("used", (sign != 0).t().to(dtype).unsqueeze(-1).contiguous(),
                             persistent=False)  # (D, R, 1)
        self.register_buffer("negated", (sign < 0).t().unsqueeze(-1).contiguous(), persistent=False)  # (D, R, 1)
        self.register_buffer("active", on, persistent=False)  # (S, R)
        zero = torch.zeros((), dtype=dtype)
        self.register_buffer("log_active", torch.where(on, zero, torch.full_like(zero, -math.inf))
                             .unsqueeze(-1).contiguous(), persistent=False)  # (S, R, 1): 0 or -inf
        first, second, pair_index = symmetric_pairs(n_rules)
        self.register_buffer("pair_first", first, persistent=False)
        self.register_buffer("pair_second", second, persistent=False)
        self.register_buffer("pair_index", pair_index, persistent=False)  # (R, R)
        self.n_strength_pairs = first.numel()

    @property
    @torch.jit.unused
    def n_active(self) -> Tensor:
        """Active rules per system, ``(S,)``."""
        return self.active.sum(1)

    def log_firing(self, log_mu: Tensor) -> Tensor:
        """Normalised strengths from log grades: ``(S, D, R, B) -> wbar (S, R, B)``."""
        if self.all_used:
            log_w = log_mu.sum(1)  # (S, R, B)
        else:
            log_w = (log_mu * self.used).sum(1)
        return torch.softmax(log_w + self.log_active, dim=1)

    def forward(self, mu: Tensor) -> Tensor:
        """``mu: (S, D, R, B) -> w: (S, R, B)``; inactive rules 0."""
        g = torch.where(self.negated, 1.0 - mu, mu)  # (S, D, R, B)
        if not self.all_used:
            g = torch.where(self.used > 0, g, torch.ones_like(g))
        w = g.amin(1) if self.tnorm == "min" else g.prod(1)  # (S, R, B)
        return w * self.active.unsqueeze(-1).to(w.dtype)

    @torch.jit.unused
    def normalized_strengths(self, log_mu: Tensor, nu: Optional[Tensor], out: Tensor) -> Tensor:
        """``wbar (S, R, B)`` from the log grades ``(S, D, R, B)``, into ``out`` (``nu`` unused)."""
        if self.all_used:
            log_w = torch.sum(log_mu, 1, out=out)  # (S, R, B)
        else:
            log_w = torch.sum(log_mu * self.used, 1, out=out)
        log_w.add_(self.log_active)
        log_w.sub_(log_w.amax(1, keepdim=True)).exp_()  # a softmax over the rules, in place
        return log_w.div_(log_w.sum(1, keepdim=True))

    @torch.jit.unused
    def strength_pairs(self, wbar: Tensor, pairs: Optional[Tensor], out: Tensor) -> Tensor:
        """``wbar_r wbar_r'`` for ``r <= r'``: ``wbar (S, R, B) -> out (S, R (R + 1) / 2, B)``
        (``pairs`` unused)."""
        return torch.mul(wbar.index_select(1, self.pair_first), wbar.index_select(1, self.pair_second),
                         out=out)

    @torch.jit.unused
    def grade_sensitivity(self, wf: Tensor, wbar: Tensor, nu: Optional[Tensor], yhat: Tensor) -> Tensor:
        """``d yhat / d log mu``: MF ``r`` of input ``d`` belongs to rule ``r`` alone, so it is
        ``used[d, r] wbar_r (f_r - yhat)``, the same on every input the rule uses; returned as
        ``(S, 1, R, B)`` without the ``used`` factor (:meth:`add_premise_sums` applies it)."""
        s, r, b = wf.shape
        return (wf - wbar * yhat.view(s, 1, b)).unsqueeze(1)  # (S, 1, R, B)

    @torch.jit.unused
    def add_premise_sums(self, sums: Tensor, pieces: Tensor, g: Tensor) -> None:
        """``sums (S, D, R, K) += used[d, r] sum_b pieces[..., b] g[s, 0, r, b]``."""
        part = (pieces * g.unsqueeze(3)).sum(-1)  # (S, D, R, K)
        sums.add_(part if self.all_used else part.mul_(self.used))

    @torch.jit.unused
    def extra_repr(self) -> str:
        dont = int((self.sign == 0).sum())
        neg = int((self.sign < 0).sum())
        return (f"D={self.n_inputs}, R={self.n_rules}, tnorm={self.tnorm!r}, don't care={dont}, NOT={neg}, "
                f"active={self.n_active.tolist()}")


def normalize_firing(w: Tensor, eps: float = 0.0) -> Tensor:
    """Normalised strengths ``wbar = w / sum_r w``: ``(S, R, B) -> (S, R, B)``.

    Like MATLAB's ``evalfis`` for any total strength above ``eps`` (default: any
    positive one); where no rule fires the strengths stay zero (and so does the
    output) instead of becoming NaN.
    """
    total = w.sum(1, keepdim=True)  # (S, 1, B)
    return w / torch.where(total > eps, total, torch.ones_like(total))
