"""The deploy loop: slaved to the hand's position frames, one cycle per 3 ms.

Start-up follows the V4 driver (``AllegroHandDrv.cpp``): drain the receive
queue, servo off, ask for hand information and serial number, set the
position period (3 ms, IMU and temperature off), servo on -- except that servo
on waits for the first position set, which must lie inside the joint limits
and the planner's training range (else the run stops with the servo never on).

Each cycle, when all four fingers' position frames have arrived (the driver's
4-bit mask):

1. decode the 16 joints; check them against the URDF limits (+ margin);
2. velocity by the driver's filter (``allegro_node.cpp``:
   ``x_f = 0.6 x_f' + 0.198 x' + 0.198 x``, applied to the position and again
   to its difference quotient), dividing by the time between the hand's
   stamps of the two sets (the driver's fixed 3 ms when they run on time);
3. when the planner's fingers reached the last target (or after
   ``max_cycles_per_step`` cycles) advance the planner one 0.5° step: its input
   is the fingertips, by FK of the measured joints at the start and then the
   planner's own prediction fed back (``planner_feedback: predicted``), or FK
   of the measured joints every step (``measured``);
4. shape the commanded target (URDF clamp, step bound per cycle);
5. joint PD with the driver's default gains (``gains_pd.yaml``: kp 4000, kd
   150/200/150/150, thumb 300/200/200/150, in duty counts per rad and rad/s)
   plus gravity compensation from the URDF inertials:
   ``tau = (kp (e + s) - kd v) / K + G(q)``, ``s`` the optional squeeze (grasp force,
   :mod:`deploy.grasp_force`); torque clip; four torque frames.

The ring finger is held in a fixed pose.  Any exit ends in
:func:`deploy.safety.safe_stop`.

Shapes: joint vectors (16,) URDF order; fingertips (F, 3); planner joints (F, J).
"""

from __future__ import annotations

import gc
import logging
import math
import threading
import time
from dataclasses import dataclass, field
from typing import Sequence

import numpy as np
import torch

from anfis_torch.geometry import rotation_about_axis

from deploy import protocol
from deploy.grasp_force import squeeze_offset
from deploy.kinematics import PLANNER_FINGERS, RING_FINGER, HandModel
from deploy.planner_file import LoadedPlanner
from deploy.realtime import set_realtime
from deploy.safety import (
    BusFault,
    DeployError,
    HandNotResponding,
    OperatorStop,
    PlannerGuard,
    TargetShaper,
    TorqueClip,
    TrackingMonitor,
    Watchdog,
    check_measured_limits,
    safe_stop,
)
from deploy.transport import Transport

__all__ = [
    "KP_DEFAULT",
    "KD_DEFAULT",
    "LoopConfig",
    "RunResult",
    "DeployLoop",
    "active_joints",
]

log = logging.getLogger(__name__)

#: ``gains_pd.yaml`` of the V4 driver: duty counts per rad / per rad/s.  (16,)
KP_DEFAULT: tuple[float, ...] = (4000.0,) * 16
KD_DEFAULT: tuple[float, ...] = (150.0, 200.0, 150.0, 150.0) * 3 + (300.0, 200.0, 200.0, 150.0)

_FILTER_A, _FILTER_B = 0.6, 0.198


def active_joints() -> list[int]:
    """URDF indices of the planner's joints, in planner order f1, f2, f3.  -> 12 ints"""
    return [4 * f + j for f in PLANNER_FINGERS for j in range(4)]


