"""A shrunk training run shared by the pipeline and deploy-integration tests."""

import os
from pathlib import Path

import pytest
import torch
from hydra import compose, initialize_config_dir
from hydra.utils import instantiate

CONFIGS = Path(__file__).resolve().parents[2] / "configs"


def compose_train(overrides):
    with initialize_config_dir(config_dir=str(CONFIGS), version_base="1.3"):
        return compose(config_name="train", overrides=overrides)


def smoke_data(run_dir, cache_dir, overrides=()):
    """The set-up data module of ``experiment=smoke`` with ``overrides``, its data from ``cache_dir``."""
    dm = instantiate(compose_train(["experiment=smoke", f"run_dir={run_dir}", f"data.cache_dir={cache_dir}",
                                    *overrides]).data)
    dm.setup("fit")
    return dm


@pytest.fixture(scope="session")
def smoke_cache(tmp_path_factory):
    """A data cache folder holding the smoke data set (``experiment=smoke``), made once per session."""
    cache = tmp_path_factory.mktemp("cache")
    instantiate(compose_train(["experiment=smoke", f"run_dir={cache}", f"data.cache_dir={cache}"]).data).setup("fit")
    return cache


@pytest.fixture(scope="session")
def smoke_run(tmp_path_factory, smoke_cache):
    """``python train.py experiment=smoke`` into a temporary run directory: (dir, report)."""
    from anfis_torch.training import run

    root = tmp_path_factory.mktemp("run")
    cfg = compose_train(["experiment=smoke", f"run_dir={root / 'out'}", f"data.cache_dir={smoke_cache}"])
    return root / "out", run(cfg)


def fit_module(overrides, run_dir, cache_dir):
    """One Lightning fit of the training config (no evaluation): ``({bank: state_dict},
    {bank: (train_rmse, val_rmse, best_epoch)}, {bank: outputs (N_train + N_val, S)}, world size)``.

    Under a ``torch.distributed`` group made before it (as ``torchrun`` makes one), the trainer
    takes that group as it is.
    """
    import torch.distributed as dist

    if dist.is_initialized():
        os.environ.update(LOCAL_RANK=str(dist.get_rank()), NODE_RANK="0")
    cfg = compose_train(overrides + [f"run_dir={run_dir}", f"data.cache_dir={cache_dir}"])
    dm = instantiate(cfg.data)
    dm.setup("fit")
    module = instantiate(cfg.model)
    module.build(dm.layout())
    module.init_from_data(dm.train_inputs())
    trainer = instantiate(cfg.trainer, logger=False, enable_checkpointing=False, enable_progress_bar=False,
                          default_root_dir=str(run_dir))
    trainer.fit(module, datamodule=dm)
    module.cpu()
    states = {k: {n: t.detach().clone() for n, t in b.state_dict().items()} for k, b in module.banks.items()}
    hist = {k: (h.train_rmse, h.val_rmse, h.best_epoch) for k, h in module.histories.items()}
    with torch.no_grad():
        outputs = {k: torch.cat([b(dm.arrays[split][k][0]) for split in ("train", "val")])
                   for k, b in module.banks.items()}  # (N_train + N_val, S)
    return states, hist, outputs, trainer.world_size
