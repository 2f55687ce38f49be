"""Entry point: ``python -m deploy.run planner=PATH axis=x angle=30 cycles=5 bus=sim``.

Hydra config ``configs/deploy/deploy.yaml`` (its own folder, away from the training
groups in ``configs/``); ``hydra.run.dir=DIR`` puts the run
directory where asked.  ``bus=sim`` starts the simulated hand in a process of
its own on a private ``udp_multicast`` group (:mod:`deploy.hand_node`; any
preset with a ``node:`` factory does the same), ``bus=mujoco`` the MuJoCo hand
holding ``sim.object`` (:mod:`deploy.mujoco_hand`) in the same way;
``bus=socketcan channel=can0`` or ``bus=pcan`` drive a real hand.  Ctrl-C stops safely (zero torque, servo
off, bus closed) with stop reason ``operator``.  A progress bar (on a terminal;
a log line every 30 s otherwise) shows the rotation reached so far, and the
run ends with one line: stop reason, rotation reached against commanded,
missed cycles.  The work is :func:`run_deploy`, callable from tests.
"""

from __future__ import annotations

import logging
import signal
import sys
import threading
import time
from pathlib import Path
from typing import Any, Callable, Mapping

import numpy as np

from anfis_torch.geometry import axis_index
from anfis_torch.grip import GripSettings

from .hand_node import HandNodeProcess, NodeSpec, private_udp_bus
from .kinematics import PLANNER_FINGERS, HandModel, load_hand_model
from .loop import KD_DEFAULT, KP_DEFAULT, DeployLoop, LoopConfig, Progress, RunResult
from .outputs import final_line, summary_dict, write_run_dir
from .planner_file import LoadedPlanner, load_planner
from .recorder import RunRecorder
from .safety import CLEAN_STOPS
from .sim_hand import DEFAULT_POSE_DEG
from .transport import BusConfig, Transport

__all__ = ["BUS_CONTROL", "BUS_SAFETY", "PLOT_FINGERS", "loop_config", "bus_config", "sim_start_pose", "progress_reporter",
           "run_deploy", "main"]

log = logging.getLogger("deploy")

PLOT_FINGERS = {"f1": 0, "f3": 1, "ring": 2, "f2": 3}
#: control values a bus changes when the config leaves them null: the MuJoCo hand holds an object,
#: which needs a grasp force (a 2 mm squeeze) and time to settle under its weight (0.3 s) first
BUS_CONTROL: dict[str, dict[str, float]] = {"mujoco": {"squeeze_mm": 2.0, "settle_cycles": 100}}
_CONTROL_DEFAULTS = {"squeeze_mm": 0.0, "settle_cycles": 10}
#: stall budgets a bus changes when the config leaves them null.  A simulated hand runs on the
#: PC beside the loop: where that PC is a virtual machine, its CPUs are taken away for 50-100 ms
#: now and then (both processes stop; measured up to 75 ms here), which a real hand on a real
#: bus never sees.  The real hand keeps the strict budgets of LoopConfig (100, 60, 60 ms).
BUS_SAFETY: dict[str, dict[str, float]] = {
    "sim": {"silent_ms": 250.0, "max_gap_ms": 150.0, "overrun_ms": 150.0},
    "mujoco": {"silent_ms": 250.0, "max_gap_ms": 150.0, "overrun_ms": 150.0},
}


def _get(cfg: Mapping[str, Any], key: str, default: Any = None) -> Any:
    v = cfg.get(key, default) if cfg is not None else default
    return default if v is None else v


