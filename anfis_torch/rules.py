"""Grid-partition rule layer (ANFIS layers 2-3): product T-norm and normalisation."""

from __future__ import annotations

import torch
from torch import Tensor, nn

__all__ = ["grid_rule_index", "rule_incidence", "GridRules", "normalize_firing"]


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
    """

    def __init__(self, n_inputs: int, n_mfs: int, dtype: torch.dtype | None = None) -> None:
        super().__init__()
        self.n_inputs = n_inputs
        self.n_mfs = n_mfs
        self.n_rules = n_mfs ** n_inputs
        self.register_buffer("index", grid_rule_index(n_inputs, n_mfs), persistent=False)
        self.register_buffer("incidence", rule_incidence(n_inputs, n_mfs, dtype), persistent=False)

    def log_firing(self, log_mu: Tensor) -> Tensor:
        """Normalised strengths from log grades: ``(S, D, M, B) -> wbar (S, R, B)``."""
        s, d, m, b = log_mu.shape
        log_w = torch.matmul(self.incidence, log_mu.reshape(s, d * m, b))  # (S, R, B)
        return torch.softmax(log_w, dim=1)

    def forward(self, mu: Tensor) -> Tensor:
        """``mu: (S, D, M, B) -> w: (S, R, B)``."""
        w = mu[:, 0]  # (S, M, B)
        for d in range(1, self.n_inputs):
            # (S, R_d, 1, B) * (S, 1, M, B) -> (S, R_d * M, B): the new input varies fastest
            w = (w.unsqueeze(2) * mu[:, d].unsqueeze(1)).flatten(1, 2)
        return w


def normalize_firing(w: Tensor, eps: float = 0.0) -> Tensor:
    """Normalised strengths ``wbar = w / sum_r w``: ``(S, R, B) -> (S, R, B)``.

    Like MATLAB's ``evalfis`` for any total strength above ``eps`` (default: any
    positive one); where no rule fires the strengths stay zero (and so does the
    output) instead of becoming NaN.
    """
    total = w.sum(1, keepdim=True)  # (S, 1, B)
    return w / torch.where(total > eps, total, torch.ones_like(total))
