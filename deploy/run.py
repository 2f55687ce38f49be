"""Entry point: ``python -m deploy.run planner=PATH axis=x angle=30 cycles=5 bus=sim``.

Hydra config ``configs/deploy/deploy.yaml`` (its own folder, away from the training
groups in ``configs/``); ``hydra.run.dir=DIR`` puts the run
directory where asked.  ``bus=sim`` starts the simulated hand on a virtual bus
in this process; ``bus=mujoco`` the MuJoCo hand holding ``sim.object``
(:mod:`deploy.mujoco_hand`); ``bus=socketcan channel=can0`` or ``bus=pcan`` drive a real
hand.  Ctrl-C stops safely (zero torque, servo off, bus closed) with stop
reason ``operator``.  The work is :func:`run_deploy`, callable from tests.
"""

from __future__ import annotations

import logging
import os
import signal
import sys
import threading
from pathlib import Path
from typing import Any, Mapping

import numpy as np

from anfis_torch.geometry import axis_index

from deploy.kinematics import PLANNER_FINGERS, HandModel, load_hand_model
from deploy.loop import KD_DEFAULT, KP_DEFAULT, DeployLoop, LoopConfig
from deploy.outputs import summary_dict, write_run_dir
from deploy.planner_file import LoadedPlanner, load_planner
from deploy.mujoco_hand import MujocoHand, MujocoParams, object_motion, start_grasp
from deploy.safety import DeployError
from deploy.sim_hand import DEFAULT_POSE_DEG, SimHand, SimParams
from deploy.transport import BusConfig, Transport, open_bus

__all__ = ["BUS_CONTROL", "PLOT_FINGERS", "loop_config", "bus_config", "sim_start_pose", "sim_params", "mujoco_params",
           "run_deploy", "main"]

log = logging.getLogger("deploy")

PLOT_FINGERS = {"f1": 0, "f3": 1, "ring": 2, "f2": 3}
#: control values a bus changes when the config leaves them null: the MuJoCo hand holds an object,
#: which needs a grasp force (a 2 mm squeeze) and time to settle under its weight (0.3 s) first
BUS_CONTROL: dict[str, dict[str, float]] = {"mujoco": {"squeeze_mm": 2.0, "settle_cycles": 100}}
_CONTROL_DEFAULTS = {"squeeze_mm": 0.0, "settle_cycles": 10}


def _get(cfg: Mapping[str, Any], key: str, default: Any = None) -> Any:
    v = cfg.get(key, default) if cfg is not None else default
    return default if v is None else v


def loop_config(cfg: Mapping[str, Any]) -> LoopConfig:
    """LoopConfig from the deploy config (``configs/deploy.yaml`` layout)."""
    axis = axis_index(str(cfg["axis"]))
    c, s = cfg.get("control", {}) or {}, cfg.get("safety", {}) or {}
    ring = _get(c, "ring_pose_deg")
    bus = BUS_CONTROL.get(str(cfg.get("bus")), {})
    by_bus = {k: _get(c, k, bus.get(k, v)) for k, v in _CONTROL_DEFAULTS.items()}
    return LoopConfig(
        axis=axis,
        sense=int(cfg.get("sense", 1)),
        angle_deg=float(cfg["angle"]),
        step_deg=float(cfg.get("step", 0.5)),
        cycles=int(cfg["cycles"]),
        period_ms=int(_get(c, "period_ms", 3)),
        kp=tuple(float(v) for v in _get(c, "kp", KP_DEFAULT)),
        kd=tuple(float(v) for v in _get(c, "kd", KD_DEFAULT)),
        gravity=tuple(float(v) for v in _get(c, "gravity", (0.0, 0.0, -9.81))),
        gravity_compensation=bool(_get(c, "gravity_compensation", True)),
        reach_tol=float(_get(c, "reach_tol_rad", 0.003)),
        max_cycles_per_step=int(_get(c, "max_cycles_per_step", 20)),
        settle_cycles=int(by_bus["settle_cycles"]),
        squeeze_m=float(by_bus["squeeze_mm"]) * 1e-3,
        planner_feedback=str(_get(c, "planner_feedback", "predicted")),
        lookahead=bool(_get(c, "lookahead", True)),
        ring_pose_deg=None if ring is None else tuple(float(v) for v in ring),
        startup_timeout_s=float(_get(c, "startup_timeout_s", 1.0)),
        max_run_s=None if _get(c, "max_run_s") is None else float(c["max_run_s"]),
        rt_priority=None if _get(c, "rt_priority") is None else int(c["rt_priority"]),
        gc_off=bool(_get(c, "gc_off", True)),
        target_margin=float(_get(s, "target_margin_rad", 0.005)),
        max_target_step=float(_get(s, "max_target_step_rad", 0.01)),
        limit_tolerance=float(_get(s, "limit_tolerance_rad", 0.05)),
        measured_limit_margin=float(_get(s, "measured_limit_margin_rad", 0.12)),
        torque_scale=float(_get(s, "torque_scale", 1.0)),
        watchdog_cycles=int(_get(s, "watchdog_cycles", 4)),
        input_margin_m=float(_get(s, "input_margin_m", 0.005)),
        tracking_max_error=float(_get(s, "tracking_max_error_rad", 0.25)),
        tracking_growing_steps=int(_get(s, "tracking_growing_steps", 8)),
        tracking_min_error=float(_get(s, "tracking_min_error_rad", 0.03)),
    )


