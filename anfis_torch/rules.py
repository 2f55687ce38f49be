"""Grid-partition rule layer (ANFIS layers 2-3): product T-norm and normalisation."""

from __future__ import annotations

from typing import Optional

import torch
from torch import Tensor, nn

__all__ = ["grid_rule_index", "rule_incidence", "symmetric_pairs", "GridRules", "normalize_firing"]


def grid_rule_index(n_inputs: int, n_mfs: int) -> Tensor:
    """MF index of every rule of a full grid, MATLAB order (last input varies fastest).

    Returns:
        ``(R, D)`` long tensor, ``R = M**D``; row ``r`` is the mixed-radix
        decomposition of ``r`` (rule 0 = ``(0, ..., 0)``, rule 1 = ``(0, ..., 0, 1)``).
    """
    if n_inputs < 1 or n_mfs < 1:
        raise ValueError(f"expected n_inputs >= 1 and n_mfs >= 1, got {n_inputs} and {n_mfs}")
    r = torch.arange(n_mfs ** n_inputs)
    powers = n_mfs ** torch.arange(n_inputs - 1, -1, -1)  # (D,)
    return (r.unsqueeze(1) // powers) % n_mfs  # (R, D)


def rule_incidence(n_inputs: int, n_mfs: int, dtype: torch.dtype | None = None) -> Tensor:
    """``(R, D*M)`` 0/1 matrix: entry ``[r, d*M + m]`` is 1 when rule ``r`` uses MF ``m`` of input ``d``."""
    idx = grid_rule_index(n_inputs, n_mfs)  # (R, D)
    cols = idx + n_mfs * torch.arange(n_inputs)  # (R, D)
    e = torch.zeros(idx.shape[0], n_inputs * n_mfs, dtype=dtype)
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


class GridRules(nn.Module):
    """Rule strengths of a full grid: ``w_r = prod_d mu[d, index[r, d]]``.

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
    which there are only ``(M (M + 1) / 2)**D`` distinct ones instead of ``R**2``
    (:meth:`strength_pairs`, :attr:`pair_index`); and ``d loss / d log mu`` is the
    incidence's transpose applied to ``d loss / d log w`` (:meth:`log_grade_grad`).
    """

    def __init__(self, n_inputs: int, n_mfs: int, dtype: torch.dtype | None = None) -> None:
        super().__init__()
        self.n_inputs = n_inputs
        self.n_mfs = n_mfs
        self.n_rules = n_mfs ** n_inputs
        self.register_buffer("index", grid_rule_index(n_inputs, n_mfs), persistent=False)
        self.register_buffer("incidence", rule_incidence(n_inputs, n_mfs, dtype), persistent=False)
        first, second, mf_pair = symmetric_pairs(n_mfs)
        self.register_buffer("mf_pair_first", first, persistent=False)
        self.register_buffer("mf_pair_second", second, persistent=False)
        # pair_index[r, r']: which strength pair (mixed radix over the inputs' MF pairs) is w_r w_r'
        idx = self.index  # (R, D)
        n_pairs = first.numel()
        radix = n_pairs ** torch.arange(n_inputs - 1, -1, -1)  # (D,)
        per_input = mf_pair[idx.unsqueeze(1), idx.unsqueeze(0)]  # (R, R, D)
        self.register_buffer("pair_index", (per_input * radix).sum(-1), persistent=False)  # (R, R)
        self.n_strength_pairs = n_pairs ** n_inputs

    def log_firing(self, log_mu: Tensor) -> Tensor:
        """Normalised strengths from log grades: ``(S, D, M, B) -> wbar (S, R, B)``."""
        s, d, m, b = log_mu.shape
        log_w = torch.matmul(self.incidence, log_mu.reshape(s, d * m, b))  # (S, R, B)
        return torch.softmax(log_w, dim=1)

    def forward(self, mu: Tensor) -> Tensor:
        """``mu: (S, D, M, B) -> w: (S, R, B)``."""
        return self._chain(mu, None)

    def _chain(self, mu: Tensor, out: Optional[Tensor]) -> Tensor:
        """Product over the inputs of ``mu (S, D, M, B)``, MATLAB rule order, into ``out`` if given."""
        s, m, b = mu.size(0), mu.size(2), mu.size(3)
        w = mu[:, 0]  # (S, M, B)
        for d in range(1, self.n_inputs):
            # (S, R_d, 1, B) * (S, 1, M, B) -> (S, R_d * M, B): the new input varies fastest
            if out is not None and d == self.n_inputs - 1:
                torch.mul(w.unsqueeze(2), mu[:, d].unsqueeze(1), out=out.view(s, -1, m, b))
                return out
            w = (w.unsqueeze(2) * mu[:, d].unsqueeze(1)).flatten(1, 2)
        if out is not None:
            out.copy_(w)
            return out
        return w

    @torch.jit.unused
    def normalized_strengths(self, grades: Tensor, nu: Tensor, out: Tensor) -> Tensor:
        """``wbar`` from grades known up to one positive factor per input and sample.

        ``grades (S, D, M, B) -> out (S, R, B)``, written and returned; ``nu (S, D, M, B)``
        receives each input's grades divided by their sum.  Chaining ``nu`` gives the same
        ``wbar`` as :meth:`log_firing` of the logs, since the grid's total strength factorises.
        """
        total = grades[:, :, 0]  # (S, D, B)
        for m in range(1, self.n_mfs):
            total = total + grades[:, :, m]
        torch.div(grades, total.unsqueeze(2), out=nu)
        return self._chain(nu, out)

    @torch.jit.unused
    def strength_pairs(self, nu: Tensor, pairs: Tensor, out: Tensor) -> Tensor:
        """The distinct products ``wbar_r wbar_r'`` from the per-input normalised grades.

        ``nu (S, D, M, B) -> out (S, U, B)``, ``U = (M (M + 1) / 2)**D``, written and returned;
        ``pairs (S, D, M (M + 1) / 2, B)`` is scratch (each input's ``nu_m nu_m'``, ``m <= m'``).
        ``wbar_r wbar_r'`` is entry :attr:`pair_index` ``[r, r']`` of the result.
        """
        k = 0
        for m in range(self.n_mfs):  # pairs (m, m..M-1), in symmetric_pairs order
            n = self.n_mfs - m
            torch.mul(nu[:, :, m:m + 1], nu[:, :, m:], out=pairs[:, :, k:k + n])
            k += n
        return self._chain(pairs, out)

    @torch.jit.unused
    def log_grade_grad(self, grad_log_w: Tensor) -> Tensor:
        """``d loss / d log mu`` from ``d loss / d log w``: ``(S, R, B) -> (S, D, M, B)``.

        ``log w = incidence @ log mu``, so this is the incidence's transpose applied.  The
        same product maps ``wbar`` to ``nu`` (the rules holding MF ``m`` of input ``d`` carry
        ``nu[d, m]`` of the total strength).
        """
        s, _, b = grad_log_w.shape
        g = torch.matmul(self.incidence.t(), grad_log_w)  # (D*M, R) @ (S, R, B) -> (S, D*M, B)
        return g.view(s, self.n_inputs, self.n_mfs, b)


def normalize_firing(w: Tensor, eps: float = 0.0) -> Tensor:
    """Normalised strengths ``wbar = w / sum_r w``: ``(S, R, B) -> (S, R, B)``.

    Like MATLAB's ``evalfis`` for any total strength above ``eps`` (default: any
    positive one); where no rule fires the strengths stay zero (and so does the
    output) instead of becoming NaN.
    """
    total = w.sum(1, keepdim=True)  # (S, 1, B)
    return w / torch.where(total > eps, total, torch.ones_like(total))
