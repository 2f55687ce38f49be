"""Sweeps: the trials report (table, plot, best config), the multirun checks, the sweeper and
launcher configs; the Optuna search on submitit's local executor and the Ray launcher (slow)."""

import csv
import json
import os
import subprocess
import sys
from pathlib import Path

import pytest
import yaml
from hydra import compose, initialize_config_dir
from omegaconf import OmegaConf

from anfis_torch.io import write_json
from anfis_torch.training.sweep import check_multirun, read_trials, write_trials

from .conftest import CONFIGS

ROOT = Path(__file__).resolve().parents[2]


def _compose(overrides):
    """The whole config of a multirun (its hydra node included), as the callbacks get it."""
    with initialize_config_dir(config_dir=str(CONFIGS), version_base="1.3"):
        return compose(config_name="train", overrides=overrides, return_hydra_config=True)


def _plugin(name, extra):
    """Skip unless the Hydra plugin ``name`` (an optional extra of the project) is installed."""
    pytest.importorskip(f"hydra_plugins.{name}", reason=f"needs the {name} plugin: pip install -e '.[{extra}]'")


def _job(sweep, number, overrides, objective, status="completed", lr=None):
    d = sweep / str(number)
    (d / ".hydra").mkdir(parents=True)
    (d / ".hydra" / "config.yaml").write_text(f"model:\n  lr: {lr}\n")
    write_json(d / "trial.json", {"number": number, "overrides": overrides, "objective": objective,
                                  "status": status, "error": None, "seconds": 1.5 + number})