def bus_config(cfg: Mapping[str, Any]) -> BusConfig:
    """BusConfig from the preset named by ``bus`` and the ``channel``/``bitrate`` overrides."""
    name = str(cfg["bus"])
    presets = cfg.get("buses", {}) or {}
    if name not in presets:
        raise ValueError(f"expected bus one of {sorted(presets)}, got {name!r}")
    preset = presets[name]
    channel = _get(cfg, "channel", preset.get("channel"))
    if name in ("sim", "mujoco") and cfg.get("channel") is None:
        channel = f"{channel}-{os.getpid()}-{threading.get_ident()}"  # private to this run
    opts = {k: v for k, v in dict(preset).items() if k not in ("interface", "channel")}
    return BusConfig(
        interface=str(preset["interface"]),
        channel=str(channel),
        bitrate=int(_get(cfg, "bitrate", 1_000_000)),
        device_id=int(_get(cfg, "device_id", 0)),
        options=opts,
    )


def sim_start_pose(cfg: Mapping[str, Any], model: HandModel, planner: LoadedPlanner) -> tuple[float, ...]:
    """The simulated hand's start pose in degrees (16,).

    ``sim.initial_pose_deg`` if given, else ``sim.start``: ``default`` (the
    built-in grasp) or ``planner_centre``: the planner's own joints near the centre
    of its training input box (IK to the centre from the built-in grasp, checked
    reachable, then one planner step out and back about the run's axis).
    """
    s = cfg.get("sim", {}) or {}
    if s.get("initial_pose_deg") is not None:
        return tuple(float(v) for v in s["initial_pose_deg"])
    start = str(_get(s, "start", "default"))
    if start == "default":
        return DEFAULT_POSE_DEG
    if start != "planner_centre":
        raise ValueError(f"expected sim.start 'default' or 'planner_centre', got {start!r}")
    centre = (planner.input_lower + planner.input_upper) / 2.0  # (F, 3)
    q, err = model.solve_fingertips(np.radians(DEFAULT_POSE_DEG), centre)
    if err > 1e-6:
        raise ValueError(f"expected the planner's input centre to be reachable, got an IK residual of {err * 1e3:.3f} mm")
    # a 4-joint finger reaches a point in many postures: take the planner's own, from one step
    # out and back about the run's axis, so its first step does not swing the fingers to it
    axis = axis_index(str(cfg.get("axis", "x")))
    tips, _ = planner(centre, axis, 1)
    _, joints = planner(tips, axis, -1)  # (F, J)
    for k, f in enumerate(PLANNER_FINGERS):
        q[4 * f : 4 * f + 4] = joints[k]
    return tuple(float(v) for v in np.degrees(np.clip(q, model.lower, model.upper)))


