"""Lightning wrapper around the hybrid learner: a thin driver, no second copy of the math.

Each epoch, per bank (``ik`` and the six ``pp_*`` banks):

* ``on_train_epoch_start``: least squares for the consequents over all training
  chunks (:meth:`HybridLearner.solve_consequents`);
* ``training_step``: accumulate the premise gradient of one chunk
  (:meth:`HybridLearner.backward_batch`), manual optimisation;
* ``validation_step``: validation SSE at the same parameters;
* ``on_train_epoch_end``: record per-system errors, keep each system's best
  epoch, premise step (:meth:`HybridLearner.premise_step`), log
  ``train/rmse/<bank>/<system>`` and ``val/rmse/<bank>/<system>``.

Checkpoints hold the banks and, per bank, the learner's state (error
histories, each system's best epoch and parameters, the premise optimiser's
state, the premises of the last epoch), so ``trainer.fit(..., ckpt_path=...)``
resumes an interrupted run to the same result.  A checkpoint written after
:meth:`on_fit_end` holds the restored banks (what was evaluated and exported).

Data-parallel (``trainer.strategy=ddp``, see configs/trainer/ddp.yaml): each
process gets every ``W``-th chunk (the data module's ``chunks`` and loaders);
the learners all-reduce the Gram sums before each solve and, at the epoch's end,
the SSE, the sample counts and the premise gradients (one collective per bank),
so every rank takes the same step.  The hybrid rule does its own reductions, so
the DDP wrapper is told to sync nothing (as inside ``DistributedDataParallel.no_sync``).
"""

from __future__ import annotations

import math
import warnings
from typing import Any, Dict, List, Mapping, Optional, Sequence, Union

import lightning as L
import torch
from torch import Tensor, nn

from .. import distributed as dist_utils
from ..checks import parse_dtype
from ..hybrid import History, HybridLearner
from ..lse import make_solver
from ..membership import MF_TYPES
from ..model import ANFIS
from ..premise import make_premise_optimizer
from ..rules import mf_counts_of

__all__ = ["HybridANFISModule", "MAX_GRAM_BYTES"]

#: Largest Gram-matrix memory of one bank that :meth:`HybridANFISModule.build` accepts (bytes).
MAX_GRAM_BYTES = 4e9


def _is_int(v) -> bool:
    return isinstance(v, int) and not isinstance(v, bool)


#: the banks of one fingertip's joints and contact normals (``model.ik_n_mfs``)
FINGERTIP_BANKS = ("ik", "normal")


def _valid_mf_counts(n_mfs: Any) -> bool:
    """Whether ``n_mfs`` is a grid's MF count: an integer >= 2, or a non-empty list of them."""
    counts = [n_mfs] if _is_int(n_mfs) else list(n_mfs) if isinstance(n_mfs, Sequence) and \
        not isinstance(n_mfs, str) else None
    return bool(counts) and all(_is_int(m) and m >= 2 for m in counts)


def _mf_counts(n_mfs: Any) -> Union[int, List[int]]:
    """A config's MF count as ANFIS takes it: an int, or a list of ints (Hydra's ListConfig too)."""
    return int(n_mfs) if _is_int(n_mfs) else [int(m) for m in n_mfs]


