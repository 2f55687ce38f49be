"""A bank's inference form for the planner's batch-1 step: every system reads its inputs from
columns of one flat feature row, and the whole bank runs as about a dozen tensor ops.

At batch 1 a planner step costs its number of tensor ops (a few microseconds each under
TorchScript), not arithmetic.  :class:`~anfis_torch.model.ANFIS` evaluates a bank in about
30 ops (the input's transposition and per-system gathers, the MF grades, the rule
incidence, the softmax, the consequents' batched product).  With the premises and
consequents fixed (inference), both linear parts fold into one matrix product of the flat
features:

* the MF arguments ``t = (x_d - c) / a = x_d / a - c / a`` of every system, input and MF,
* the rule outputs ``f_r = theta_r . [x, 1]`` of every system and rule,

are the columns of ``features (B, C) @ W (C, S*D*M + S*R) + bias``, ``W`` holding one
nonzero per MF column (``1 / a`` in the row of the feature the system's input reads) and the
consequent coefficients of the rule columns.  Then ``log mu`` (gbell: ``-softplus(b log t^2)``;
gauss: ``-t^2 / 2``), the rules' log strengths as one product with the rule incidence (the
sign and the gauss factor folded in), the softmax over the rules and the weighted sum of the
rule outputs: 13 ops for any ``S`` and ``C``.  The arithmetic is that of ``ANFIS.forward`` up to
rounding (``x / a - c / a`` for ``(x - c) / a``, the consequent's sum in another order):
``tests/training/test_flat_bank.py`` holds them to 1e-12 in float64.

Banks of other structures (scatter rule bases, other MFs or T-norms, ``NOT`` in a rule)
have no such form; :class:`FlatBank` then gathers the columns and calls the bank itself,
the same outputs by the other road (:attr:`FlatBank.folded` says which).
"""

from __future__ import annotations

from typing import Optional

import torch
from torch import Tensor, nn

from ..model import ANFIS
from ..rules import GridRules

__all__ = ["FlatBank"]


