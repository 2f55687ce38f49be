"""Premise (membership-function) optimisers for the hybrid rule, per system.

Both optimisers read ``p.grad`` of the premise parameters (each ``(S, D, M)``)
and keep their adaptive state as ``(S,)`` or parameter-shaped tensors, so ``S``
systems adapt independently inside one batched update.

Parameters measured in input units (centres, widths) can be optimised in
range-scaled coordinates ``u = p / span`` (``span`` the input's data range): the
learning rate or step length then means "fraction of the input range", the
same for an input in metres as for one in degrees.
"""

from __future__ import annotations

from typing import List, Sequence

import torch
from torch import Tensor

__all__ = ["PremiseOptimizer", "AdamPremise", "JangStep", "make_premise_optimizer"]


class PremiseOptimizer:
    """Base: ``step(train_rmse (S,))`` updates the parameters from their ``.grad``.

    Args:
        params: premise parameters, each ``(S, D, M)``.
        scales: per-parameter scales broadcastable to ``(S, D, M)`` (1 = raw units).
    """

    def __init__(self, params: Sequence[Tensor], scales: Sequence[Tensor] | None = None) -> None:
        self.params = list(params)
        if not self.params:
            raise ValueError("expected at least one premise parameter, got none")
        self.n_systems = self.params[0].shape[0]
        ones = [torch.ones(1, 1, 1, dtype=p.dtype, device=p.device) for p in self.params]
        self.scales = [s.to(p.dtype) for s, p in zip(scales, self.params)] if scales else ones
        if len(self.scales) != len(self.params):
            raise ValueError(f"expected {len(self.params)} scales, got {len(self.scales)}")

    @property
    def step_size(self) -> Tensor:  # pragma: no cover - abstract
        """The step size used by the next update, ``(S,)``."""
        raise NotImplementedError

    def step(self, train_rmse: Tensor) -> None:  # pragma: no cover - abstract
        raise NotImplementedError

    def _grads(self) -> List[Tensor]:
        return [p.grad if p.grad is not None else torch.zeros_like(p) for p in self.params]

    def state_dict(self) -> dict:
        return {}

    def load_state_dict(self, state: dict) -> None:
        for k, v in state.items():
            setattr(self, k, v)


class AdamPremise(PremiseOptimizer):
    """Adam (Kingma & Ba 2015) in range-scaled coordinates.

    The update of each element is ``lr * span * mhat / (sqrt(vhat) + eps)``; Adam is
    element-wise, so systems never interact.
    """

    def __init__(self, params: Sequence[Tensor], scales: Sequence[Tensor] | None = None,
                 lr: float = 0.01, betas: tuple[float, float] = (0.9, 0.999),
                 eps: float = 1e-8) -> None:
        super().__init__(params, scales)
        if lr <= 0:
            raise ValueError(f"expected lr > 0, got {lr}")
        self.lr = lr
        self.betas = betas
        self.eps = eps
        self.t = 0
        self.m = [torch.zeros_like(p) for p in self.params]
        self.v = [torch.zeros_like(p) for p in self.params]
        p0 = self.params[0]
        self._lr = torch.full((self.n_systems,), lr, dtype=p0.dtype, device=p0.device)

    @property
    def step_size(self) -> Tensor:
        return self._lr

    @torch.no_grad()
    def step(self, train_rmse: Tensor) -> None:
        b1, b2 = self.betas
        self.t += 1
        c1 = 1 - b1 ** self.t
        c2 = 1 - b2 ** self.t
        for p, g, s, m, v in zip(self.params, self._grads(), self.scales, self.m, self.v):
            gu = g * s  # gradient in scaled coordinates u = p / s
            m.mul_(b1).add_(gu, alpha=1 - b1)
            v.mul_(b2).addcmul_(gu, gu, value=1 - b2)
            p.sub_(self.lr * s * (m / c1) / ((v / c2).sqrt() + self.eps))

    def state_dict(self) -> dict:
        return {"t": self.t, "m": [x.clone() for x in self.m], "v": [x.clone() for x in self.v]}


