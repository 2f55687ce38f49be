"""The main job: data -> hybrid training -> evaluation -> report and planner file.

:func:`run` takes a composed Hydra config (``configs/train.yaml``) and returns the
report dict; ``train.py`` is a thin entry point around it.

Order: the settings are checked first (:func:`check_config`, the model's own
checks, the bank structure's memory), before any data set is built; then the
data (made or loaded, and checked), training (``ckpt_path=`` resumes an
interrupted run), evaluation, and the files.  The planner is checked to give
finite outputs on every training and test input before it is written; nothing
is written for one that gives NaN.  ``checkpoints/last.ckpt`` is rewritten at
the end with what was evaluated and exported (each system's restored epoch) and
the learners' state.  Lightning's console noise is kept out of the run
(:func:`quiet_lightning`); progress bars show the training epochs and the
evaluation's stages on a terminal.
"""

from __future__ import annotations

import contextlib
import copy
import json
import logging
import time
import warnings
from pathlib import Path
from typing import Any, Callable, Dict, Iterator, Mapping, NamedTuple, Optional

import hydra
import lightning as L
import numpy as np
import torch
from omegaconf import DictConfig, OmegaConf

from ..fis.bank import load_banks_checkpoint
from ..geometry import AXES
from ..hand import AllegroHand
from ..io import write_json
from ..planning import ANFISPlanner, AnalyticalPlanner, AnalyticalSettings, Feasibility
from ..threads import intra_op_threads
from .checkpoint import EpochCheckpoint
from .datamodule import PP_BANKS, RotationDataModule
from .evaluation import Run, closed_loop, dataset_physics_stops, one_step_errors, tip_turn_per_step
from .export import export_planner, export_planner_pt2, save_banks
from .figures import (figure_image, plot_joint_trajectories, plot_mf_banks, plot_physics_rotation,
                      plot_predicted_vs_expected, plot_stop_agreement, plot_trajectories)
from .module import HybridANFISModule
from .physics import physics_check
from .progress import EpochProgress, stage_bar
from .report import write_report_md
from .stops import calibrate_stops, feasibility_of

__all__ = ["run", "load_run", "LoadedRun", "build_planner", "evaluation_grasps", "held_out_runs", "check_config", "validation_objective", "quiet_lightning", "LIGHTNING_NOISE"]

log = logging.getLogger(__name__)

#: Warnings Lightning gives for choices this project makes on purpose (manual optimisation
#: with the hybrid rule, one chunked loader), and a deprecation inside Lightning itself.
LIGHTNING_NOISE = (
    r".*`LightningModule.configure_optimizers` returned `None`, this fit will run with no optimizer.*",
    r".*isinstance\(treespec, LeafSpec\)` is deprecated.*",
    r".*does not have many workers which may be a bottleneck.*",
    r".*The number of training batches \(\d+\) is smaller than the logging interval.*",
    r".*Checkpoint directory .* exists and is not empty.*",
)


@contextlib.contextmanager
def quiet_lightning() -> Iterator[None]:
    """Lightning without its noise, for the run: no second console handler (each line once, through
    the run's own logging), no GPU/TPU/advert lines (Lightning's INFO), no warnings about this
    project's deliberate choices (:data:`LIGHTNING_NOISE`).  Warnings and errors still show."""
    light = logging.getLogger("lightning")
    own = [h for h in light.handlers if isinstance(h, logging.StreamHandler)]
    rank_zero = logging.getLogger("lightning.pytorch.utilities.rank_zero")
    level = rank_zero.level
    for h in own:
        light.removeHandler(h)
    if not logging.getLogger().handlers:  # no logging set up (a library caller): keep Lightning's own
        for h in own:
            light.addHandler(h)
        own = []
    rank_zero.setLevel(logging.WARNING)
    try:
        with warnings.catch_warnings():
            for pattern in LIGHTNING_NOISE:
                warnings.filterwarnings("ignore", message=pattern)
            yield
    finally:
        rank_zero.setLevel(level)
        for h in own:
            light.addHandler(h)