class FlatBank(nn.Module):
    """``row (B, C_in) -> (B, S)``: the bank's outputs, system ``s`` reading input ``d`` from
    feature column ``columns[s, d]`` of ``row @ projection`` (scriptable).

    Two linear maps fold into the same product: ``projection`` (C_in, C) turns the row the
    caller passes (C_in columns) into the features the systems read (e.g. fingertips into the
    fingertips relative to their centroid), and ``passthrough`` (C_in, S) adds ``row @
    passthrough`` to the outputs (e.g. a residual system's own input).  Folded, the output is
    ``sum_r wbar_r (f_r + row . passthrough_s)``: the same, the normalised strengths summing to one.

    Args:
        bank: an ANFIS bank of S systems with D inputs; its parameters are copied (later changes
            to ``bank`` do not reach this module).
        columns: (S, D) int64, the feature column of each system's input.
        n_features: C, the width of the feature row (every column index below it).
        projection: (C_in, C) or ``None`` (the identity: C_in = C).
        passthrough: (C_in, S) or ``None`` (nothing added).
    """

    def __init__(self, bank: ANFIS, columns: Tensor, n_features: int, projection: Optional[Tensor] = None,
                 passthrough: Optional[Tensor] = None) -> None:
        super().__init__()
        s, d = bank.n_systems, bank.n_inputs
        if tuple(columns.shape) != (s, d):
            raise ValueError(f"expected columns of shape (S, D) = ({s}, {d}), got {tuple(columns.shape)}")
        if int(columns.min()) < 0 or int(columns.max()) >= n_features:
            raise ValueError(f"expected feature columns in [0, {n_features}), got "
                             f"{int(columns.min())} .. {int(columns.max())}")
        dt, dev = bank.consequent.theta.dtype, bank.consequent.theta.device
        eye = torch.eye(n_features, dtype=dt, device=dev)
        proj = eye if projection is None else projection.detach().to(dtype=dt, device=dev)
        if proj.dim() != 2 or proj.size(1) != n_features:
            raise ValueError(f"expected a projection of shape (C_in, {n_features}), got {tuple(proj.shape)}")
        c_in = proj.size(0)
        through = (torch.zeros(c_in, s, dtype=dt, device=dev) if passthrough is None
                   else passthrough.detach().to(dtype=dt, device=dev))
        if tuple(through.shape) != (c_in, s):
            raise ValueError(f"expected a passthrough of shape (C_in, S) = ({c_in}, {s}), got {tuple(through.shape)}")
        self.n_systems = s
        self.n_features = int(c_in)
        mf = bank.mf_type
        self.folded = (bank.log_domain and isinstance(bank.rules, GridRules) and mf in ("gbell", "gauss")
                       and len(set(bank.mf_counts)) == 1)
        self.gbell = mf == "gbell"
        self.register_buffer("columns", columns.reshape(-1).to(torch.int64).to(dev).clone())  # (S * D,)
        # the fallback keeps the bank; the folded form does not need it (an empty stand-in)
        self.bank = bank if not self.folded else ANFIS(1, 1, 1, dtype=dt)
        self.n_mf_cols = 0
        self.n_mf_per_system = 0
        self.n_rules = 0
        if not self.folded:  # the fallback's own maps
            self.register_buffer("projection", proj.clone())
            self.register_buffer("passthrough", through.clone())
            self.register_buffer("weight", torch.zeros(n_features, 0, dtype=dt, device=dev))
            self.register_buffer("bias", torch.zeros(0, dtype=dt, device=dev))
            self.register_buffer("b", torch.zeros(0, dtype=dt, device=dev))
            self.register_buffer("incidence", torch.zeros(0, 0, dtype=dt, device=dev))
            return
        m, r = bank.n_mfs, bank.n_rules
        with torch.no_grad():
            mem = bank.membership
            if self.gbell:
                a, c, b = mem.a.detach(), mem.c.detach(), mem.b.detach()  # (S, D, M)
            else:
                a, c, b = mem.sigma.detach(), mem.c.detach(), torch.zeros_like(mem.c)
            inv_a = (1.0 / a).to(dt)
            theta = bank.consequent.theta.detach().to(dt)  # (S, R, P)
            n_mf = s * d * m
            kw = dict(dtype=dt, device=theta.device)
            weight = torch.zeros(n_features, n_mf + s * r, **kw)
            bias = torch.zeros(n_mf + s * r, **kw)
            col = columns.to(torch.int64).tolist()
            for si in range(s):
                for di in range(d):
                    k = (si * d + di) * m
                    weight[col[si][di], k:k + m] = inv_a[si, di]
                    bias[k:k + m] = -c[si, di] * inv_a[si, di]
                    if bank.order == 1:
                        weight[col[si][di], n_mf + si * r:n_mf + (si + 1) * r] += theta[si, :, di]
                bias[n_mf + si * r:n_mf + (si + 1) * r] = theta[si, :, -1]
            # log w = incidence . log mu per system; gbell log mu = -softplus(z), gauss -t^2 / 2
            inc = bank.rules.incidence.detach().to(dt).to(theta.device).t()  # (D*M, R)
            scale = -1.0 if self.gbell else -0.5
            # the caller's row -> the systems' features, and each output's passthrough in its rules
            weight = proj @ weight
            weight[:, n_mf:] += through.repeat_interleave(r, dim=1)
        self.register_buffer("projection", torch.zeros(0, 0, dtype=dt, device=dev))
        self.register_buffer("passthrough", torch.zeros(0, 0, dtype=dt, device=dev))
        self.n_mf_cols = n_mf
        self.register_buffer("weight", weight)
        self.register_buffer("bias", bias)
        self.register_buffer("b", b.reshape(-1).to(dt).clone())  # (S * D * M,)
        self.register_buffer("incidence", (inc * scale).contiguous())
        self.n_mf_per_system = d * m
        self.n_rules = r

    def forward(self, features: Tensor) -> Tensor:
        """``features (B, C_in) -> (B, S)``: the caller's row (``row @ projection`` the features)."""
        if features.dim() != 2 or features.size(1) != self.n_features:
            raise ValueError("expected features of shape (B, " + str(self.n_features) + "), got "
                             + str(list(features.shape)))
        n = features.size(0)
        if not self.folded:
            x = torch.mm(features, self.projection).index_select(1, self.columns).view(n, self.n_systems, -1)
            return self.bank(x) + torch.mm(features, self.passthrough)  # (B, S)
        s = self.n_systems
        # mm, then add: TorchScript decomposes addmm so (its DecomposeOps pass), and MKL's fused bias rounds
        # differently on some CPUs (AVX2): eager and scripted planners then differ in the last bit
        t, f = (torch.mm(features, self.weight) + self.bias).split([self.n_mf_cols, s * self.n_rules], 1)
        if self.gbell:  # the floor of t^2 and the softplus threshold as GBellMF.log_grades
            g = torch.nn.functional.softplus(torch.xlogy(self.b, torch.square(t).clamp_min(1e-30)), 1.0, 30.0)
        else:
            g = torch.square(t)
        log_w = torch.mm(g.view(n * s, self.n_mf_per_system), self.incidence)  # (B * S, R)
        return torch.bmm(torch.softmax(log_w, -1).unsqueeze(1), f.reshape(n * s, self.n_rules, 1)).view(n, s)
