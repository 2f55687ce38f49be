"""The main job: data -> hybrid training -> evaluation -> report and planner file.

:func:`run` takes a composed Hydra config (``configs/train.yaml``) and returns the
report dict; ``train.py`` is a thin entry point around it.
"""

from __future__ import annotations

import copy
import logging
import time
from pathlib import Path
from typing import Dict

import hydra
import lightning as L
import numpy as np
import torch
from omegaconf import DictConfig, OmegaConf

from ..geometry import AXES
from ..hand import AllegroHand
from ..planning import ANFISPlanner, AnalyticalPlanner
from .datamodule import BANK_NAMES, RotationDataModule
from .evaluation import closed_loop, one_step_errors
from ..io import write_json
from .export import export_planner, export_planner_pt2, save_banks
from .figures import (plot_joint_trajectories, plot_mf_banks, plot_physics_rotation, plot_predicted_vs_expected,
                      plot_trajectories)
from .module import HybridANFISModule
from .physics import physics_check
from .report import write_report_md

__all__ = ["run", "build_planner"]

log = logging.getLogger(__name__)


def build_planner(module: HybridANFISModule, dm: RotationDataModule) -> ANFISPlanner:
    lo, hi = dm.input_range()
    pp = [module.banks[name] for name in BANK_NAMES[1:]]
    dtype = module.torch_dtype
    return ANFISPlanner(pp, module.banks["ik"], dm.pp_residual, lo.to(dtype), hi.to(dtype),
                        pp_frame=dm.pp_frame)


def _grasps_per_axis(dm: RotationDataModule, max_grasps: int) -> Dict[int, tuple]:
    g = dm.dataset.initial_grasps(dm.test_object)
    out = {}
    for a in range(3):
        m = np.nonzero(g.axis == a)[0][:max_grasps]
        out[a] = (torch.as_tensor(g.p0[m]), torch.as_tensor(g.q0[m]))
    return out


def run(cfg: DictConfig) -> dict:
    """Train, evaluate and export one run into ``cfg.run_dir``; returns the report."""
    run_dir = Path(cfg.run_dir)
    run_dir.mkdir(parents=True, exist_ok=True)
    fig_dir = run_dir / "figures"
    fig_dir.mkdir(exist_ok=True)
    torch.set_num_threads(int(cfg.get("threads", 1)))
    L.seed_everything(int(cfg.seed), workers=True, verbose=False)

    dm: RotationDataModule = hydra.utils.instantiate(cfg.data)
    dm.setup("fit")
    module: HybridANFISModule = hydra.utils.instantiate(cfg.model)
    module.build(dm.layout())
    module.init_from_data(dm.train_inputs())
    before = {k: copy.deepcopy(b) for k, b in module.banks.items()}

    logger = hydra.utils.instantiate(cfg.logger) if cfg.get("logger") else False
    callbacks = [hydra.utils.instantiate(c) for c in cfg.get("callbacks", {}).values()]
    trainer: L.Trainer = hydra.utils.instantiate(cfg.trainer, logger=logger, callbacks=callbacks,
                                                 default_root_dir=str(run_dir))
    t0 = time.perf_counter()
    trainer.fit(module, datamodule=dm)
    train_seconds = time.perf_counter() - t0

    planner = build_planner(module, dm)
    export_planner(planner, run_dir / "planner.pt")
    export_planner_pt2(planner, run_dir / "planner.pt2", aoti=bool(cfg.get("export_aoti", False)))
    save_banks(module.banks, {k: {"systems": v, "inputs": ["x", "y", "z"]}
                              for k, v in module.system_names.items()}, run_dir / "banks.pt")

    test = dm.test
    one_step = one_step_errors(planner, *(torch.as_tensor(a) for a in
                                          (test.p_k, test.p_next, test.q_k, test.axis, test.sense)))
    hand = AllegroHand(dtype=torch.float64)
    analytical = AnalyticalPlanner(hand)
    pcfg = cfg.evaluation
    grasps = _grasps_per_axis(dm, int(pcfg.max_grasps))
    amplitude = {a: float(pcfg.amplitude_deg[a]) for a in AXES}
    loop, trajs = closed_loop(planner, hand, analytical, grasps, amplitude, int(pcfg.cycles))
    # physics: both planners turn the held-out object in MuJoCo (configs/physics)
    physics, phys_runs = None, None
    if cfg.get("physics") is not None and bool(cfg.physics.get("enabled", True)):
        physics, *phys_runs = physics_check(OmegaConf.to_container(cfg.physics, resolve=True), planner, analytical,
                                            hand, dm.dataset, dm.test_object, progress=True)
        log.info("physics check of both planners on %s: %.1f s", physics["object"], physics["seconds"]["physics"])

    # figures (files, and TensorBoard when a logger is on)
    figs = {
        "mf_before_after": plot_mf_banks(module.banks, before, fig_dir / "mf_before_after.png"),
        "pp_predicted_vs_expected": plot_predicted_vs_expected(
            planner, test, fig_dir / "pp_predicted_vs_expected.png", fig_dir / "ik_predicted_vs_expected.png"),
        "fingertip_trajectories": plot_trajectories(trajs, fig_dir / "fingertip_trajectories.png"),
        "joint_trajectories": plot_joint_trajectories(trajs, fig_dir / "joint_trajectories.png"),
    }
    if phys_runs is not None:
        figs["physics_rotation"] = plot_physics_rotation(*phys_runs, fig_dir / "physics_rotation.png")
    if logger:
        exp = getattr(logger, "experiment", None)
        if exp is not None and hasattr(exp, "add_figure"):
            for name, fig in figs.items():
                for i, f in enumerate(fig if isinstance(fig, tuple) else (fig,)):
                    exp.add_figure(f"figures/{name}{'' if i == 0 else f'_{i}'}", f, close=True)

    report = {
        "split": {"test_object": str(dm.test.object_names[int(dm.test.object[0])]) if len(dm.test) else str(dm.test_object),
                  # samples of the training objects (validation sequences included, when held out)
                  "n_train": int(len(dm.train) + (len(dm.val) if dm.val_source == "sequences" else 0)),
                  "n_test": int(len(dm.test)),
                  "n_fit": int(len(dm.train)), "validation": dm.val_source},
        **one_step,
        "closed_loop": loop,
        **({"physics": physics} if physics is not None else {}),
        "train_seconds": train_seconds,
        "planner": "planner.pt",
        "planner_pt2": "planner.pt2",
        "model": {"n_mfs": int(cfg.model.n_mfs), "mf": str(cfg.model.mf), "order": int(cfg.model.order),
                  "optimizer": str(cfg.model.optimizer), "epochs": int(cfg.trainer.max_epochs),
                  "rules": int(cfg.model.n_mfs) ** 3, "pp_residual": bool(dm.pp_residual), "pp_frame": dm.pp_frame},
        "best_epoch": {k: h.best_epoch.tolist() for k, h in module.histories.items()},
        "dataset": {"path": str(dm.dataset_path), "counts": {"total": int(len(dm.dataset))}},
        "planner_input_range": {"lower": planner.input_lower.tolist(), "upper": planner.input_upper.tolist()},
    }
    write_json(run_dir / "report.json", report)
    write_report_md(report, run_dir / "report.md")
    log.info("run written to %s", run_dir)
    return report