def _int_at_least(cfg: DictConfig, key: str, lo: int) -> None:
    v = OmegaConf.select(cfg, key)
    if isinstance(v, bool) or not isinstance(v, int) or v < lo:
        raise ValueError(f"expected {key} an integer >= {lo}, got {v!r}")


def check_config(cfg: DictConfig) -> None:
    """Refuse bad settings before anything is built (the model checks its own when made)."""
    _int_at_least(cfg, "trainer.max_epochs", 1)
    _int_at_least(cfg, "evaluation.max_grasps", 1)
    _int_at_least(cfg, "threads", 1)
    amp = cfg.evaluation.max_angle_deg
    if set(amp) != set(AXES) or not all(isinstance(amp[a], (int, float)) and amp[a] > 0 for a in AXES):
        raise ValueError(f"expected evaluation.max_angle_deg {{X, Y, Z}} > 0 degrees, got {dict(amp)}")
    senses = list(cfg.evaluation.senses)
    if not senses or any(s not in (1, -1) for s in senses):
        raise ValueError(f"expected evaluation.senses a non-empty list of +1/-1, got {senses}")
    cal = cfg.evaluation.get("stop_calibration")
    if cal is not None:
        tols, caps = list(cal.get("residual_tol_mm") or []), list(cal.get("cap_deg") or [])
        if not tols or not caps or not all(isinstance(t, (int, float)) and t > 0 for t in tols) or \
                not all(isinstance(c, (int, float)) and 0 < c <= 180 for c in caps):
            raise ValueError("expected evaluation.stop_calibration.residual_tol_mm (mm) > 0 and cap_deg in (0, 180] as "
                             f"non-empty lists, got {tols} and {caps}")
    ckpt = cfg.get("ckpt_path")
    if ckpt is not None and not Path(str(ckpt)).is_file():
        raise ValueError(f"expected ckpt_path a checkpoint file (e.g. <run>/checkpoints/last.ckpt), got {ckpt!r}, "
                         "which does not exist")


def build_planner(module: HybridANFISModule, dm: RotationDataModule,
                  hand: AllegroHand | None = None, settings: AnalyticalSettings | None = None,
                  backward: str = "inverse") -> ANFISPlanner:
    """The planner of the trained banks, with the analytical planner's checks (``settings``) on its
    predictions; ``backward``: how it makes backward steps (:class:`ANFISPlanner`)."""
    lo, hi = dm.input_range()
    pp = [module.banks[name] for name in PP_BANKS]
    dtype = module.torch_dtype
    hand = hand or AllegroHand(dtype=torch.float64)
    feasibility = Feasibility(hand, settings, dtype=dtype)
    return ANFISPlanner(pp, module.banks["ik"], dm.pp_residual, lo.to(dtype), hi.to(dtype),
                        pp_frame=dm.pp_frame, normal_bank=module.banks["normal"], feasibility=feasibility,
                        backward=backward)


def validation_objective(module: HybridANFISModule, dm: RotationDataModule) -> dict:
    """The run's objective on the validation sequences of the training objects (never the held-out one).

    Every system's RMSE on the validation data over the standard deviation of its target there
    (normalised RMSE, so joints in rad and displacements in m weigh alike), averaged over all systems
    of all banks with at least two validation samples (``skipped``: the others); ``None``
    without any.
    """
    val = dm.arrays.get("val") if getattr(dm, "arrays", None) else None
    val = {k: v for k, v in (val or {}).items() if len(v[1]) >= 2}
    skipped = sorted(set(module.banks) - set(val))
    if not val:
        return {"value": None, "data": "none", "skipped": skipped}
    per_bank = {}
    with torch.no_grad():
        for name, (x, y) in val.items():
            err = (module.banks[name](x) - y).double()
            scale = y.double().std(0, correction=0).clamp_min(1e-12)
            per_bank[name] = float(((err * err).mean(0).sqrt() / scale).mean())
    return {"value": sum(per_bank.values()) / len(per_bank), "per_bank": per_bank, "skipped": skipped,
            "data": "validation sequences of the training objects"}