def sim_params(cfg: Mapping[str, Any], pose_deg: tuple[float, ...] = DEFAULT_POSE_DEG) -> SimParams:
    s = cfg.get("sim", {}) or {}
    c = cfg.get("control", {}) or {}
    pose = pose_deg
    return SimParams(
        initial_pose_deg=tuple(float(v) for v in pose),
        gravity=tuple(float(v) for v in _get(s, "gravity", _get(c, "gravity", (0.0, 0.0, -9.81)))),
        armature=float(_get(s, "armature", 1.0e-3)),
        damping=float(_get(s, "damping", 0.02)),
        friction=float(_get(s, "friction", 0.005)),
        noise_counts=float(_get(s, "noise_counts", 0.0)),
        seed=int(_get(s, "seed", 0)),
        fault=s.get("fault"),
        fault_after_s=float(_get(s, "fault_after_s", 1.0)),
        frozen_joint=int(_get(s, "frozen_joint", 1)),
        latency_ms=float(_get(s, "latency_ms", 20.0)),
        garbage_per_cycle=int(_get(s, "garbage_per_cycle", 2)),
        record=False,
        rt_priority=None if _get(s, "rt_priority") is None else int(s["rt_priority"]),
    )


def mujoco_params(cfg: Mapping[str, Any]) -> tuple[MujocoParams, dict[str, Any]]:
    """The MuJoCo hand's parameters: ``sim.*`` as for ``bus=sim``, the object and its start grasp.

    The start grasp is the ``sim.grasp``-th one of ``sim.object`` for the run's axis in the data set
    ``sim.dataset``, or, without a data set, the ``sim.grasp``-th tripod grasp the data set's grasp
    sampler draws with the project's IK (seed ``sim.seed``).  Returns (params, a description for run_info).
    """
    from anfis_torch.hand import AllegroHand
    from anfis_torch.sim import hand_q16

    s = cfg.get("sim", {}) or {}
    name = s.get("object", "box")
    base = sim_params(cfg)
    extra: dict[str, Any] = {"object": name}
    pose, centre, rot = base.initial_pose_deg, None, None
    if name is not None:
        axis = axis_index(str(cfg["axis"]))
        grasp, _ = start_grasp(str(name), axis, int(_get(s, "grasp", 0)), s.get("dataset"), int(_get(s, "seed", 0)))
        pose = tuple(float(v) for v in np.degrees(hand_q16(AllegroHand(), grasp.q)))
        centre, rot = grasp.centre.tolist(), grasp.rot.tolist()
        extra.update({"grasp": int(_get(s, "grasp", 0)), "dataset": s.get("dataset"), "sequence": grasp.sequence,
                      "centre": centre})  # fmt: skip
    fields = {k: getattr(base, k) for k in SimParams.__dataclass_fields__}
    fields.update(initial_pose_deg=pose)
    params = MujocoParams(
        **fields, object=name, object_centre=centre, object_rot=rot,
        object_mass_kg=float(_get(s, "object_mass_kg", 0.07)), timestep=float(_get(s, "timestep", 0.001)),
        contact=dict(_get(s, "contact", {})), release_s=float(_get(s, "release_s", 0.1)),
    )  # fmt: skip
    return params, extra


