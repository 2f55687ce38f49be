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
"""

from __future__ import annotations

from typing import Dict, List, Optional

import lightning as L
import torch
from torch import Tensor, nn

from ..checks import parse_dtype
from ..hybrid import History, HybridLearner
from ..lse import make_solver
from ..model import ANFIS
from ..premise import make_premise_optimizer

__all__ = ["HybridANFISModule"]


class HybridANFISModule(L.LightningModule):
    """Banks of ANFIS systems trained by the hybrid rule under Lightning.

    Args:
        n_mfs, mf, order: structure of every system (paper: 2 gbell MFs, first order).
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

    def __init__(self, n_mfs: int = 2, mf: str = "gbell", order: int = 1, optimizer: str = "adam",
                 lr: Optional[float] = None, scaled: Optional[bool] = None, ridge: float = 1e-10,
                 solver: str = "cholesky", pp_ridge: float = 1e-6, pp_solver: str = "pooled",
                 restore: str = "best", select_on: str = "train",
                 dtype: str = "float64") -> None:
        super().__init__()
        if select_on not in ("train", "val"):
            raise ValueError(f"expected select_on 'train' or 'val', got {select_on!r}")
        self.save_hyperparameters()
        self.automatic_optimization = False
        self.banks = nn.ModuleDict()
        self.system_names: Dict[str, List[str]] = {}
        self.learners: Dict[str, HybridLearner] = {}
        self._train_sse: Dict[str, Tensor] = {}
        self._val_sse: Dict[str, Tensor] = {}
        self._n_train: Dict[str, int] = {}
        self._n_val: Dict[str, int] = {}
        self.histories: Dict[str, History] = {}

    @property
    def torch_dtype(self) -> torch.dtype:
        return parse_dtype(self.hparams.dtype)

    def build(self, layout: Dict[str, tuple]) -> None:
        """Create the banks: ``layout[name] = (S, D, system_names)``."""
        hp = self.hparams
        for name, (s, d, names) in layout.items():
            self.banks[name] = ANFIS(s, d, hp.n_mfs, mf=hp.mf, order=hp.order, dtype=self.torch_dtype)
            self.system_names[name] = list(names)

    def init_from_data(self, train_x: Dict[str, Tensor]) -> None:
        """MATLAB genfis grid initialisation of each bank from its training inputs."""
        for name, bank in self.banks.items():
            bank.init_from_data(train_x[name].to(self.torch_dtype))

    def configure_optimizers(self):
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
            train = (self._train_sse[name] / max(self._n_train[name], 1)).sqrt()
            val = None
            if self._n_val.get(name):
                val = (self._val_sse[name] / self._n_val[name]).sqrt()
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
        self.log_dict(logs, on_epoch=True, logger=True)

    def on_fit_end(self) -> None:
        dm = self._dm()
        for name, learner in self.learners.items():
            learner.finish(dm.chunks(name, "train", self.device))
            self.histories[name] = learner.history(0.0)

    # -- checkpoints carry the bank layout so a checkpoint rebuilds alone ----
    def on_save_checkpoint(self, checkpoint: dict) -> None:
        checkpoint["bank_layout"] = {name: (b.n_systems, b.n_inputs, self.system_names[name])
                                     for name, b in self.banks.items()}

    def on_load_checkpoint(self, checkpoint: dict) -> None:
        if not self.banks:
            self.build(checkpoint["bank_layout"])