def loop_config(cfg: Mapping[str, Any]) -> LoopConfig:
    """LoopConfig from the deploy config (``configs/deploy/deploy.yaml`` layout)."""
    axis = axis_index(str(cfg["axis"]))
    c, s = cfg.get("control", {}) or {}, cfg.get("safety", {}) or {}
    ring = _get(c, "ring_pose_deg")
    ref = LoopConfig()
    bus = BUS_CONTROL.get(str(cfg.get("bus")), {})
    by_bus = {k: _get(c, k, bus.get(k, v)) for k, v in _CONTROL_DEFAULTS.items()}
    stall = BUS_SAFETY.get(str(cfg.get("bus")), {})
    budget = {k: float(_get(s, k, stall.get(k, getattr(ref, k)))) for k in ("silent_ms", "max_gap_ms", "overrun_ms")}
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
        planner_checks=bool(_get(c, "planner_checks", True)),
        squeeze_along=str(_get(c, "squeeze_along", "normals")),
        grip=GripSettings.from_mapping(c.get("grip"), "control.grip"),
        ring_pose_deg=None if ring is None else tuple(float(v) for v in ring),
        startup_timeout_s=float(_get(c, "startup_timeout_s", 1.0)),
        max_run_s=None if _get(c, "max_run_s") is None else float(c["max_run_s"]),
        run_for_s=None if _get(c, "run_for_s") is None else float(c["run_for_s"]),
        # rt_priority: a missing key is the default, an explicit null is "leave the scheduling as it is"
        rt_priority=(int(c["rt_priority"]) if c["rt_priority"] is not None else None) if "rt_priority" in c
        else ref.rt_priority,
        gc_off=bool(_get(c, "gc_off", True)),
        progress_s=float(_get(c, "progress_s", ref.progress_s)),
        target_margin=float(_get(s, "target_margin_rad", 0.005)),
        max_target_step=float(_get(s, "max_target_step_rad", 0.01)),
        limit_tolerance=float(_get(s, "limit_tolerance_rad", 0.05)),
        measured_limit_margin=float(_get(s, "measured_limit_margin_rad", 0.12)),
        torque_scale=float(_get(s, "torque_scale", 1.0)),
        silent_ms=budget["silent_ms"],
        max_gap_ms=budget["max_gap_ms"],
        overrun_ms=budget["overrun_ms"],
        max_latency_ms=float(_get(s, "max_latency_ms", ref.max_latency_ms)),
        latency_probe_s=(float(s["latency_probe_s"]) if s["latency_probe_s"] is not None else None)
        if "latency_probe_s" in s else ref.latency_probe_s,
        frozen_motion=float(_get(s, "frozen_motion_rad", ref.frozen_motion)),
        frozen_travel=float(_get(s, "frozen_travel_rad", ref.frozen_travel)),
        frozen_cycles=int(_get(s, "frozen_cycles", ref.frozen_cycles)),
        max_bad_frames=int(_get(s, "max_bad_frames_per_s", ref.max_bad_frames)),
        input_margin_m=float(_get(s, "input_margin_m", 0.005)),
        tracking_max_error=float(_get(s, "tracking_max_error_rad", 0.25)),
        tracking_growing_steps=int(_get(s, "tracking_growing_steps", 8)),
        tracking_min_error=float(_get(s, "tracking_min_error_rad", 0.03)),
    )


def bus_config(cfg: Mapping[str, Any]) -> BusConfig:
    """BusConfig from the preset named by ``bus`` and the ``channel``/``bitrate`` overrides.

    A preset with a ``node`` (a simulated hand run in a process of its own) gets a
    private ``udp_multicast`` group and port unless ``channel`` is given.
    """
    name = str(cfg["bus"])
    presets = cfg.get("buses", {}) or {}
    if name not in presets:
        raise ValueError(f"expected bus one of {sorted(presets)}, got {name!r}")
    preset = dict(presets[name])
    opts = {k: v for k, v in preset.items() if k not in ("interface", "channel", "node")}
    if preset.get("node") and cfg.get("channel") is None:
        private = private_udp_bus()
        if str(preset["interface"]) != private.interface:
            raise ValueError(f"expected a hand-node preset on udp_multicast (between processes), got {preset['interface']!r}")
        channel, opts = private.channel, {**private.options, **opts}
    else:
        channel = _get(cfg, "channel", preset.get("channel"))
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