@dataclass
class LoopConfig:
    """What the operator chose and how the loop behaves (angles in rad unless *_deg)."""

    axis: int = 0
    sense: int = 1
    angle_deg: float = 30.0
    step_deg: float = 0.5
    cycles: int = 1
    period_ms: int = 3
    kp: Sequence[float] = KP_DEFAULT
    kd: Sequence[float] = KD_DEFAULT
    gravity: Sequence[float] = (0.0, 0.0, -9.81)
    gravity_compensation: bool = True
    reach_tol: float = 0.003
    max_cycles_per_step: int = 20
    settle_cycles: int = 10
    squeeze_m: float = 0.0  # grasp force: PD targets this far toward the fingertip centroid (deploy/grasp_force.py)
    planner_feedback: str = "predicted"
    lookahead: bool = True
    ring_pose_deg: Sequence[float] | None = None
    startup_timeout_s: float = 1.0
    # safety
    target_margin: float = 0.005
    max_target_step: float = 0.01
    limit_tolerance: float = 0.05
    measured_limit_margin: float = 0.12
    torque_scale: float = 1.0
    watchdog_cycles: int = 4
    input_margin_m: float = 0.005
    tracking_max_error: float = 0.25
    tracking_growing_steps: int = 8
    tracking_min_error: float = 0.03
    max_run_s: float | None = None
    rt_priority: int | None = None  # SCHED_FIFO priority of the loop thread (Linux), None: leave as is
    gc_off: bool = True  # no garbage collection during the run (gc.freeze + gc.disable)

    def __post_init__(self) -> None:
        if self.axis not in (0, 1, 2):
            raise ValueError(f"expected axis 0, 1 or 2 (x, y, z), got {self.axis}")
        if self.sense not in (1, -1):
            raise ValueError(f"expected sense +1 or -1, got {self.sense}")
        if not self.step_deg > 0 or not self.angle_deg >= self.step_deg:
            raise ValueError(f"expected angle >= step > 0 degrees, got angle {self.angle_deg}, step {self.step_deg}")
        if self.cycles < 1:
            raise ValueError(f"expected at least one cycle, got {self.cycles}")
        if not 0.0 <= self.squeeze_m <= 0.01:
            raise ValueError(f"expected a squeeze of 0 to 10 mm, got {self.squeeze_m * 1e3} mm")
        if self.planner_feedback not in ("predicted", "measured"):
            raise ValueError(f"expected planner_feedback 'predicted' or 'measured', got {self.planner_feedback!r}")
        for name in ("kp", "kd"):
            if len(getattr(self, name)) != 16:
                raise ValueError(f"expected 16 {name} gains, got {len(getattr(self, name))}")
        if self.ring_pose_deg is not None and len(self.ring_pose_deg) != 4:
            raise ValueError(f"expected 4 ring joint angles, got {len(self.ring_pose_deg)}")

    @property
    def steps_per_half(self) -> int:
        return int(round(self.angle_deg / self.step_deg))

    @property
    def total_steps(self) -> int:
        """Planner steps of the run: each cycle turns +angle and back."""
        return 2 * self.steps_per_half * self.cycles

    def sense_at(self, step: int) -> int:
        """Sense of planner step ``step`` (0-based): out with ``sense``, back with ``-sense``."""
        return self.sense if (step // self.steps_per_half) % 2 == 0 else -self.sense


@dataclass
class RunResult:
    """Everything a run produced (see :func:`deploy.outputs.write_run_dir`).

    time: (C,) s since the first cycle; measured, commanded, torque: (C, 16).
    loop_s: (C,) compute time per cycle: from the moment the fourth position frame
        of a set is decoded to the moment the four torque frames are sent (FK,
        planner when it steps, safety, PD, gravity, encoding, sending).
    busy_s: (C,) all work of the cycle (also the planner look-ahead after sending).
    missed_cycles = deadline_misses + superseded_sets: cycles whose torques left
        more than one period after the hand sent the set (or whose work took longer
        than a period), and sets never acted on because a newer one was queued.
    max_tracking_error: max over cycles of |commanded - measured| on the 12 planner joints (rad).
    """

    stop_reason: str = "completed"
    message: str = ""
    cycles: int = 0
    planner_steps: int = 0
    missed_cycles: int = 0
    deadline_misses: int = 0
    superseded_sets: int = 0
    max_tracking_error: float = 0.0
    final_tracking_error: float = float("nan")
    final_fingertip_error_m: float = float("nan")
    unknown_frames: int = 0
    hand_info: protocol.HandInfo | None = None
    serial: str | None = None
    time: np.ndarray = field(default_factory=lambda: np.zeros(0))
    measured: np.ndarray = field(default_factory=lambda: np.zeros((0, 16)))
    commanded: np.ndarray = field(default_factory=lambda: np.zeros((0, 16)))
    torque: np.ndarray = field(default_factory=lambda: np.zeros((0, 16)))
    loop_s: np.ndarray = field(default_factory=lambda: np.zeros(0))
    busy_s: np.ndarray = field(default_factory=lambda: np.zeros(0))
    stepped: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=bool))
    planner_s: list[float] = field(default_factory=list)
    step_cycles: list[int] = field(default_factory=list)
    rotation_deg: np.ndarray = field(default_factory=lambda: np.zeros(0))
    safe_stop_errors: list[str] = field(default_factory=list)
    unknown_samples: list = field(default_factory=list)


