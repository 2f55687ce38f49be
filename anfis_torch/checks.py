"""Input validation with errors that say what was expected and what came."""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np
import torch
from torch import Tensor

if TYPE_CHECKING:  # pragma: no cover
    from .model import ANFIS

__all__ = ["as_tensor", "check_inputs", "check_targets", "check_finite", "parse_dtype"]

_DTYPES = {"float64": torch.float64, "float32": torch.float32}


def parse_dtype(name: str) -> torch.dtype:
    """``"float64"`` or ``"float32"`` (as configs spell them) -> the torch dtype."""
    try:
        return _DTYPES[name]
    except KeyError:
        raise ValueError(f"expected dtype one of {sorted(_DTYPES)}, got {name!r}") from None


def as_tensor(value, name: str, dtype: torch.dtype, device: torch.device | str | None) -> Tensor:
    """Convert lists, numpy arrays or tensors to a floating tensor."""
    if isinstance(value, Tensor):
        t = value
    else:
        try:
            t = torch.as_tensor(np.asarray(value, dtype=np.float64))
        except (TypeError, ValueError) as exc:
            raise TypeError(f"expected {name} to be a tensor, array or nested list of numbers, "
                            f"got {type(value).__name__}: {exc}") from None
    if not (t.is_floating_point() or t.dtype in (torch.int32, torch.int64, torch.bool)):
        raise TypeError(f"expected {name} to hold real numbers, got dtype {t.dtype}")
    return t.to(dtype=dtype, device=device)


def check_finite(t: Tensor, name: str) -> None:
    bad = ~torch.isfinite(t)
    if bool(bad.any()):
        first = tuple(int(i) for i in bad.nonzero()[0])
        raise ValueError(f"expected finite {name}, got {int(bad.sum())} NaN/inf values "
                         f"(first at index {first})")


def check_inputs(x, model: "ANFIS", name: str, dtype: torch.dtype,
                 device: torch.device | str | None) -> Tensor:
    """``x`` as ``(N, D)`` or ``(N, S, D)`` for ``model``, finite."""
    t = as_tensor(x, name, dtype, device)
    s, d = model.n_systems, model.n_inputs
    if t.dim() == 1 and d == 1:
        t = t.unsqueeze(1)  # (N,) -> (N, 1)
    ok = (t.dim() == 2 and t.shape[1] == d) or (t.dim() == 3 and t.shape[1:] == (s, d))
    if not ok:
        raise ValueError(f"expected {name} of shape (N, {d}) or (N, {s}, {d}), got {tuple(t.shape)}")
    if t.shape[0] == 0:
        raise ValueError(f"expected {name} with at least one sample, got 0")
    check_finite(t, name)
    return t


def check_targets(y, n: int, n_systems: int, name: str, dtype: torch.dtype,
                  device: torch.device | str | None) -> Tensor:
    """``y`` as ``(N, S)``, finite; ``(N,)`` is accepted when ``S == 1``."""
    t = as_tensor(y, name, dtype, device)
    if t.dim() == 1 and n_systems == 1:
        t = t.unsqueeze(1)
    if t.dim() != 2 or t.shape != (n, n_systems):
        raise ValueError(f"expected {name} of shape ({n}, {n_systems}), got {tuple(t.shape)}")
    check_finite(t, name)
    return t