class HybridANFISModule(L.LightningModule):
    """Banks of ANFIS systems trained by the hybrid rule under Lightning.

    Args:
        n_mfs, mf, order: structure of every system (paper: 2 gbell MFs, first order);
            ``n_mfs`` may be a list (MFs per input); ``mf=None``: gbell on a grid, gauss on
            a scatter base (MATLAB's defaults).
        ik_n_mfs: a grid's MFs per input for the IK and contact-normal banks, the maps of one
            fingertip that the rotation does not shape (``None``: ``n_mfs``; a scatter
            partition ignores it, as it does ``n_mfs``).  They stay one
            structure, so that the planner evaluates them in one stacked call.
        partition: ``"grid"``, ``"subclust"`` or ``"fcm"`` (scatter bases, one rule per
            cluster of ``[x, y]``: MATLAB ``genfis2`` / ``genfis3``); ``n_rules``: their rule
            count (``subclust`` with ``None``: MATLAB's own count per system);
            ``subclust``, ``fcm``: the clustering options (:data:`anfis_torch.model.CLUSTER_OPTIONS`).
        optimizer: ``"adam"`` or ``"jang"``; ``lr``: its learning rate / initial step;
        scaled: range-scaled premise coordinates (``None``: Adam yes, Jang no).
        ridge, solver: consequent least squares of the IK bank.
        pp_ridge, pp_solver: the same for the PP banks (default: ridge toward the pooled
            linear model, which a rotation in the pivot's frame is).
        restore: ``"best"`` or ``"last"``.
        select_on: what picks each system's best epoch: ``"train"`` error (MATLAB's
            ``fis``) or ``"val"`` error (MATLAB's ``chkFIS``; use with validation
            sequences, never with the held-out object).
        dtype: ``"float64"`` or ``"float32"``.

    Call :meth:`build` with the bank layout (``{name: (S, D, system_names)}``)
    before fitting; the data module's ``setup`` provides it.
    """

    def __init__(self, n_mfs: Union[int, Sequence[int]] = 2, mf: Optional[str] = None, order: int = 1,
                 optimizer: str = "adam",
                 lr: Optional[float] = None, scaled: Optional[bool] = None, ridge: float = 1e-10,
                 solver: str = "cholesky", pp_ridge: float = 0.1, pp_solver: str = "pooled",
                 restore: str = "best", select_on: str = "train",
                 dtype: str = "float64", partition: str = "grid", n_rules: Optional[int] = None,
                 subclust: Optional[Mapping[str, Any]] = None, fcm: Optional[Mapping[str, Any]] = None,
                 ik_n_mfs: Union[None, int, Sequence[int]] = None) -> None:
        super().__init__()
        if partition not in ("grid", "subclust", "fcm"):
            raise ValueError(f"expected model.partition 'grid', 'subclust' or 'fcm', got {partition!r}")
        if partition == "grid" and not _valid_mf_counts(n_mfs):
            raise ValueError(f"expected model.n_mfs an integer >= 2 (or a list of them, one per input: the grid "
                             f"initialisation spreads n_mfs centres over each input's range), got {n_mfs!r}")
        if partition == "grid" and ik_n_mfs is not None and not _valid_mf_counts(ik_n_mfs):
            raise ValueError(f"expected model.ik_n_mfs null, an integer >= 2 or a list of them, got {ik_n_mfs!r}")
        if n_rules is not None and (not _is_int(n_rules) or n_rules < 1):
            raise ValueError(f"expected model.n_rules an integer >= 1 or null, got {n_rules!r}")
        if partition == "fcm" and n_rules is None:
            raise ValueError("expected model.n_rules for model.partition=fcm (fuzzy c-means needs the number of "
                             "clusters; subclust finds its own), got null")
        if mf is not None and mf not in MF_TYPES:
            raise ValueError(f"expected model.mf one of {sorted(MF_TYPES)}, got {mf!r} (null: gbell on a grid, "
                             "gauss on subclust/fcm, as MATLAB)")
        if order not in (0, 1) or not _is_int(order):
            raise ValueError(f"expected model.order 0 (constant) or 1 (linear consequents), got {order!r}")
        if optimizer not in ("adam", "jang"):
            raise ValueError(f"expected model.optimizer 'adam' or 'jang', got {optimizer!r}")
        for key, v in (("solver", solver), ("pp_solver", pp_solver)):
            if v not in ("cholesky", "eigh", "pooled"):
                raise ValueError(f"expected model.{key} 'cholesky', 'eigh' or 'pooled', got {v!r}")
        for key, v in (("ridge", ridge), ("pp_ridge", pp_ridge)):
            if not isinstance(v, (int, float)) or isinstance(v, bool) or not v >= 0:
                raise ValueError(f"expected model.{key} a number >= 0, got {v!r}")
        if lr is not None and (not isinstance(lr, (int, float)) or isinstance(lr, bool) or not lr > 0):
            raise ValueError(f"expected model.lr a number > 0 or null, got {lr!r}")
        if restore not in ("best", "last"):
            raise ValueError(f"expected model.restore 'best' or 'last', got {restore!r}")
        if select_on not in ("train", "val"):
            raise ValueError(f"expected select_on 'train' or 'val', got {select_on!r}")
        parse_dtype(dtype)
        self.save_hyperparameters()
        self.automatic_optimization = False
        self.banks = nn.ModuleDict()
        self._layout: Dict[str, tuple] = {}
        self.system_names: Dict[str, List[str]] = {}
        self.learners: Dict[str, HybridLearner] = {}
        self._train_sse: Dict[str, Tensor] = {}
        self._val_sse: Dict[str, Tensor] = {}
        self._n_train: Dict[str, int] = {}
        self._n_val: Dict[str, int] = {}
        self.histories: Dict[str, History] = {}
        self._resume: Optional[Dict[str, dict]] = None  # learner states from a checkpoint, until on_fit_start
        self._last_epoch_params: Dict[str, List[Tensor]] = {}  # premises + consequents before the best restore
        self.restored = False  # the banks hold each system's restored epoch (after on_fit_end)

    @property
    def torch_dtype(self) -> torch.dtype:
        return parse_dtype(self.hparams.dtype)

    def _bank_kwargs(self) -> Dict[str, Any]:
        hp = self.hparams
        part = hp.partition
        opts = hp.get(part) if part in ("subclust", "fcm") else None
        kw: Dict[str, Any] = {"mf": hp.mf, "order": hp.order, "dtype": self.torch_dtype, "partition": part}
        if part == "grid":
            kw["n_mfs"] = _mf_counts(hp.n_mfs)
        else:
            kw["n_rules"] = hp.n_rules
            # plain values (Hydra hands over DictConfig / ListConfig)
            kw["cluster_options"] = {k: (list(v) if isinstance(v, Sequence) and not isinstance(v, str) else v)
                                     for k, v in dict(opts).items()} if opts else None
        return kw

    def _mf_key(self, name: str) -> str:
        """The hyperparameter that sets bank ``name``'s MF counts: ``ik_n_mfs`` for the IK and normal
        banks where it is given, else ``n_mfs``."""
        return "ik_n_mfs" if name in FINGERTIP_BANKS and self.hparams.get("ik_n_mfs") is not None else "n_mfs"

    def _kwargs_of(self, name: str, kw: Dict[str, Any]) -> Dict[str, Any]:
        """The bank keywords of bank ``name``: :meth:`_bank_kwargs` with its own MF counts (:meth:`_mf_key`)."""
        key = self._mf_key(name)
        return kw if key == "n_mfs" or kw["partition"] != "grid" else {**kw, "n_mfs": _mf_counts(self.hparams[key])}

    def build(self, layout: Dict[str, tuple]) -> None:
        """Create the banks: ``layout[name] = (S, D, system_names)``.

        Refuses a structure whose least squares would not fit in memory (the Gram
        matrices ``(S, R P, R P)`` in float64, at most :data:`MAX_GRAM_BYTES`), before
        any data are made.  Subtractive clustering with MATLAB's own rule counts
        (``n_rules=None``) creates its banks in :meth:`init_from_data` (the counts come
        from the data).
        """
        hp = self.hparams
        kw = self._bank_kwargs()
        for name, (s, d, _) in layout.items():
            if kw["partition"] == "grid":
                key = self._mf_key(name)
                counts = mf_counts_of(d, self._kwargs_of(name, kw)["n_mfs"])
                r, what = math.prod(counts), f"model.{key} = {hp[key]}"
            elif kw["n_rules"] is not None:
                r, what = kw["n_rules"], f"model.n_rules = {kw['n_rules']}"
            else:
                continue
            rp = r * (d + 1 if hp.order == 1 else 1)
            need = s * rp * rp * 8
            if need > MAX_GRAM_BYTES:
                raise ValueError(
                    f"expected banks whose least squares fit in memory, got {what}: {r} rules per "
                    f"system, a ({rp} x {rp}) Gram matrix each, {need / 1e9:.1f} GB for the {s} systems of bank "
                    f"{name!r} (at most {MAX_GRAM_BYTES / 1e9:.0f} GB); use fewer MFs per input or fewer rules")
        self._layout = dict(layout)
        for name, (s, d, names) in layout.items():
            if kw["partition"] != "subclust" or kw.get("n_rules") is not None:
                self.banks[name] = ANFIS(s, d, **self._kwargs_of(name, kw))
            self.system_names[name] = list(names)

    def init_from_data(self, train_x: Dict[str, Tensor], train_y: Optional[Dict[str, Tensor]] = None) -> None:
        """Initialise each bank from its training data: MATLAB genfis grid partition of the
        inputs, or clustering of inputs and targets (``train_y``) for ``subclust`` / ``fcm``."""
        kw = self._bank_kwargs()
        for name in self._layout:
            x = train_x[name].to(self.torch_dtype)
            y = None if train_y is None else train_y[name].to(self.torch_dtype)
            if name not in self.banks:  # subclust, MATLAB's rule count per system
                if y is None:
                    raise ValueError("expected train_y: subtractive clustering clusters inputs and targets")
                self.banks[name] = ANFIS.from_data(x, y, **{k: v for k, v in kw.items() if k != "n_mfs"})
            else:
                self.banks[name].init_from_data(x, y)

    def structure(self) -> Dict[str, Any]:
        """The rule base of the banks, for the run report: ``partition``, ``mf``, ``n_mfs`` (a count,
        a list per input, or a phrase for a clustered base; the PP banks'), ``rules`` (the most of any
        bank) and ``ik_n_mfs`` / ``ik_rules`` (the IK and normal banks')."""
        ik = self.banks["ik"]
        pp = next((b for n, b in self.banks.items() if n not in FINGERTIP_BANKS), ik)
        rules = max(b.n_rules for b in self.banks.values())
        n_mfs = f"{rules} (one per rule, {ik.partition})" if ik.is_scatter else pp.config()["n_mfs"]
        ik_mfs = f"{ik.n_rules} (one per rule, {ik.partition})" if ik.is_scatter else ik.config()["n_mfs"]
        return {"partition": ik.partition, "mf": ik.mf_type, "n_mfs": n_mfs, "rules": rules,
                "ik_n_mfs": ik_mfs, "ik_rules": ik.n_rules}

    def configure_optimizers(self):
        """None: the hybrid rule updates the parameters itself (manual optimisation); the
        premise optimisers are made in :meth:`on_fit_start` and saved with the learners."""
        return None

    def on_fit_start(self) -> None:
        hp = self.hparams
        for name, bank in self.banks.items():
            span = (bank.input_upper - bank.input_lower)
            scaled = (hp.optimizer == "adam") if hp.scaled is None else hp.scaled
            scales = bank.membership.scale_tensors(span) if scaled else None
            kwargs = {"scaled": scaled} if hp.optimizer == "jang" else {}
            opt = make_premise_optimizer(hp.optimizer, bank.premise_parameters(), scales, lr=hp.lr, **kwargs)
            kind, ridge = (hp.solver, hp.ridge) if name == "ik" else (hp.pp_solver, hp.pp_ridge)
            solver = make_solver(kind, ridge, bank.consequent.n_params)
            self.learners[name] = HybridLearner(bank, opt, solver, restore=hp.restore)
        if self._resume is not None:
            for name, state in self._resume.items():
                _load_learner(self.learners[name], state)
            self._resume = None
        self.restored = False
        self._ddp_syncs_nothing()

    def _ddp_syncs_nothing(self) -> None:
        """Under DDP: no gradient all-reduce in backward, no buffer broadcast in forward (the
        learners reduce what the hybrid rule sums; gradients here are sums, never means);
        check that every rank built the same banks."""
        wrapper = getattr(self.trainer.strategy, "model", None) if self._trainer is not None else None
        if isinstance(wrapper, nn.parallel.DistributedDataParallel):
            wrapper.require_backward_grad_sync = False
            wrapper.broadcast_buffers = False
        if dist_utils.active():
            layout = {f"{name} systems": b.n_systems for name, b in self.banks.items()}
            dist_utils.check_same({"banks": len(self.banks), **layout}, "training module")
            # the logged errors are sums over all ranks already, the same on every rank: Lightning's
            # advice to average them over the ranks (sync_dist=True, one collective per value) does not apply
            warnings.filterwarnings("ignore", message=r"It is recommended to use `self\.log\(.*sync_dist=True")

    def _dm(self):
        return self.trainer.datamodule

    def on_train_epoch_start(self) -> None:
        dm = self._dm()
        for name, learner in self.learners.items():
            learner.solve_consequents(dm.chunks(name, "train", self.device))
            learner.zero_grad()
            self._train_sse[name] = torch.zeros(self.banks[name].n_systems, dtype=torch.float64,
                                                device=self.device)
            self._n_train[name] = 0

    def training_step(self, batch: Dict[str, tuple], batch_idx: int) -> None:
        with torch.enable_grad():
            for name, (x, y) in batch.items():
                self._train_sse[name] += self.learners[name].backward_batch(x, y).to(torch.float64)
                self._n_train[name] += x.shape[0]

    def on_validation_model_zero_grad(self) -> None:
        """Keep the epoch's accumulated premise gradient through the validation loop
        (Lightning releases gradients there by default); the step comes after it."""

    def on_validation_epoch_start(self) -> None:
        for name, bank in self.banks.items():
            self._val_sse[name] = torch.zeros(bank.n_systems, dtype=torch.float64, device=self.device)
            self._n_val[name] = 0

    def validation_step(self, batch: Dict[str, tuple], batch_idx: int) -> None:
        for name, (x, y) in batch.items():
            err = (self.banks[name](x) - y).to(torch.float64)
            self._val_sse[name] += (err * err).sum(0)
            self._n_val[name] += x.shape[0]

    def on_train_epoch_end(self) -> None:
        logs: Dict[str, float] = {}
        for name, learner in self.learners.items():
            sse, n = learner.reduce_epoch(self._train_sse[name], self._n_train[name])  # sums over the ranks
            train = (sse / max(n, 1)).sqrt()
            val = None
            if name in self._val_sse:  # every rank ran the validation loop (same number of steps)
                vsse, nv = learner.reduce_epoch(self._val_sse.pop(name), self._n_val[name], gradients=False)
                if nv:
                    val = (vsse / nv).sqrt()
            learner.record(train, val, select_on_val=self.hparams.select_on == "val")
            for s, sys_name in enumerate(self.system_names[name]):
                logs[f"train/rmse/{name}/{sys_name}"] = float(train[s])
                if val is not None:
                    logs[f"val/rmse/{name}/{sys_name}"] = float(val[s])
            logs[f"train/rmse_mean/{name}"] = float(train.mean())
            if val is not None:
                logs[f"val/rmse_mean/{name}"] = float(val.mean())
            learner.premise_step(train)
            self._n_val[name] = 0
        if self.logger is not None:  # logger=none: nothing to log to (Lightning would warn per key)
            self.log_dict(logs, on_epoch=True, logger=True)

    def on_fit_end(self) -> None:
        dm = self._dm()
        for name, learner in self.learners.items():
            self._last_epoch_params[name] = _params(learner.model)
            learner.finish(dm.chunks(name, "train", self.device))
            self.histories[name] = learner.history(0.0)
        self.restored = True

    # -- checkpoints: the bank layout (a checkpoint rebuilds alone) and the learners ----
    def on_save_checkpoint(self, checkpoint: dict) -> None:
        checkpoint["bank_layout"] = {name: (b.n_systems, b.n_inputs, self.system_names[name])
                                     for name, b in self.banks.items()}
        checkpoint["bank_config"] = {name: b.config() for name, b in self.banks.items()}
        checkpoint["hybrid"] = {name: _learner_state(learner, self._last_epoch_params.get(name) if self.restored else None)
                                for name, learner in self.learners.items()}
        checkpoint["hybrid_restored"] = self.restored

    def on_load_checkpoint(self, checkpoint: dict) -> None:
        if not self.banks:
            self.build(checkpoint["bank_layout"])
            for name, config in checkpoint.get("bank_config", {}).items():  # the exact structure
                self.banks[name] = ANFIS(**config, dtype=self.torch_dtype)
        self._resume = checkpoint.get("hybrid") or None


