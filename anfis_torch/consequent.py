"""Sugeno consequents (ANFIS layers 4-5): zero or first order, MATLAB layout."""

from __future__ import annotations

import torch
from torch import Tensor, nn

__all__ = ["SugenoConsequent", "regressors"]


def regressors(x: Tensor, order: int) -> Tensor:
    """Consequent regressors per sample: ``x: (B, S, D) -> (B, S, P)``.

    First order: ``[x_1, ..., x_D, 1]`` (constant term last, as MATLAB's
    ``linear`` output MF); zero order: ``[1]``.
    """
    ones = torch.ones_like(x[..., :1])  # (B, S, 1)
    if order == 0:
        return ones
    return torch.cat([x, ones], dim=-1)  # (B, S, D + 1)


class SugenoConsequent(nn.Module):
    """Rule outputs ``f_r = theta[s, r] . [x, 1]`` weighted by ``wbar``.

    ``theta: (S, R, P)``, ``P = D + 1`` (first order) or ``1`` (zero order).
    """

    def __init__(self, n_systems: int, n_rules: int, n_inputs: int, order: int = 1,
                 dtype: torch.dtype | None = None, device: torch.device | str | None = None) -> None:
        super().__init__()
        if order not in (0, 1):
            raise ValueError(f"expected order 0 or 1, got {order}")
        self.order = order
        self.n_params = n_inputs + 1 if order == 1 else 1
        self.theta = nn.Parameter(
            torch.zeros(n_systems, n_rules, self.n_params, dtype=dtype, device=device),
            requires_grad=False)

    def design_matrix(self, wbar: Tensor, x: Tensor) -> Tensor:
        """Rows of the least-squares problem: ``wbar (B, S, R), x (B, S, D) -> A (B, S, R*P)``."""
        xa = regressors(x, self.order)  # (B, S, P)
        return (wbar.unsqueeze(-1) * xa.unsqueeze(-2)).flatten(-2)  # (B, S, R * P)

    def forward(self, wbar: Tensor, x: Tensor) -> Tensor:
        """``wbar (B, S, R), x (B, S, D) -> y (B, S)``."""
        xa = regressors(x, self.order)  # (B, S, P)
        f = torch.einsum("bsp,srp->bsr", xa, self.theta)  # (B, S, R)
        return (wbar * f).sum(-1)