def run_deploy(cfg: Mapping[str, Any], out_dir: str | Path, *, install_sigint: bool = True) -> dict[str, Any]:
    """One deploy session from a config mapping; writes the run directory and returns the summary."""
    out = Path(out_dir)
    model = load_hand_model(cfg.get("urdf"))
    if not model.masses.sum() > 0:
        log.warning("the URDF %s has no link inertials: gravity compensation (and the simulated hand's gravity) is zero",
                    model.source)
    planner = load_planner(cfg["planner"])
    lcfg = loop_config(cfg)
    bcfg = bus_config(cfg)
    plot = str(cfg.get("plot_finger", "f1"))
    if plot not in PLOT_FINGERS:
        raise ValueError(f"expected plot_finger one of {sorted(PLOT_FINGERS)}, got {plot!r}")
    sim: SimHand | None = None
    held: dict[str, Any] | None = None
    if str(cfg["bus"]) == "sim":
        sim = SimHand(open_bus(bcfg), model, sim_params(cfg, sim_start_pose(cfg, model, planner))).start()
    elif str(cfg["bus"]) == "mujoco":
        mparams, held = mujoco_params(cfg)
        sim = MujocoHand(open_bus(bcfg), model, mparams).start()
    try:
        transport = Transport.from_config(bcfg)
    except DeployError:
        if sim is not None:
            sim.stop()
        raise
    loop = DeployLoop(transport, planner, model, lcfg)
    previous = None
    if install_sigint and threading.current_thread() is threading.main_thread():
        # Ctrl-C asks the loop to stop; it stays caught until the run directory is written
        previous = signal.signal(signal.SIGINT, lambda *_: loop.request_stop())
    try:
        try:
            log.info(
                "deploy: running planner %s on %s (%s %s), axis %s, angle %s deg x %d cycles -> %s",
                cfg["planner"], cfg["bus"], bcfg.interface, bcfg.channel, cfg["axis"], cfg["angle"], lcfg.cycles, out,
            )
            res = loop.run()
        finally:
            if sim is not None:
                sim.stop()
        extra = {
            "bus": {"preset": str(cfg["bus"]), "interface": bcfg.interface, "channel": bcfg.channel, "bitrate": bcfg.bitrate},
            "planner_file": str(cfg["planner"]),
            "urdf": model.source,
            "finger_mass_kg": float(model.masses.sum()),
            "sim": None if sim is None else {"fault": sim.params.fault, "fault_after_s": sim.params.fault_after_s,
                                              "garbage_sent": sim.garbage_sent, "broadcasts": sim.broadcasts},
        }
        motion = None
        if isinstance(sim, MujocoHand) and res.time.size:
            # loop times start at the first position set after servo on (within one 3 ms period of the
            # hand's clock); the object's rotation counts from the first planner step
            t_start = float(res.time[np.argmax(res.stepped)]) if res.stepped.any() else float(res.time[-1])
            motion = object_motion(sim.object_trace(), lcfg.axis, t_start, float(res.time[-1]), sim.params.drop_distance_m)
            motion["rotation_deg"] = None if motion["rotation_deg"] is None else {
                "commanded_peak": lcfg.sense * lcfg.angle_deg, **motion["rotation_deg"]}
            extra["object"] = {**(held or {}), **motion}
        write_run_dir(res, out, lcfg, transport.traffic, PLOT_FINGERS[plot], extra, motion)
    finally:
        if previous is not None:
            signal.signal(signal.SIGINT, previous)
    summary = summary_dict(res, motion)
    log.info("deploy: %s after %d cycles, %d planner steps, loop p99 %.3f ms, missed %d; run dir %s",
             summary["stop_reason"], summary["cycles"], summary["planner_steps"], summary["loop_ms"]["p99"],
             summary["missed_cycles"], out)
    return summary


def main() -> None:
    import hydra
    from hydra.core.hydra_config import HydraConfig
    from hydra.utils import to_absolute_path
    from omegaconf import DictConfig, OmegaConf

    @hydra.main(version_base="1.3", config_path="../configs/deploy", config_name="deploy")
    def _app(cfg: DictConfig) -> None:
        c = OmegaConf.to_container(cfg, resolve=True)
        assert isinstance(c, dict)
        c["planner"] = to_absolute_path(str(c["planner"]))
        if c.get("urdf"):
            c["urdf"] = to_absolute_path(str(c["urdf"]))
        summary = run_deploy(c, HydraConfig.get().runtime.output_dir)
        print(f"deploy: stop_reason={summary['stop_reason']} cycles={summary['cycles']} "
              f"planner_steps={summary['planner_steps']} loop_ms_p99={summary['loop_ms']['p99']:.3f} "
              f"missed={summary['missed_cycles']} run_dir={HydraConfig.get().runtime.output_dir}", flush=True)
        result["stop_reason"] = summary["stop_reason"]

    result: dict[str, str] = {}
    _app()
    # exit status: 0 completed or stopped by the operator, 3 a safety/bus stop, 1 no run
    sys.exit(0 if result.get("stop_reason") in ("completed", "operator") else (3 if result else 1))


if __name__ == "__main__":  # pragma: no cover
    main()