def test_trials_table_plot_and_best_config(tmp_path):
    _job(tmp_path, 0, ["model.lr=0.1", "model.mf=gbell", "data.val_source=sequences"], 0.30, lr=0.1)
    _job(tmp_path, 1, ["model.lr=0.02", "model.mf=gauss", "data.val_source=sequences"], 0.12, lr=0.02)
    _job(tmp_path, 2, ["model.lr=0.3", "model.mf=gauss", "data.val_source=sequences"], None, status="failed")
    _job(tmp_path, 3, ["model.lr=0.05", "model.mf=gbell", "data.val_source=sequences"], 0.20, lr=0.05)
    best = write_trials(tmp_path, "minimize")
    assert best["number"] == 1 and best["objective"] == 0.12
    rows = list(csv.DictReader((tmp_path / "trials.csv").open()))
    assert [r["trial"] for r in rows] == ["0", "1", "2", "3"]
    assert [r["model.lr"] for r in rows] == ["0.1", "0.02", "0.3", "0.05"]
    assert "data.val_source" not in rows[0]  # the same in every trial: stated once above the table
    assert rows[2]["status"] == "failed" and rows[2]["objective"] == ""
    md = (tmp_path / "trials.md").read_text()
    assert "Every trial: `data.val_source=sequences`" in md and "**0.12**" in md
    assert "`python train.py model.lr=0.02 model.mf=gauss data.val_source=sequences`" in md
    best_cfg = (tmp_path / "best_config.yaml").read_text()
    assert best_cfg.startswith("# best trial 1 of 4 (objective 0.12, minimize)")
    assert yaml.safe_load(best_cfg)["model"]["lr"] == 0.02  # the best job's own config
    assert (tmp_path / "trials.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert write_trials(tmp_path, "maximize")["number"] == 0
    with pytest.raises(ValueError, match="expected direction 'minimize' or 'maximize', got 'up'"):
        write_trials(tmp_path, "up")
    assert [t["dir"] for t in read_trials(tmp_path)] == ["0", "1", "2", "3"]


def test_no_completed_trial_gives_no_best(tmp_path):
    _job(tmp_path, 0, ["model.lr=0.1"], None, status="failed")
    assert write_trials(tmp_path) is None
    assert not (tmp_path / "best_config.yaml").exists() and (tmp_path / "trials.md").exists()


def test_search_optuna_config_minimises_the_validation_objective():
    _plugin("hydra_optuna_sweeper", "sweep")
    cfg = _compose(["search=optuna"])
    sw = cfg.hydra.sweeper
    assert sw._target_.endswith("OptunaSweeper") and sw.direction == "minimize"
    assert sw.params["data.val_source"] == "sequences"  # never the held-out object
    assert {k for k in sw.params if k.startswith("model.")} >= {"model.n_mfs", "model.mf", "model.lr"}
    assert OmegaConf.to_container(cfg.hydra.sweep)["subdir"] == "${hydra.job.num}"
    check_multirun(cfg)  # a search space, validation sequences: accepted


def test_multirun_checks_refuse_what_would_mislead():
    _plugin("hydra_optuna_sweeper", "sweep")
    _plugin("hydra_submitit_launcher", "cluster")
    plain = _compose(["hydra/sweeper=optuna"])
    with pytest.raises(ValueError, match="expected a search space for the Optuna sweeper, got none"):
        check_multirun(plain)
    ranged = _compose(["hydra/sweeper=optuna"])
    OmegaConf.update(ranged, "hydra.overrides.task", ["model.n_mfs=range(2,4)", "data.val_source=none"])
    with pytest.raises(ValueError, match="expected data.val_source=sequences for an Optuna search, got none"):
        check_multirun(ranged)
    OmegaConf.update(ranged, "hydra.overrides.task", ["model.n_mfs=range(2,4)"])  # the default: sequences
    check_multirun(ranged)
    with pytest.raises(ValueError, match="expected trainer=ddp outside a sweep, got it in a multirun on BasicLauncher"):
        check_multirun(_compose(["trainer=ddp"]))
    check_multirun(_compose(["trainer=ddp", "trainer.devices=1"]))
    check_multirun(_compose(["trainer=ddp", "hydra/launcher=slurm", "hydra.launcher.tasks_per_node=2"]))
    check_multirun(_compose(["model.n_mfs=2"]))  # a grid sweep with the basic launcher


@pytest.mark.parametrize("launcher, target", [
    ("slurm", "SlurmLauncher"), ("slurm_local", "LocalLauncher"), ("ray_local", "RayLauncher"),
])
def test_launcher_configs_compose(launcher, target):
    _plugin("hydra_submitit_launcher" if launcher.startswith("slurm") else "hydra_ray_launcher", "cluster")
    hc = _compose([f"hydra/launcher={launcher}"]).hydra.launcher
    assert hc._target_.endswith(target)
    if launcher.startswith("slurm"):  # the same job resources on the cluster and here
        assert (hc.cpus_per_task, hc.mem_gb, hc.timeout_min) == (1, 4, 30)
    else:
        assert hc.ray.init.include_dashboard is False and hc.ray.remote.num_cpus == 1


def _train_multirun(tmp_path, cache, *overrides, timeout=900):
    sweep = tmp_path / "sweep"
    env = {**os.environ, "PYTHONPATH": str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", "")}
    proc = subprocess.run([sys.executable, str(ROOT / "train.py"), "-m", *overrides, "experiment=smoke",
                           "physics.enabled=false", "figures=false", "logger=none", f"hydra.sweep.dir={sweep}",
                           f"data.cache_dir={cache}"],
                          cwd=tmp_path, env=env, capture_output=True, text=True, timeout=timeout)
    assert proc.returncode == 0, proc.stdout[-2000:] + proc.stderr[-4000:]
    return sweep, proc


@pytest.mark.slow
def test_optuna_search_on_submitit_local_runs_two_jobs(tmp_path, smoke_cache):
    """2 Optuna trials as 2 parallel submitit jobs (the slurm config's jobs, run as local processes)."""
    _plugin("hydra_optuna_sweeper", "sweep")
    _plugin("hydra_submitit_launcher", "cluster")
    sweep, proc = _train_multirun(tmp_path, smoke_cache, "search=optuna", "hydra.sweeper.n_trials=2", "hydra.sweeper.n_jobs=2",
                                  "hydra/launcher=slurm_local", "model.n_mfs=2")
    trials = read_trials(sweep)
    assert [t["number"] for t in trials] == [0, 1] and all(t["status"] == "completed" for t in trials)
    assert len(list((sweep / ".submitit").glob("*/*_result.pkl"))) == 2  # ran as submitit jobs
    for t in trials:
        report = json.loads((sweep / t["dir"] / "report.json").read_text())
        assert report["split"]["validation"] == "sequences" and report["objective"]["value"] == t["objective"]
    best = min(trials, key=lambda t: t["objective"])
    assert yaml.safe_load((sweep / "optimization_results.yaml").read_text())["best_value"] == best["objective"]
    assert f"best trial {best['number']}" in proc.stdout
    for name in ("trials.csv", "trials.md", "trials.png", "best_config.yaml"):
        assert (sweep / name).exists(), name


@pytest.mark.slow
def test_ray_local_launcher_runs_a_grid_sweep(tmp_path, smoke_cache):
    pytest.importorskip("ray", reason="the Ray launcher needs ray: pip install -e '.[cluster]'")
    sweep, proc = _train_multirun(tmp_path, smoke_cache, "hydra/launcher=ray_local", "model.mf=gbell,gauss",
                                  "data.val_source=sequences")
    trials = read_trials(sweep)
    assert len(trials) == 2 and all(t["status"] == "completed" and t["objective"] > 0 for t in trials)
    assert (sweep / "best_config.yaml").exists()