def progress_reporter(cfg: LoopConfig, every_s: float = 30.0) -> tuple[Callable[[Progress], None], Callable[[], None]]:
    """(report, close): a tqdm bar of planner steps with the rotation reached on a terminal, else a log line
    every ``every_s``."""
    unit = f"{'xyz'[cfg.axis]} {cfg.sense * cfg.angle_deg:+.1f} deg x {cfg.cycles}" if cfg.run_for_s is None \
        else f"{'xyz'[cfg.axis]} {cfg.sense * cfg.angle_deg:+.1f} deg for {cfg.run_for_s:g} s"
    if sys.stderr.isatty():
        from tqdm import tqdm

        tqdm.monitor_interval = 0  # no monitor thread beside the real-time loop
        bar = tqdm(total=cfg.total_steps, desc=f"deploy {unit}", unit="step", dynamic_ncols=True, leave=True)

        def report(p: Progress) -> None:
            if p.total != bar.total:
                bar.total = p.total
            bar.n = p.steps
            bar.set_postfix_str(f"rotation {p.rotation_deg:+.2f} deg (commanded {p.commanded_deg:+.1f}, "
                                f"peak {p.peak_deg:+.2f}), missed {p.missed_cycles}", refresh=True)

        return report, bar.close
    last = [time.monotonic()]

    def report_log(p: Progress) -> None:
        now = time.monotonic()
        if now - last[0] >= every_s:
            last[0] = now
            log.info("deploy %s: %.0f s, step %d/%d, rotation %+.2f deg (commanded %+.1f, peak %+.2f), missed %d of %d cycles",
                     unit, p.elapsed_s, p.steps, p.total, p.rotation_deg, p.commanded_deg, p.peak_deg,
                     p.missed_cycles, p.cycles)

    return report_log, lambda: None


def _fault_report(res: RunResult, stats: Mapping[str, Any]) -> dict[str, Any] | None:
    """When a drill's fault began and how long after it the run stopped (None without a fault)."""
    if not stats.get("fault"):
        return None
    began = stats.get("fault_started_wall")
    return {"fault": stats["fault"], "fault_after_s": stats.get("fault_after_s"), "started_wall": began,
            "stop_reason": res.stop_reason,
            "stopped_after_fault_s": None if began is None else round(res.stopped_wall - float(began), 4)}


