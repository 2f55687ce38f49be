"""Sugeno consequents (ANFIS layers 4-5): zero or first order, MATLAB layout.

Inside the model tensors are batch-innermost: inputs ``xt: (S, D, B)``,
normalised strengths ``wbar: (S, R, B)``.
"""

from __future__ import annotations

import torch
from torch import Tensor, nn

__all__ = ["SugenoConsequent", "regressors"]


def regressors(xt: Tensor, order: int) -> Tensor:
    """Consequent regressors: ``xt: (S, D, B) -> (S, P, B)``.

    First order: ``[x_1, ..., x_D, 1]`` (constant term last, as MATLAB's
    ``linear`` output MF); zero order: ``[1]``.
    """
    ones = torch.ones_like(xt[:, :1])  # (S, 1, B)
    if order == 0:
        return ones
    return torch.cat([xt, ones], dim=1)  # (S, D + 1, B)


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

    def design_matrix(self, wbar: Tensor, xt: Tensor) -> Tensor:
        """Transposed least-squares rows: ``wbar (S, R, B), xt (S, D, B) -> At (S, R*P, B)``.

        Row ``r*P + p`` is ``wbar_r * x_p``; the output is ``theta.reshape(S, 1, R*P) @ At``.
        """
        xa = regressors(xt, self.order)  # (S, P, B)
        return (wbar.unsqueeze(2) * xa.unsqueeze(1)).flatten(1, 2)  # (S, R * P, B)

    def rule_outputs(self, xt: Tensor) -> Tensor:
        """Every rule's output ``f_r = theta_r . [x, 1]``: ``xt (S, D, B) -> (S, R, B)``
        (zero order: ``(S, R, 1)``, to broadcast over ``B``)."""
        if self.order == 0:
            return self.theta  # (S, R, 1)
        d = xt.size(1)
        return torch.baddbmm(self.theta[:, :, d:], self.theta[:, :, :d], xt)  # (S, R, B)

    def forward(self, wbar: Tensor, xt: Tensor) -> Tensor:
        """``wbar (S, R, B), xt (S, D, B) -> y (S, B)``."""
        return (wbar * self.rule_outputs(xt)).sum(1)