class DeployLoop:
    """Runs one deploy session on ``transport`` (owned: closed at the end).

    Call :meth:`run` once; :meth:`request_stop` (any thread, e.g. a SIGINT
    handler) ends it with stop reason ``operator``.
    """

    def __init__(self, transport: Transport, planner: LoadedPlanner, model: HandModel, cfg: LoopConfig) -> None:
        self.transport = transport
        self.planner = planner
        self.model = model
        self.cfg = cfg
        self.period_s = cfg.period_ms * 1e-3
        self.active = active_joints()
        self.active_arr = np.array(self.active)
        self.kp = np.asarray(cfg.kp, float)
        self.kd = np.asarray(cfg.kd, float)
        self.gravity = np.asarray(cfg.gravity, float)
        self.shaper = TargetShaper(model.lower, model.upper, cfg.target_margin, cfg.max_target_step, cfg.limit_tolerance)
        self.guard = PlannerGuard(planner.input_lower, planner.input_upper, cfg.input_margin_m)
        self.tracking = TrackingMonitor(cfg.tracking_max_error, cfg.tracking_growing_steps, cfg.tracking_min_error)
        self.watchdog = Watchdog(self.period_s, cfg.watchdog_cycles)
        self._stop = threading.Event()
        self.hardware_major = 4
        self.started = threading.Event()  # set once the loop runs (for tests and the CLI)
        self._asm = np.zeros(16)  # set being assembled
        self._mask = 0
        self._set_stamp = 0.0

    def request_stop(self) -> None:
        self._stop.set()

    # -- start-up --------------------------------------------------------------

    def _startup(self, res: RunResult) -> None:
        t = self.transport
        t.drain()
        t.send(protocol.encode_system_off(t.device_id))
        deadline = time.perf_counter() + self.cfg.startup_timeout_s
        ask_at = 0.0
        while res.hand_info is None or res.serial is None:
            now = time.perf_counter()
            if now >= ask_at:  # ask (again every 0.1 s: a request may be lost while a bus comes up)
                if res.hand_info is None:
                    t.send(protocol.encode_hand_info_request(t.device_id))
                if res.serial is None:
                    t.send(protocol.encode_serial_request(t.device_id))
                ask_at = now + 0.1
            remaining = min(deadline, ask_at) - now
            if deadline - now <= 0:
                missing = [n for n, v in (("hand information", res.hand_info), ("serial number", res.serial)) if v is None]
                raise HandNotResponding(
                    f"expected the hand to answer the {' and '.join(missing)} request within "
                    f"{self.cfg.startup_timeout_s} s, got no answer"
                )
            frame = t.poll(max(remaining, 0.0))
            if isinstance(frame, protocol.HandInfo):
                res.hand_info = frame
            elif isinstance(frame, protocol.Serial):
                res.serial = frame.full
        info = res.hand_info
        if info.over_temperature or info.communication_fault:
            raise BusFault(f"expected a hand without faults, got status {info.status:#04x} (over-temperature 0x02, communication 0x04)")
        self.hardware_major = info.hardware_major
        self.k = protocol.torque_counts_per_nm(self.hardware_major)
        self.clip = TorqueClip(self.hardware_major, self.cfg.torque_scale)
        log.info("hand %s hardware %#06x firmware %#06x, K = %d", res.serial, info.hardware_version, info.firmware_version, self.k)
        t.send(protocol.encode_set_periods(self.cfg.period_ms, 0, 0, t.device_id))
        # servo on follows in _loop, once the first position set passed the checks

    # -- frame sets --------------------------------------------------------------

    def _take(self, frame: protocol.Positions) -> bool:
        """Add one position frame to the set being assembled; True when it completes the set."""
        f = frame.finger
        self._asm[4 * f : 4 * f + 4] = frame.radians
        self._mask |= 1 << f
        if self._mask != 0xF:
            return False
        self._mask = 0
        self._set_stamp = frame.timestamp
        return True

    def _next_set(self, q: np.ndarray, res: RunResult) -> float:
        """Fill q (16,) from the next complete set of 4 position frames; returns its hand timestamp.

        Frames already queued are read first; when they hold several complete
        sets the newest is used and the older ones count as superseded (missed).
        """
        t = self.transport
        complete = 0
        for frame in t.read_available():
            if isinstance(frame, protocol.Positions) and self._take(frame):
                complete += 1
                q[:] = self._asm
        if complete:
            res.superseded_sets += complete - 1
            return self._set_stamp
        while True:
            if self._stop.is_set():
                raise OperatorStop("expected to run on, got a stop request from the operator")
            now = time.perf_counter()
            remaining = self.watchdog.deadline() - now
            if remaining <= 0:
                raise self.watchdog.trip(now, [f for f in range(4) if self._mask >> f & 1])
            frame = t.poll(min(remaining, 0.05))
            if isinstance(frame, protocol.Positions) and self._take(frame):
                q[:] = self._asm
                return self._set_stamp

    def _plan(self, tips_in: np.ndarray, step: int, res: RunResult) -> tuple[np.ndarray, np.ndarray]:
        """One checked planner call.  tips_in: (F, 3) -> ((F, 3), (F, J))"""
        tp = time.perf_counter()
        self.guard.check_input(tips_in)
        tips_next, joints_next = self.planner(tips_in, self.cfg.axis, self.cfg.sense_at(step))
        self.guard.check_output(tips_next, joints_next)
        res.planner_s.append(time.perf_counter() - tp)
        return tips_next, joints_next

    # -- main --------------------------------------------------------------------

    def run(self) -> RunResult:
        """Start the hand, run the rotation, stop safely.  Never raises a :class:`DeployError`."""
        res = RunResult()
        torch_threads = torch.get_num_threads()
        torch.set_num_threads(1)
        restore_sched = set_realtime(self.cfg.rt_priority)
        gc_was_on = gc.isenabled()
        if self.cfg.gc_off:
            # a full collection of a big heap stalls the thread for 100+ ms: move what exists to the
            # permanent generation and collect nothing during the run (per-cycle garbage is acyclic)
            gc.freeze()
            gc.disable()
        try:
            self.planner.warm_up(self.cfg.axis)
            self._startup(res)
            self._loop(res)
            res.stop_reason = "completed"
        except DeployError as err:
            res.stop_reason, res.message = err.stop_reason, str(err)
            log.error("deploy stopped (%s): %s", err.stop_reason, err)
        except KeyboardInterrupt:
            res.stop_reason, res.message = "operator", "Ctrl-C"
            log.warning("deploy stopped by the operator (Ctrl-C)")
        finally:
            res.safe_stop_errors = safe_stop(self.transport, self.hardware_major)
            torch.set_num_threads(torch_threads)
            restore_sched()
            if self.cfg.gc_off:
                gc.unfreeze()
                if gc_was_on:
                    gc.enable()
            res.unknown_frames = self.transport.unknown_frames
            res.unknown_samples = list(self.transport.unknown_samples)
        return res

    def _loop(self, res: RunResult) -> None:
        cfg, model = self.cfg, self.model
        act, act_idx = self.active, self.active_arr
        q = np.zeros(16)
        self.watchdog.feed(time.perf_counter() + cfg.startup_timeout_s)  # first set may take a while
        stamp = self._next_set(q, res)
        check_measured_limits(q, model.lower, model.upper, cfg.measured_limit_margin)
        q0 = q.copy()
        goal = self.shaper.clamp(q0)
        if cfg.ring_pose_deg is not None:
            goal[4 * RING_FINGER : 4 * RING_FINGER + 4] = np.radians(np.asarray(cfg.ring_pose_deg, float))
            goal = self.shaper.clamp(goal)
        cmd = self.shaper.clamp(q0)
        tips0 = model.fingertips(q0)  # (F, 3)
        self.guard.check_input(tips0)
        squeeze = squeeze_offset(model, goal, tips0, cfg.squeeze_m)  # (16,) PD-only grasp force
        # the start pose is within the limits and the planner's range: servo on, and act on the
        # next set (the first one is old by now)
        self.transport.send(protocol.encode_system_on(self.transport.device_id))
        self.watchdog.feed(time.perf_counter())
        stamp = self._next_set(q, res)
        predicted = tips0.copy()
        # filter state (driver): previous raw / filtered position and velocity
        # start the filter at its fixed point: its DC gain is 2 * 0.198 / (1 - 0.6) = 0.99, so a
        # filtered position started at q0 would read as a velocity of -0.0033 q0 / dt
        x_prev, xf = q0.copy(), q0 * (2 * _FILTER_B / (1.0 - _FILTER_A))
        v_prev, vf = np.zeros(16), np.zeros(16)
        total = cfg.total_steps
        steps = 0
        since_step = 0
        rows_t: list[float] = []
        rows_q: list[np.ndarray] = []
        rows_c: list[np.ndarray] = []
        rows_tau: list[np.ndarray] = []
        loop_s: list[float] = []
        busy_s: list[float] = []
        stepped: list[bool] = []
        lookahead: tuple[int, np.ndarray, np.ndarray] | None = None
        t_first = time.perf_counter()
        t_end = None if cfg.max_run_s is None else t_first + cfg.max_run_s
        self.started.set()
        first = True
        prev_stamp = stamp
        try:
            while True:
                if not first:
                    stamp = self._next_set(q, res)
                first = False
                # time between the sets from the hand's stamps: the driver divides by its fixed 3 ms,
                # which after a stall (skipped sets) would read the jump as a huge velocity and kick
                # the fingers through the D term
                gap = stamp - prev_stamp
                dt = min(max(gap, 0.5 * self.period_s), 20 * self.period_s) if 0.0 < gap < 1.0 else self.period_s
                prev_stamp = stamp
                t0 = time.perf_counter()
                self.watchdog.feed(t0)
                if self._stop.is_set():
                    raise OperatorStop("expected to run on, got a stop request from the operator")
                check_measured_limits(q, model.lower, model.upper, cfg.measured_limit_margin)
                # driver filter: position, then velocity of the filtered position
                xf_new = _FILTER_A * xf + _FILTER_B * x_prev + _FILTER_B * q
                v = (xf_new - xf) / dt
                vf = _FILTER_A * vf + _FILTER_B * v_prev + _FILTER_B * v
                xf, x_prev, v_prev = xf_new, q.copy(), v
                # planner
                err_vec = np.abs(goal[act_idx] - q[act_idx])  # (12,)
                reached = bool(err_vec.max() < cfg.reach_tol) and bool(np.all(cmd[act_idx] == goal[act_idx]))
                did_step = False
                if res.cycles >= cfg.settle_cycles and (reached or since_step >= cfg.max_cycles_per_step):
                    k = int(err_vec.argmax())
                    step_err = float(err_vec[k])
                    if steps > 0:
                        self.tracking.step(step_err, act[k])
                    if steps >= total:
                        res.final_tracking_error = step_err
                        break
                    if lookahead is not None and lookahead[0] == steps:
                        _, tips_next, joints_next = lookahead
                    else:
                        tips_in = predicted if cfg.planner_feedback == "predicted" else model.fingertips(q)
                        tips_next, joints_next = self._plan(tips_in, steps, res)
                    lookahead = None
                    new_goal = goal.copy()
                    new_goal[act_idx] = joints_next.reshape(12)  # (F, J) -> (12,) in planner order
                    self.shaper.check_target(new_goal, act)
                    goal = self.shaper.clamp(new_goal)
                    squeeze = squeeze_offset(model, goal, tips_next, cfg.squeeze_m)
                    predicted = tips_next
                    res.step_cycles.append(since_step)
                    steps += 1
                    res.planner_steps = steps
                    since_step = 0
                    did_step = True
                else:
                    since_step += 1
                cmd = self.shaper.step(cmd, goal)
                e_cmd = np.abs(cmd[act_idx] - q[act_idx])
                kc = int(e_cmd.argmax())
                self.tracking.cycle(float(e_cmd[kc]), act[kc])
                # joint PD (duty counts) / K + gravity compensation (N m)
                tau = (self.kp * (cmd + squeeze - q) - self.kd * vf) / self.k
                if cfg.gravity_compensation:
                    tau = tau + model.gravity_torques(q, self.gravity)
                tau = self.clip(tau)
                dev = self.transport.device_id
                for f in range(4):
                    self.transport.send(protocol.encode_torque(f, tau[4 * f : 4 * f + 4], self.hardware_major, dev))
                t1 = time.perf_counter()
                sent_wall = time.time()
                # look ahead: with predicted feedback the next planner input is known, so the
                # next step is computed now, after the torque frames went out
                if cfg.lookahead and cfg.planner_feedback == "predicted" and lookahead is None and steps < total:
                    lookahead = (steps, *self._plan(predicted, steps, res))
                t2 = time.perf_counter()
                loop_s.append(t1 - t0)
                busy_s.append(t2 - t0)
                stepped.append(did_step)
                # missed: torques later than one period after the hand sent the set (hand clock on
                # the same epoch, i.e. within a second), or the cycle's work longer than a period
                late = abs(sent_wall - stamp) < 1.0 and sent_wall - stamp > self.period_s
                if late or t2 - t0 > self.period_s:
                    res.deadline_misses += 1
                rows_t.append(t0 - t_first)
                rows_q.append(q.copy())
                rows_c.append(cmd.copy())
                rows_tau.append(tau)
                res.cycles += 1
                if t_end is not None and t1 > t_end:
                    raise OperatorStop(f"expected the run to finish within max_run_s = {cfg.max_run_s} s, got longer")
        finally:
            res.time = np.asarray(rows_t)
            res.measured = np.asarray(rows_q).reshape(-1, 16)
            res.commanded = np.asarray(rows_c).reshape(-1, 16)
            res.torque = np.asarray(rows_tau).reshape(-1, 16)
            res.loop_s = np.asarray(loop_s)
            res.busy_s = np.asarray(busy_s)
            res.stepped = np.asarray(stepped, dtype=bool)
            res.max_tracking_error = self.tracking.max_seen
            res.missed_cycles = res.deadline_misses + res.superseded_sets
            if res.measured.shape[0]:
                tips = np.stack([model.fingertips(r) for r in res.measured[:: max(1, len(res.measured) // 2000)]])
                res.rotation_deg = rotation_about_axis(torch.from_numpy(tips[:1]), torch.from_numpy(tips), cfg.axis).numpy()
                last = res.measured[-1]
                if math.isnan(res.final_tracking_error):
                    res.final_tracking_error = float(np.abs(goal[act_idx] - last[act_idx]).max())
                res.final_fingertip_error_m = float(np.linalg.norm(model.fingertips(last) - model.fingertips(goal), axis=1).max())