def run_deploy(cfg: Mapping[str, Any], out_dir: str | Path, *, install_sigint: bool = True,
               show_progress: bool = True) -> dict[str, Any]:
    """One deploy session from a config mapping; streams and writes the run directory, returns the summary."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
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
    rec = cfg.get("record", {}) or {}
    preset = dict((cfg.get("buses", {}) or {})[str(cfg["bus"])])
    node: HandNodeProcess | None = None
    if preset.get("node"):
        s = cfg.get("sim", {}) or {}
        rt = s["rt_priority"] if "rt_priority" in s else lcfg.rt_priority
        # the kinematic hand starts where sim.start says; the MuJoCo hand at its object's start grasp
        pose = DEFAULT_POSE_DEG if str(cfg["bus"]) == "mujoco" else sim_start_pose(cfg, model, planner)
        spec = NodeSpec(str(preset["node"]), bcfg, dict(cfg), pose, None if rt is None else int(rt),
                        name=f"{cfg['bus']}_hand")
        node = HandNodeProcess(spec, out).start()
    transport: Transport | None = None
    try:
        recorder = RunRecorder(out, can_log=rec.get("can_log", "can.asc"), joints_csv=rec.get("joints_csv", "joints.csv"),
                               flush_s=float(_get(rec, "flush_s", 0.5)), max_file_mb=rec.get("max_file_mb"),
                               keep_files=rec.get("keep_files"))
        transport = Transport.from_config(bcfg)
        report, close_report = progress_reporter(lcfg) if show_progress else (None, lambda: None)
        loop = DeployLoop(transport, planner, model, lcfg, recorder,
                          hand_health=None if node is None else node.crash_report, progress=report)
    except BaseException:
        if transport is not None:
            transport.close()
        if node is not None:
            node.stop()
        raise
    previous = None
    if install_sigint and threading.current_thread() is threading.main_thread():
        # Ctrl-C asks the loop to stop; it stays caught until the run directory is written
        previous = signal.signal(signal.SIGINT, lambda *_: loop.request_stop())
    stats: dict[str, Any] = {}
    try:
        try:
            log.info(
                "deploy: running planner %s on %s (%s %s), axis %s, angle %s deg x %d cycles -> %s",
                cfg["planner"], cfg["bus"], bcfg.interface, bcfg.channel, cfg["axis"], cfg["angle"], lcfg.cycles, out,
            )
            res = loop.run()
        finally:
            close_report()
            if node is not None:  # the node's stats; the object's motion counts from the first planner step
                last_t = float(res.time[-1]) if res.cycles else 0.0
                stats = node.stop(context={"axis": lcfg.axis, "commanded_peak_deg": lcfg.sense * lcfg.angle_deg,
                                           "t_start": res.first_step_s if res.first_step_s is not None else last_t,
                                           "t_end": last_t})
        extra: dict[str, Any] = {
            "bus": {"preset": str(cfg["bus"]), "interface": bcfg.interface, "channel": bcfg.channel,
                    "bitrate": bcfg.bitrate, **bcfg.options},
            "planner_file": str(cfg["planner"]),
            "urdf": model.source,
            "finger_mass_kg": float(model.masses.sum()),
            "files": {"can_log": None if recorder.can_path is None else recorder.can_path.name,
                      "joints_csv": None if recorder.csv_path is None else recorder.csv_path.name,
                      "frames_logged": recorder.frames, "rows_logged": recorder.rows,
                      "parts": recorder.parts},
            "hand_node": None if node is None else {
                "factory": node.spec.factory, "pid": node.pid, "realtime": node.ready.get("realtime"),
                "returncode": node.returncode, "log": None if node.log_path is None else node.log_path.name,
                "stats": stats},
            "fault_drill": _fault_report(res, stats),
        }
        motion = stats.get("object_motion")  # a node holding an object (bus=mujoco)
        if stats.get("object") is not None:
            extra["object"] = {**stats["object"], **(motion or {})}
        write_run_dir(res, out, lcfg, PLOT_FINGERS[plot], extra, motion)
    finally:
        if previous is not None:
            signal.signal(signal.SIGINT, previous)
    drill = extra["fault_drill"]
    line = final_line(res, lcfg, out)
    if motion is not None and motion.get("rotation_deg") is not None:
        line += (f"; the object turned {motion['rotation_deg']['peak']:+.2f} deg (final {motion['rotation_deg']['final']:+.2f})"
                 + (", dropped" if motion.get("dropped") else ", held"))
    if drill is not None:
        after = drill["stopped_after_fault_s"]
        line += (f"; fault {drill['fault']} began {drill['fault_after_s']} s after servo on, "
                 + ("the run stopped before it" if after is None else f"the run stopped {after:.3f} s after it"))
    if node is not None and node.ready:
        line += f"; {node.ready.get('realtime')}"
    log.info("%s", line)
    return summary_dict(res, motion)


def main() -> None:
    import hydra
    from hydra.core.hydra_config import HydraConfig
    from hydra.utils import to_absolute_path
    from omegaconf import DictConfig, OmegaConf

    from anfis_torch.resources import resource_dir

    # configs/deploy of the checkout, or of the installed package (anfis_torch.configs)
    @hydra.main(version_base="1.3", config_path=str(resource_dir("configs") / "deploy"), config_name="deploy")
    def _app(cfg: DictConfig) -> None:
        c = OmegaConf.to_container(cfg, resolve=True)
        assert isinstance(c, dict)
        c["planner"] = to_absolute_path(str(c["planner"]))
        if c.get("urdf"):
            c["urdf"] = to_absolute_path(str(c["urdf"]))
        if (c.get("sim") or {}).get("dataset"):  # read by the hand node, whose working directory is not ours
            c["sim"]["dataset"] = to_absolute_path(str(c["sim"]["dataset"]))
        summary = run_deploy(c, HydraConfig.get().runtime.output_dir)
        result["stop_reason"] = summary["stop_reason"]

    result: dict[str, str] = {}
    _app()
    # exit status: 0 completed, stopped by the operator or at max_run_s; 3 a safety/bus stop; 1 no run
    sys.exit(0 if result.get("stop_reason") in CLEAN_STOPS else (3 if result else 1))


if __name__ == "__main__":  # pragma: no cover
    main()