def _calibrate_stops(planner: ANFISPlanner, hand: AllegroHand, dm: RotationDataModule,
                     settings: AnalyticalSettings, pcfg: DictConfig, max_angle: list) -> dict:
    """Choose the learned planner's IK-residual tolerance and fingertip cap on the validation
    sequences (:mod:`.stops`) and install them in ``planner``; ``evaluation.stop_calibration``
    null keeps 1 mm and the analytical planner's cap."""
    cal = pcfg.get("stop_calibration")
    tols = [float(t) for t in cal.residual_tol_mm] if cal is not None else [1.0]
    caps = [float(c) for c in cal.cap_deg] if cal is not None else [float(settings.cap_deg)]
    val = dm.val if cal is not None else None
    choice = calibrate_stops(planner, hand, val, settings, tols, caps, max_angle, float(pcfg.stop_tol_deg))
    planner.feasibility = feasibility_of(choice, hand, settings, planner.input_lower.dtype)
    return choice


def evaluation_grasps(dm: RotationDataModule, max_grasps: int) -> tuple[Dict[int, tuple], Dict[int, list]]:
    """The held-out object's first ``max_grasps`` initial grasps per axis, and their sequences: the
    grasps a run evaluates both planners from, ``{axis: (p0 (B, F, 3), q0 (B, F, J), objects)}`` and
    ``{axis: [sequence, ...]}``."""
    g = dm.dataset.initial_grasps(dm.test_object)
    out, seqs = {}, {}
    for a in range(3):
        m = np.nonzero(g.axis == a)[0][:max_grasps]
        out[a] = (torch.as_tensor(g.p0[m]), torch.as_tensor(g.q0[m]), g.objects(m))
        seqs[a] = g.sequence[m].tolist()
    return out, seqs


def held_out_runs(planner: ANFISPlanner, hand: AllegroHand, analytical: AnalyticalPlanner, dm: RotationDataModule,
                  evaluation: Mapping[str, Any], stage: Optional[Callable[[str], None]] = None,
                  ) -> tuple[Dict[str, dict], Dict[str, Dict[str, Run]], Dict[int, list]]:
    """Both planners' closed loops from the held-out grasps (:func:`evaluation_grasps`), axis by axis,
    the analytical planner stopping where the data set's physics check did: what the report
    evaluates, ``(closed-loop metrics, {"X+": {"anfis": Run, "analytical": Run}, ...}, sequences)``.

    Args:
        evaluation: the ``evaluation`` config group (``max_grasps``, ``max_angle_deg``, ``stop_tol_deg``,
            ``senses``); stage: called with ``"closed loop X"`` etc. before each axis (a progress bar).
    """
    grasps, sequences = evaluation_grasps(dm, int(evaluation["max_grasps"]))
    max_angle = [float(evaluation["max_angle_deg"][a]) for a in AXES]
    senses = tuple(int(s) for s in evaluation["senses"])
    loop: Dict[str, dict] = {}
    runs: Dict[str, Dict[str, Run]] = {}
    for axis in range(3):
        if stage is not None:
            stage(f"closed loop {AXES[axis]}")
        lo, ru = closed_loop(planner, hand, analytical, {axis: grasps[axis]}, max_angle, analytical.settings.step_deg,
                             float(evaluation["stop_tol_deg"]), senses,
                             physics={axis: dataset_physics_stops(dm.dataset, sequences[axis])})
        loop.update(lo)
        runs.update(ru)
    return loop, runs, sequences


