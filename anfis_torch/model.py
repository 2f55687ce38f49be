"""The batched ANFIS module: S independent MISO first-order Sugeno systems."""

from __future__ import annotations

import warnings
from typing import List

import torch
from torch import Tensor, nn

from .consequent import SugenoConsequent
from .membership import MF_TYPES, MembershipFunction, make_membership
from .rules import GridRules, normalize_firing

__all__ = ["ANFIS"]


class ANFIS(nn.Module):
    """``S`` independent multi-input single-output ANFIS systems as one module.

    Each system has ``D`` inputs with ``M`` membership functions each, a full
    grid of ``R = M**D`` rules (MATLAB order, last input varying fastest),
    product T-norm, normalised firing strengths and zero- or first-order Sugeno
    consequents ``theta: (S, R, P)``.

    Args:
        n_systems: ``S``.
        n_inputs: ``D``.
        n_mfs: ``M``.
        mf: ``"gbell"`` (default), ``"gauss"``, ``"tri"`` or ``"trap"``.
        order: 1 (first-order Sugeno, default) or 0.
        eps: total firing strength at or below which no rule counts as firing (output 0);
            the default 0 divides by any positive total, as MATLAB does.

    ``forward(x)`` takes ``x: (B, D)`` (one input shared by every system) or
    ``(B, S, D)`` (one input per system) and returns ``(B, S)``.  The buffers
    ``input_lower`` / ``input_upper`` ``(S, D)`` hold the data range the model
    was initialised on (MATLAB's input ``Range``).
    """

    __constants__ = ["log_domain"]

    def __init__(self, n_systems: int, n_inputs: int, n_mfs: int, mf: str = "gbell",
                 order: int = 1, eps: float = 0.0, dtype: torch.dtype | None = None,
                 device: torch.device | str | None = None) -> None:
        super().__init__()
        if mf not in MF_TYPES:
            raise ValueError(f"expected mf to be one of {sorted(MF_TYPES)}, got {mf!r}")
        self.n_systems = n_systems
        self.n_inputs = n_inputs
        self.n_mfs = n_mfs
        self.mf_type = mf
        self.order = order
        self.eps = eps
        self.membership: MembershipFunction = make_membership(mf, n_systems, n_inputs, n_mfs,
                                                              dtype=dtype, device=device)
        self.log_domain = bool(self.membership.log_domain)
        self.rules = GridRules(n_inputs, n_mfs, dtype=self.membership.centre_param().dtype)
        self.rules.to(device)
        self.n_rules = self.rules.n_rules
        if self.n_rules > 4096:
            warnings.warn(f"{self.n_rules} rules per system (M**D = {n_mfs}**{n_inputs}); "
                          "grid partitions grow exponentially with the number of inputs",
                          stacklevel=2)
        self.consequent = SugenoConsequent(n_systems, self.n_rules, n_inputs, order,
                                           dtype=dtype, device=device)
        ref = self.consequent.theta
        self.register_buffer("input_lower", -torch.ones(n_systems, n_inputs, dtype=ref.dtype,
                                                        device=ref.device))
        self.register_buffer("input_upper", torch.ones(n_systems, n_inputs, dtype=ref.dtype,
                                                       device=ref.device))

    # -- tensor-only path (scriptable) ---------------------------------------
    def _transpose_input(self, x: Tensor) -> Tensor:
        """``(B, D)`` or ``(B, S, D)`` -> batch-innermost ``xt (S, D, B)``."""
        if x.dim() == 2 and x.size(1) == self.n_inputs:
            return x.t().unsqueeze(0).expand(self.n_systems, -1, -1)  # (S, D, B)
        if x.dim() == 3 and x.size(1) == self.n_systems and x.size(2) == self.n_inputs:
            return x.permute(1, 2, 0)  # (S, D, B)
        raise ValueError("expected x of shape (B, " + str(self.n_inputs) + ") or (B, "
                         + str(self.n_systems) + ", " + str(self.n_inputs) + "), got "
                         + str(list(x.shape)))

    def _firing(self, xt: Tensor) -> Tensor:
        """``xt (S, D, B) -> wbar (S, R, B)``.

        MFs that never vanish (gbell, gauss) go through the log domain
        (:meth:`GridRules.log_firing`); the others through the product chain and
        the epsilon-guarded normalisation.
        """
        if self.log_domain:
            return self.rules.log_firing(self.membership.log_grades(xt))
        return normalize_firing(self.rules(self.membership(xt)), self.eps)

    def normalized_firing(self, x: Tensor) -> Tensor:
        """``x: (B, D) | (B, S, D) -> wbar: (B, S, R)``."""
        return self._firing(self._transpose_input(x)).permute(2, 0, 1)

    def membership_grades(self, x: Tensor) -> Tensor:
        """``x: (B, D) | (B, S, D) -> mu: (B, S, D, M)``."""
        return self.membership(self._transpose_input(x)).permute(3, 0, 1, 2)

    def design_matrix_t(self, x: Tensor) -> Tensor:
        """Transposed least-squares design matrix: ``x -> At (S, R*P, B)``.

        The output is ``theta.reshape(S, 1, R*P) @ At``; this batch-innermost
        layout feeds ``At @ At^T`` without a copy.
        """
        xt = self._transpose_input(x)
        return self.consequent.design_matrix(self._firing(xt), xt)

    def design_matrix(self, x: Tensor) -> Tensor:
        """Least-squares rows for the consequents: ``x -> A (B, S, R*P)``."""
        return self.design_matrix_t(x).permute(2, 0, 1)

    def forward(self, x: Tensor) -> Tensor:
        """``x: (B, D) | (B, S, D) -> (B, S)``."""
        xt = self._transpose_input(x)  # (S, D, B)
        return self.consequent(self._firing(xt), xt).t()  # (B, S)

    # -- Python-side helpers ---------------------------------------------------
    @property
    @torch.jit.unused
    def n_consequent_params(self) -> int:
        """``R * P`` per system."""
        return self.n_rules * self.consequent.n_params

    @torch.jit.unused
    def premise_parameters(self) -> List[nn.Parameter]:
        """Premise parameters, each ``(S, D, M)``."""
        return self.membership.premise_parameters()

    @torch.jit.unused
    def init_from_data(self, x: Tensor) -> "ANFIS":
        """MATLAB ``genfis`` grid initialisation from data ``x: (N, D) | (N, S, D)``.

        Centres evenly spaced over each input's range, widths from the spacing,
        consequents zero; records the range in ``input_lower/upper``.
        """
        xt = self._transpose_input(torch.as_tensor(x, dtype=self.input_lower.dtype,
                                                   device=self.input_lower.device))
        lo = xt.amin(-1)  # (S, D)
        hi = xt.amax(-1)
        flat = (hi - lo) <= 0
        if bool(flat.any()):
            s, d = (int(i) for i in flat.nonzero()[0])
            raise ValueError(f"input {d} of system {s} has zero range ({float(lo[s, d])!r} "
                             "everywhere): expected inputs that vary; drop constant inputs")
        self.set_ranges_(lo, hi)
        self.membership.init_grid_(lo, hi)
        with torch.no_grad():
            self.consequent.theta.zero_()
        return self

    @torch.jit.unused
    def set_ranges_(self, lo: Tensor, hi: Tensor) -> None:
        """Record the input ranges ``lo, hi: (S, D)``."""
        with torch.no_grad():
            self.input_lower.copy_(lo)
            self.input_upper.copy_(hi)

    @torch.jit.unused
    def project_(self) -> None:
        """Restore premise validity (``a > 0``, ``b > 0``, ordered breakpoints)."""
        self.membership.project_()

    @torch.jit.unused
    def extra_repr(self) -> str:
        return (f"S={self.n_systems}, D={self.n_inputs}, M={self.n_mfs}, R={self.n_rules}, "
                f"mf={self.mf_type!r}, order={self.order}")
