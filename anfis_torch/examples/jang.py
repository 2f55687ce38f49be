"""Data of Jang (1993), Examples 1 and 2 (IEEE Trans. SMC 23(3), §V)."""

from __future__ import annotations

from typing import Tuple

import torch
from torch import Tensor

__all__ = ["example1_sinc", "example2_function", "apes"]


def _sinc(v: Tensor) -> Tensor:
    safe = torch.where(v == 0, torch.ones_like(v), v)
    return torch.where(v == 0, torch.ones_like(v), torch.sin(safe) / safe)


def example1_sinc(dtype: torch.dtype = torch.float64) -> Tuple[Tensor, Tensor]:
    """``z = sinc(x) sinc(y)`` on the 11 x 11 grid over [-10, 10]^2 (step 2).

    Returns ``x (121, 2)`` and ``z (121, 1)``.
    """
    g = torch.arange(-10.0, 10.0 + 1e-9, 2.0, dtype=dtype)
    x = torch.cartesian_prod(g, g)  # (121, 2)
    return x, (_sinc(x[:, 0]) * _sinc(x[:, 1])).unsqueeze(1)


def _ex2(x: Tensor) -> Tensor:
    return ((1 + x[:, 0] ** 0.5 + x[:, 1] ** -1 + x[:, 2] ** -1.5) ** 2).unsqueeze(1)


def example2_function(dtype: torch.dtype = torch.float64
                      ) -> Tuple[Tensor, Tensor, Tensor, Tensor]:
    """``(1 + x^0.5 + y^-1 + z^-1.5)^2``: training on the 216 integer points of
    [1, 6]^3, checking on the 125 points of {1.5, ..., 5.5}^3.

    Returns ``x_train (216, 3), y_train (216, 1), x_check (125, 3), y_check (125, 1)``.
    """
    g = torch.arange(1.0, 7.0, dtype=dtype)
    h = torch.arange(1.5, 6.0, 1.0, dtype=dtype)
    xt = torch.cartesian_prod(g, g, g)
    xc = torch.cartesian_prod(h, h, h)
    return xt, _ex2(xt), xc, _ex2(xc)


def apes(pred: Tensor, target: Tensor) -> float:
    """Average percentage error ``100/P * sum |T - O| / |T|`` (Jang's Example 2 measure)."""
    return float(((pred - target).abs() / target.abs()).mean() * 100)