def _probes(dm: RotationDataModule) -> Dict[tuple, torch.Tensor]:
    """Every training and test input, by (axis, sense): what the planner must answer finitely."""
    out: Dict[tuple, torch.Tensor] = {}
    for a in range(3):
        for s in (-1, 1):
            parts = [torch.as_tensor(ds.p_k[(ds.axis == a) & (ds.sense == s)]) for ds in (dm.train, dm.test)
                     if ds is not None and len(ds)]
            out[(a, s)] = torch.cat(parts) if parts else torch.zeros(0, 3, 3, dtype=torch.float64)
    return out


def run(cfg: DictConfig) -> dict:
    """Train, evaluate and export one run into ``cfg.run_dir``; returns the report."""
    with quiet_lightning():
        return _run(cfg)


def _make(node: DictConfig):
    """``hydra.utils.instantiate`` that lets a class's own ValueError/TypeError through unwrapped."""
    from hydra.errors import InstantiationException

    try:
        return hydra.utils.instantiate(node)
    except InstantiationException as err:
        cause = err.__cause__
        if isinstance(cause, (ValueError, TypeError)):
            raise cause from None
        raise


def _run(cfg: DictConfig) -> dict:
    check_config(cfg)
    module: HybridANFISModule = _make(cfg.model)  # its settings are checked here
    dm: RotationDataModule = _make(cfg.data)
    module.build(dm.layout())  # the banks' memory is checked before any data are made
    run_dir = Path(cfg.run_dir)
    run_dir.mkdir(parents=True, exist_ok=True)
    fig_dir = run_dir / "figures"
    fig_dir.mkdir(exist_ok=True)
    torch.set_num_threads(int(cfg.get("threads", 1)))
    L.seed_everything(int(cfg.seed), workers=True, verbose=False)

    dm.setup("fit")
    module.init_from_data(dm.train_inputs(), dm.train_targets())
    before = {k: copy.deepcopy(b) for k, b in module.banks.items()}

    logger = hydra.utils.instantiate(cfg.logger) if cfg.get("logger") else False
    callbacks = [hydra.utils.instantiate(c) for c in cfg.get("callbacks", {}).values()]
    show = bool(cfg.trainer.get("enable_progress_bar", True))
    if show:
        callbacks.append(EpochProgress())
    trainer: L.Trainer = hydra.utils.instantiate(cfg.trainer, logger=logger, callbacks=callbacks,
                                                 default_root_dir=str(run_dir), enable_progress_bar=False)
    ckpt = cfg.get("ckpt_path")
    if ckpt:
        log.info("resuming from %s", ckpt)
    t0 = time.perf_counter()
    trainer.fit(module, datamodule=dm, ckpt_path=str(ckpt) if ckpt else None, weights_only=False)
    train_seconds = time.perf_counter() - t0
    module.cpu()  # trained on any accelerator (trainer.accelerator=gpu); evaluated and exported on the CPU
    if torch.distributed.is_available() and torch.distributed.is_initialized():
        # trainer=ddp: the sums are reduced and every rank holds the same banks; rank 0 goes on alone
        # (the final checkpoint's barrier, and any other collective, must not wait for the others)
        torch.distributed.destroy_process_group()
    if not trainer.is_global_zero:
        return {"global_rank": trainer.global_rank}

    hand = AllegroHand(dtype=torch.float64)
    analytical = AnalyticalPlanner(hand)
    planner = build_planner(module, dm, hand, analytical.settings, str(cfg.get("pp_backward", "inverse")))
    test = dm.test
    pcfg = cfg.evaluation
    max_angle = [float(pcfg.max_angle_deg[a]) for a in AXES]
    do_physics = cfg.get("physics") is not None and bool(cfg.physics.get("enabled", True))
    stages = ["stop calibration", "planner check", "one-step errors", "closed loop X", "closed loop Y", "closed loop Z",
              *(["physics"] if do_physics else []), "figures", "files"]
    # the evaluation's ops are small (batch of a few grasps): one intra-op thread (see threads.py)
    with stage_bar(stages, "evaluation", enabled=show) as stage, intra_op_threads(1):
        stage("stop calibration")  # the learned planner's stop thresholds, on validation sequences only
        stops = _calibrate_stops(planner, hand, dm, analytical.settings, pcfg, max_angle)
        stage("planner check")
        export_planner(planner, run_dir / "planner.pt", probes=_probes(dm))  # refuses a planner that gives NaN
        export_planner_pt2(planner, run_dir / "planner.pt2", aoti=bool(cfg.get("export_aoti", False)))
        stage("one-step errors")
        one_step = one_step_errors(planner, *(torch.as_tensor(a) for a in
                                              (test.p_k, test.p_next, test.q_k, test.axis, test.sense, test.n_k)))
        tip_turn = tip_turn_per_step(planner, dm.dataset, dm.test_object)
        loop, runs, sequences = held_out_runs(planner, hand, analytical, dm, pcfg, stage)
        # physics: the planners' own plans turn the held-out object in MuJoCo (configs/physics)
        physics, phys_runs = None, None
        if do_physics:
            stage("physics")
            physics, *phys_runs = physics_check(OmegaConf.to_container(cfg.physics, resolve=True), runs, sequences,
                                                hand, dm.dataset, dm.test_object, progress=show)
        stage("figures")
        figs = {} if not cfg.get("figures", True) else {
            "mf_before_after": plot_mf_banks(module.banks, before, fig_dir / "mf_before_after.png",
                                             dm.bank_descriptions()),
            "pp_predicted_vs_expected": plot_predicted_vs_expected(
                planner, test, fig_dir / "pp_predicted_vs_expected.png", fig_dir / "ik_predicted_vs_expected.png"),
            "fingertip_trajectories": plot_trajectories(runs, fig_dir / "fingertip_trajectories.png"),
            "joint_trajectories": plot_joint_trajectories(runs, fig_dir / "joint_trajectories.png"),
            "stop_agreement": plot_stop_agreement(loop, fig_dir / "stop_agreement.png"),
        }
        if phys_runs is not None and cfg.get("figures", True):
            figs["physics_rotation"] = plot_physics_rotation(*phys_runs, fig_dir / "physics_rotation.png")
        if logger:
            exp = getattr(logger, "experiment", None)
            if exp is not None and hasattr(exp, "add_image"):
                for name, fig in figs.items():
                    for i, f in enumerate(fig if isinstance(fig, tuple) else (fig,)):  # the pixels drawn once
                        exp.add_image(f"figures/{name}{'' if i == 0 else f'_{i}'}", figure_image(f), dataformats="HWC")
        stage("files")
        save_banks(module.banks, dm.bank_descriptions(), run_dir / "banks.pt")
        for c in callbacks:  # what was evaluated and exported (restored banks), with the learners' state
            if isinstance(c, EpochCheckpoint):
                c.save(trainer)

        trained = np.unique(np.concatenate([ds.object for ds in (dm.train, dm.val) if ds is not None]))  # object ids
        report = {
            "split": {"test_object": str(dm.test.object_names[int(dm.test.object[0])]) if len(dm.test) else str(dm.test_object),
                      # samples of the training objects (validation sequences included, when held out)
                      "n_train": int(len(dm.train) + (len(dm.val) if dm.val_source == "sequences" else 0)),
                      "n_test": int(len(dm.test)),
                      "n_fit": int(len(dm.train)), "validation": dm.val_source,
                      "train_objects": [str(dm.dataset.object_names[i]) for i in trained]},
            "objective": validation_objective(module, dm),
            **one_step,
            "stop_calibration": stops,
            "closed_loop": loop,
            "tip_turn": tip_turn,
            **({"physics": physics} if physics is not None else {}),
            "train_seconds": train_seconds,
            "planner": "planner.pt",
            "planner_pt2": "planner.pt2",
            "model": {**module.structure(), "order": int(cfg.model.order),
                      "optimizer": str(cfg.model.optimizer), "epochs": int(cfg.trainer.max_epochs),
                      "pp_residual": bool(dm.pp_residual), "pp_frame": dm.pp_frame,
                      "pp_backward": "inverse" if planner.backward_inverse else "bank"},
            "best_epoch": {k: h.best_epoch.tolist() for k, h in module.histories.items()},
            "dataset": {"path": str(dm.dataset_path), "counts": {"total": int(len(dm.dataset))}},
            "planner_input_range": {"lower": planner.input_lower.tolist(), "upper": planner.input_upper.tolist()},
            "resumed_from": None if not cfg.get("ckpt_path") else str(cfg.ckpt_path),
        }
        write_json(run_dir / "report.json", report)
        write_report_md(report, run_dir / "report.md")
    log.info("run written to %s", run_dir)
    return report


