"""A shrunk training run shared by the pipeline and deploy-integration tests."""

from pathlib import Path

import pytest
from hydra import compose, initialize_config_dir

CONFIGS = Path(__file__).resolve().parents[2] / "configs"


def compose_train(overrides):
    with initialize_config_dir(config_dir=str(CONFIGS), version_base="1.3"):
        return compose(config_name="train", overrides=overrides)


@pytest.fixture(scope="session")
def smoke_run(tmp_path_factory):
    """``python train.py experiment=smoke`` into a temporary run directory: (dir, report)."""
    from anfis_torch.training import run

    root = tmp_path_factory.mktemp("run")
    cfg = compose_train(["experiment=smoke", f"run_dir={root / 'out'}", f"data.cache_dir={root / 'cache'}"])
    return root / "out", run(cfg)