def _params(model: ANFIS) -> List[Tensor]:
    return [p.detach().clone() for p in model.premise_parameters()] + [model.consequent.theta.detach().clone()]


def _learner_state(learner: HybridLearner, last_epoch: Optional[List[Tensor]]) -> dict:
    """What a :class:`HybridLearner` needs to go on where it stopped (plain tensors, lists, numbers)."""
    return {
        "train_rmse": [t.clone() for t in learner.train_rmse],
        "val_rmse": [t.clone() for t in learner.val_rmse],
        "step_sizes": [t.clone() for t in learner.step_sizes],
        "best_error": learner.best_error.clone(),
        "best_epoch": learner.best_epoch.clone(),
        "best_state": None if learner.best_state is None else [t.clone() for t in learner.best_state],
        "selected_on": learner.selected_on,
        "optimizer": learner.optimizer.state_dict(),
        "last_epoch_params": last_epoch,  # set when the banks were restored to their best epochs
    }


@torch.no_grad()
def _load_learner(learner: HybridLearner, state: dict) -> None:
    learner.train_rmse = list(state["train_rmse"])
    learner.val_rmse = list(state["val_rmse"])
    learner.step_sizes = list(state["step_sizes"])
    learner.best_error = state["best_error"].to(learner.best_error)
    learner.best_epoch = state["best_epoch"].to(learner.best_epoch)
    learner.best_state = None if state["best_state"] is None else list(state["best_state"])
    learner.selected_on = state["selected_on"]
    learner.optimizer.load_state_dict(state["optimizer"])
    if state.get("last_epoch_params") is not None:  # training goes on from the last epoch, not the restored one
        params = learner.model.premise_parameters() + [learner.model.consequent.theta]
        for p, v in zip(params, state["last_epoch_params"]):
            p.copy_(v)