class LoadedRun(NamedTuple):
    """A finished run, back in memory (:func:`load_run`)."""

    cfg: DictConfig
    module: HybridANFISModule
    data: RotationDataModule
    planner: ANFISPlanner
    report: dict


def load_run(run_dir: str | Path, cfg: DictConfig | None = None, cache_dir: str | Path | None = None) -> LoadedRun:
    """The trained banks of a run directory as the run evaluated them: its module, its data (split
    as in the run) and its planner with the stop thresholds the run chose (``report.json``), for
    analysis beyond the report (``benchmarks/fold_analysis.py``).

    Args:
        run_dir: a directory :func:`run` wrote (``banks.pt``, ``report.json``).
        cfg: the run's configuration; ``None``: the one Hydra saved there (``.hydra/config.yaml``).
        cache_dir: the data cache to read the data set from (default: the configuration's).
    """
    run_dir = Path(run_dir)
    for name in ("banks.pt", "report.json"):
        if not (run_dir / name).is_file():
            raise FileNotFoundError(f"expected a run directory with {name}, got {run_dir} without it")
    if cfg is None:
        saved = run_dir / ".hydra" / "config.yaml"
        if not saved.is_file():
            raise FileNotFoundError(f"expected the run's configuration in {saved} (or cfg=), got no such file")
        cfg = OmegaConf.load(saved)
    report = json.loads((run_dir / "report.json").read_text())
    cfg = copy.deepcopy(cfg)
    OmegaConf.set_struct(cfg, False)
    cfg.run_dir = str(run_dir)  # the saved one points at Hydra's runtime, which is gone
    data_file = Path(str(report.get("dataset", {}).get("path", "")))
    if cache_dir is not None:
        cfg.data.cache_dir = str(cache_dir)
    elif data_file.is_file():
        cfg.data.path = str(data_file)  # the very data set file the run read
        cfg.data.cache_dir = str(data_file.parent)  # unused with a path (the saved one needs Hydra's runtime)
    elif "hydra:" in str(OmegaConf.to_container(cfg.data, resolve=False).get("cache_dir", "")):
        raise FileNotFoundError(f"expected the run's data set {data_file} (or cache_dir=), got no such file")
    module: HybridANFISModule = _make(cfg.model)
    dm: RotationDataModule = _make(cfg.data)
    module.build(dm.layout())  # the layout and system names; the banks themselves come from the file
    dm.setup("fit")
    banks, _ = load_banks_checkpoint(run_dir / "banks.pt")
    module.banks.update(banks)
    hand = AllegroHand(dtype=torch.float64)
    settings = AnalyticalPlanner(hand).settings
    planner = build_planner(module, dm, hand, settings, str(cfg.get("pp_backward", "inverse")))
    planner.feasibility = feasibility_of(report["stop_calibration"], hand, settings, planner.input_lower.dtype)
    return LoadedRun(cfg, module, dm, planner, report)