class JangStep(PremiseOptimizer):
    """Jang's normalised gradient step with the step-size rule (Jang 1993, §IV.B).

    ``delta alpha = -k_s * g / ||g||_s`` per system ``s`` (the norm over all of that
    system's premise parameters), so ``k_s`` is the length of the step in
    parameter space.  After each epoch, as MATLAB's ``anfis`` (stepsize.c):

    * decrease ``k_s *= decrease`` if the last five training errors went down,
      up, down, up (``e[i] < e[i-1] > e[i-2] < e[i-3] > e[i-4]``) and at least
      four epochs passed since the last decrease; the increase test is then
      skipped;
    * otherwise increase ``k_s *= increase`` after four straight decreases
      (``e[i] < e[i-1] < ... < e[i-4]``), at most every four epochs.

    State is ``(S,)`` tensors: ``k``, the last five errors, the epoch counter and
    the epochs of the last increase/decrease.  ``scaled=False`` (default) steps in
    raw parameter units exactly like MATLAB; ``scaled=True`` in range-scaled ones.
    """

    def __init__(self, params: Sequence[Tensor], scales: Sequence[Tensor] | None = None,
                 initial_step: float = 0.01, increase: float = 1.1, decrease: float = 0.9,
                 scaled: bool = False) -> None:
        super().__init__(params, scales if scaled else None)
        if initial_step <= 0:
            raise ValueError(f"expected initial_step > 0, got {initial_step}")
        p0 = self.params[0]
        kw = dict(device=p0.device)
        self.k = torch.full((self.n_systems,), initial_step, dtype=p0.dtype, **kw)
        self.increase = increase
        self.decrease = decrease
        self.errors = torch.full((self.n_systems, 5), float("nan"), dtype=p0.dtype, **kw)
        self.epoch = 0
        self.last_inc = torch.zeros(self.n_systems, dtype=torch.long, **kw)
        self.last_dec = torch.zeros(self.n_systems, dtype=torch.long, **kw)

    @property
    def step_size(self) -> Tensor:
        return self.k

    @torch.no_grad()
    def step(self, train_rmse: Tensor) -> None:
        grads = [g * s for g, s in zip(self._grads(), self.scales)]  # scaled coordinates
        sq = torch.zeros_like(self.k)
        for g in grads:
            sq += (g * g).flatten(1).sum(-1)
        norm = sq.sqrt()  # (S,)
        coef = torch.where(norm > 0, self.k / torch.where(norm > 0, norm, torch.ones_like(norm)),
                           torch.zeros_like(norm))  # (S,)
        for p, g, s in zip(self.params, grads, self.scales):
            p.sub_(coef[:, None, None] * g * s)
        self._update_step_size(train_rmse.to(self.k.dtype))

    def _update_step_size(self, e_now: Tensor) -> None:
        """The step-size rule after epoch ``self.epoch`` with its error ``e_now (S,)``."""
        self.errors = torch.cat([self.errors[:, 1:], e_now[:, None]], dim=1)  # (S, 5), newest last
        i = self.epoch
        if i >= 4:
            e = self.errors.flip(1)  # e[:, j] = error of epoch i - j
            down_up = (e[:, 0] < e[:, 1]) & (e[:, 1] > e[:, 2]) & (e[:, 2] < e[:, 3]) \
                & (e[:, 3] > e[:, 4])
            dec = down_up & (i - self.last_dec >= 4)
            falling = (e[:, 0] < e[:, 1]) & (e[:, 1] < e[:, 2]) & (e[:, 2] < e[:, 3]) \
                & (e[:, 3] < e[:, 4])
            inc = ~dec & falling & (i - self.last_inc >= 4)
            self.k = torch.where(dec, self.k * self.decrease,
                                 torch.where(inc, self.k * self.increase, self.k))
            self.last_dec = torch.where(dec, torch.full_like(self.last_dec, i), self.last_dec)
            self.last_inc = torch.where(inc, torch.full_like(self.last_inc, i), self.last_inc)
        self.epoch += 1

    def state_dict(self) -> dict:
        return {"k": self.k.clone(), "errors": self.errors.clone(), "epoch": self.epoch,
                "last_inc": self.last_inc.clone(), "last_dec": self.last_dec.clone()}


def make_premise_optimizer(name: str, params: Sequence[Tensor], scales: Sequence[Tensor],
                           lr: float | None = None, **kwargs) -> PremiseOptimizer:
    """``"adam"`` (``lr`` default 0.01 of the input range) or ``"jang"`` (``lr`` = the
    initial step, default 0.01 as MATLAB)."""
    if name == "adam":
        return AdamPremise(params, scales, lr=0.01 if lr is None else lr, **kwargs)
    if name == "jang":
        return JangStep(params, scales, initial_step=0.01 if lr is None else lr, **kwargs)
    raise ValueError(f"expected optimizer 'adam' or 'jang', got {name!r}")
