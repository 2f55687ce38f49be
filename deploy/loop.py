"""The deploy loop: slaved to the hand's position frames, one cycle per 3 ms.

Start-up follows the V4 driver (``AllegroHandDrv.cpp``): drain the receive
queue, servo off, ask for hand information and serial number, set the
position period (3 ms, IMU and temperature off), servo on -- except that a hand
that is not a V4 (hardware major 4) is refused (``wrong_hand``, before any
torque: the driver would use K = 800 for it, we would not), and servo on waits
for the first position set, which must lie inside the joint limits and the
planner's training range (else the run stops with the servo never on).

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
   :mod:`deploy.grasp_force`), ``G`` at the previous set's joints (computed after
   that cycle's frames went out, off the path from set to torques); torque clip;
   four torque frames.

After the torque frames went out (the cycle's idle time): the planner
look-ahead, the frozen-joint and timing checks, the streamed run files
(:class:`deploy.recorder.RunRecorder`) and the progress report (with the
rotation reached so far).  Time is judged by the frames' bus stamps
(:class:`deploy.safety.StreamMonitor`), so a stall of this process is a
``loop_overrun``, never a silent hand.  Nothing is kept per cycle in memory
(timing histograms, a decimated trace), so a run may last hours.

The ring finger is held in a fixed pose.  Any exit ends in
:func:`deploy.safety.safe_stop`.

Shapes: joint vectors (16,) URDF order; fingertips (F, 3); planner joints (F, J).
"""

from __future__ import annotations

import gc
import logging
import math
import sys
import threading
import time
from dataclasses import dataclass, field
from typing import Callable, Sequence

import numpy as np
import torch

from anfis_torch.geometry import rotation_about_axis
from anfis_torch.grip import GripSettings

from . import protocol
from .grasp_force import GripControl
from .kinematics import PLANNER_FINGERS, RING_FINGER, HandModel
from .planner_file import LoadedPlanner, Step
from .realtime import set_realtime
from .recorder import RunRecorder
from .safety import (
    BadFrameMonitor,
    DeployError,
    FrozenJointMonitor,
    GraspLimit,
    HandFault,
    HandNotResponding,
    LatencyProbe,
    OperatorStop,
    PlannerGuard,
    SimCrashed,
    StreamMonitor,
    TargetShaper,
    TimeLimit,
    TorqueClip,
    TrackingMonitor,
    WrongHand,
    check_measured_limits,
    safe_stop,
)
from .stats import DecimatedTrace, Histogram, rss_mb
from .transport import Transport

__all__ = [
    "KP_DEFAULT",
    "KD_DEFAULT",
    "LoopConfig",
    "Progress",
    "RunResult",
    "DeployLoop",
    "active_joints",
]

log = logging.getLogger(__name__)

#: ``gains_pd.yaml`` of the V4 driver: duty counts per rad / per rad/s.  (16,)
KP_DEFAULT: tuple[float, ...] = (4000.0,) * 16
KD_DEFAULT: tuple[float, ...] = (150.0, 200.0, 150.0, 150.0) * 3 + (300.0, 200.0, 200.0, 150.0)

_FILTER_A, _FILTER_B = 0.6, 0.198
_ROTATION_SAMPLES = 4000  # rows of the trace the rotation reached is measured on at the end
_RSS_EVERY_S = 5.0
_SWITCH_INTERVAL_S = 2e-4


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
    planner_checks: bool = True  # stop (grasp_limit) where the planner's own checks refuse a step
    squeeze_along: str = "normals"  # "normals": against the planner's contact normals; "centroid"
    grip: GripSettings = field(default_factory=GripSettings)  # the squeeze follows the fingertips (anfis_torch/grip.py)
    ring_pose_deg: Sequence[float] | None = None
    startup_timeout_s: float = 1.0
    # safety
    target_margin: float = 0.005
    max_target_step: float = 0.01
    limit_tolerance: float = 0.05
    measured_limit_margin: float = 0.12
    torque_scale: float = 1.0
    input_margin_m: float = 0.005
    tracking_max_error: float = 0.25
    tracking_growing_steps: int = 8
    tracking_min_error: float = 0.03
    silent_ms: float = 100.0
    max_gap_ms: float = 60.0
    overrun_ms: float = 60.0
    max_latency_ms: float = 12.0
    latency_probe_s: float | None = 0.1
    frozen_motion: float = 0.002
    frozen_travel: float = 0.008
    frozen_cycles: int = 100
    max_bad_frames: int = 10
    max_run_s: float | None = None
    run_for_s: float | None = None
    rt_priority: int | None = 20  # SCHED_FIFO priority of the loop thread (Linux), None: leave as is
    gc_off: bool = True  # no garbage collection during the run (gc.freeze + gc.disable)
    progress_s: float = 0.25  # seconds between two progress reports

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
        if self.squeeze_along not in ("normals", "centroid"):
            raise ValueError(f"expected squeeze_along 'normals' or 'centroid', got {self.squeeze_along!r}")
        if self.planner_feedback not in ("predicted", "measured"):
            raise ValueError(f"expected planner_feedback 'predicted' or 'measured', got {self.planner_feedback!r}")
        for name in ("kp", "kd"):
            if len(getattr(self, name)) != 16:
                raise ValueError(f"expected 16 {name} gains, got {len(getattr(self, name))}")
        if self.ring_pose_deg is not None and len(self.ring_pose_deg) != 4:
            raise ValueError(f"expected 4 ring joint angles, got {len(self.ring_pose_deg)}")
        if self.run_for_s is not None and not self.run_for_s > 0:
            raise ValueError(f"expected run_for_s > 0 s or null, got {self.run_for_s}")
        if not self.period_ms < self.max_gap_ms < self.silent_ms:
            raise ValueError(f"expected period_ms < max_gap_ms < silent_ms (a stalled stream is named late before it "
                             f"is silent), got {self.period_ms}, {self.max_gap_ms} and {self.silent_ms}")
        if not self.overrun_ms > self.period_ms:
            raise ValueError(f"expected overrun_ms above period_ms = {self.period_ms}, got {self.overrun_ms}")
        if self.latency_probe_s is not None and not 0 < self.max_latency_ms < 1e3 * self.latency_probe_s:
            raise ValueError(f"expected 0 < max_latency_ms < latency_probe_s (in ms) = {1e3 * self.latency_probe_s:g}, "
                             f"got {self.max_latency_ms}")

    @property
    def steps_per_half(self) -> int:
        return int(round(self.angle_deg / self.step_deg))

    @property
    def total_steps(self) -> int:
        """Planner steps of the run: each cycle turns +angle and back (``run_for_s``: the first cycles' count)."""
        return 2 * self.steps_per_half * self.cycles

    def sense_at(self, step: int) -> int:
        """Sense of planner step ``step`` (0-based): out with ``sense``, back with ``-sense``."""
        return self.sense if (step // self.steps_per_half) % 2 == 0 else -self.sense


@dataclass
class Progress:
    """What the loop reports every ``progress_s``: planner steps (of ``total``), rotation (deg), missed cycles."""

    elapsed_s: float
    steps: int
    total: int
    rotation_deg: float
    commanded_deg: float
    peak_deg: float
    missed_cycles: int
    cycles: int


@dataclass
class RunResult:
    """What a run produced (see :func:`deploy.outputs.write_run_dir`); bounded in memory.

    Timing (:class:`deploy.stats.Histogram`, seconds):
        loop: compute per cycle, from the moment the loop took the set up to the moment
            its four torque frames were sent (FK, planner when it steps, safety, PD,
            gravity, encoding, sending); loop_planner / loop_other: the same split by
            cycles with and without a planner step; busy: all the cycle's work (with the
            look-ahead and the run files); lateness: from the set's bus stamp to the
            torques; set_gap: between the bus stamps of consecutive sets acted on;
            torque_gap: between our consecutive torque sets; planner: one planner call; files:
            the run files' work of a cycle (formatting, and a write to disk every 0.5 s).
    missed_cycles = deadline_misses + superseded_sets: cycles whose torques left more
        than one period after the set's stamp (or whose work took longer than a
        period), and sets never acted on because a newer one was queued.
    max_tracking_error: max over cycles of |commanded - measured| on the 12 planner joints (rad).
    trace: time, measured, commanded, torque of the cycles, decimated to at most 20000
        rows (every cycle up to about a minute; ``joints.csv`` has them all):
        ``time (C,)``, ``measured, commanded, torque (C, 16)``.
    rotation: (t s, rotation deg) over the trace (at most 4000 rows and the last cycle), measured
        at the end: the grasp's best-fit rotation about the run's axis from the start (FK of
        the measured joints); rotation_peak_deg, rotation_final_deg from it.
    rss_mb: (t s, MB) of this process every 5 s.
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
    bad_frames: int = 0
    hand_info: protocol.HandInfo | None = None
    serial: protocol.Serial | None = None
    realtime: str = ""
    started_wall: float = float("nan")
    stopped_wall: float = float("nan")
    duration_s: float = 0.0
    max_set_gap_s: float = 0.0
    first_step_s: float | None = None  # time of the first planner step (s since the first cycle)
    max_torque_gap_s: float = 0.0
    max_reply_s: float = 0.0
    loop: Histogram = field(default_factory=Histogram)
    loop_planner: Histogram = field(default_factory=Histogram)
    loop_other: Histogram = field(default_factory=Histogram)
    busy: Histogram = field(default_factory=Histogram)
    lateness: Histogram = field(default_factory=lambda: Histogram(bin_s=1e-5, max_s=0.1))
    set_gap: Histogram = field(default_factory=lambda: Histogram(bin_s=1e-5, max_s=0.1))
    torque_gap: Histogram = field(default_factory=lambda: Histogram(bin_s=1e-5, max_s=0.1))
    planner: Histogram = field(default_factory=Histogram)
    files: Histogram = field(default_factory=Histogram)
    step_cycles_total: int = 0
    commanded_peak_deg: float = 0.0
    rotation_peak_deg: float = 0.0
    rotation_final_deg: float = 0.0
    trace: DecimatedTrace = field(default_factory=lambda: DecimatedTrace(49))
    rotation: DecimatedTrace = field(default_factory=lambda: DecimatedTrace(2, 4000))
    rss_mb: DecimatedTrace = field(default_factory=lambda: DecimatedTrace(2, 2000))
    safe_stop_errors: list[str] = field(default_factory=list)
    unknown_samples: list = field(default_factory=list)

    @property
    def time(self) -> np.ndarray:
        return self.trace.rows[:, 0]

    @property
    def measured(self) -> np.ndarray:
        return self.trace.rows[:, 1:17]

    @property
    def commanded(self) -> np.ndarray:
        return self.trace.rows[:, 17:33]

    @property
    def torque(self) -> np.ndarray:
        return self.trace.rows[:, 33:49]

    @property
    def rotation_deg(self) -> np.ndarray:
        return self.rotation.rows[:, 1]


def _rotation_deg(p0: np.ndarray, p: np.ndarray, axis: int) -> np.ndarray:
    """Best-fit rotation (deg) of the fingertip triangle from p0 to each of p about ``axis``.  p0: (F, 3), p: (T, F, 3) -> (T,)"""
    return rotation_about_axis(torch.from_numpy(p0), torch.from_numpy(p), axis).numpy()


class DeployLoop:
    """Runs one deploy session on ``transport`` (owned: closed at the end).

    Args:
        transport, planner, model, cfg: the bus, the loaded planner file, the hand model, the settings.
        recorder: where the run streams its files (owned: closed at the end); default: none,
            a trace in memory only.
        hand_health: ``hand_health(grace_s) -> str | None``: for a simulated hand, why it died
            (None while it runs); asked when the hand falls silent, so that a crash is
            reported as ``sim_crashed``.
        progress: called with a :class:`Progress` every ``cfg.progress_s`` (in the loop's idle time).

    Call :meth:`run` once; :meth:`request_stop` (any thread, e.g. a SIGINT
    handler) ends it with stop reason ``operator``.
    """

    def __init__(
        self,
        transport: Transport,
        planner: LoadedPlanner,
        model: HandModel,
        cfg: LoopConfig,
        recorder: RunRecorder | None = None,
        hand_health: Callable[[float], str | None] | None = None,
        progress: Callable[[Progress], None] | None = None,
    ) -> None:
        self.transport = transport
        self.planner = planner
        self.model = model
        self.cfg = cfg
        self.recorder = recorder or RunRecorder(None)
        self.hand_health = hand_health
        self.progress = progress
        transport.listeners.append(self.recorder)
        self.period_s = cfg.period_ms * 1e-3
        self.active = active_joints()
        self.active_arr = np.array(self.active)
        self.kp = np.asarray(cfg.kp, float)
        self.kd = np.asarray(cfg.kd, float)
        self.gravity = np.asarray(cfg.gravity, float)
        self.shaper = TargetShaper(model.lower, model.upper, cfg.target_margin, cfg.max_target_step, cfg.limit_tolerance)
        self.guard = PlannerGuard(planner.input_lower, planner.input_upper, cfg.input_margin_m)
        self.tracking = TrackingMonitor(cfg.tracking_max_error, cfg.tracking_growing_steps, cfg.tracking_min_error)
        self.stream = StreamMonitor(self.period_s, cfg.silent_ms * 1e-3, cfg.max_gap_ms * 1e-3, cfg.overrun_ms * 1e-3)
        self.probe = None if cfg.latency_probe_s is None else LatencyProbe(cfg.latency_probe_s, cfg.max_latency_ms * 1e-3)
        self.frozen = FrozenJointMonitor(self.active, cfg.frozen_motion, cfg.frozen_travel, cfg.frozen_cycles)
        self.bad = BadFrameMonitor(cfg.max_bad_frames, 1.0)
        transport.on_bad = self.bad.bad
        self._stop = threading.Event()
        self.hardware_major = protocol.V4_HARDWARE_MAJOR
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
                crash = self.hand_health(0.3) if self.hand_health is not None else None
                if crash:
                    raise SimCrashed(crash)
                raise HandNotResponding(
                    f"expected the hand to answer the {' and '.join(missing)} request within "
                    f"{self.cfg.startup_timeout_s} s, got no answer"
                )
            if self._stop.is_set():
                raise OperatorStop("expected to start the hand, got a stop request from the operator")
            frame = t.poll(max(remaining, 0.0))
            if isinstance(frame, protocol.HandInfo):
                res.hand_info = frame
            elif isinstance(frame, protocol.Serial):
                res.serial = frame
        info, serial = res.hand_info, res.serial
        hw = f"hardware {info.hardware_version:#06x} (V{info.hardware_major}.{info.hardware_version & 0xFF})"
        said = (f"hand {serial.full} {hw}, firmware {info.firmware_version:#06x}, "
                f"{'right' if info.hand_type == 0 else 'left'} hand, {info.temperature_c} °C, status {info.status:#04x}")
        if not serial.is_ascii:
            log.warning("the hand's serial number has non-ASCII bytes %s (shown as %s, as the driver prints them raw)",
                        serial.raw.hex(" "), serial.full)
        if info.hardware_major != protocol.V4_HARDWARE_MAJOR:
            raise WrongHand(
                f"expected an Allegro Hand V4 (hardware major {protocol.V4_HARDWARE_MAJOR}), got {said}: this loop "
                f"speaks to V4 hands only (the driver would drive a major {info.hardware_major} with K = "
                f"{protocol.torque_counts_per_nm(info.hardware_major)} and other duty limits)"
            )
        if info.over_temperature or info.communication_fault:
            raise HandFault(f"expected a hand without faults, got {said} (over-temperature 0x02, communication 0x04)")
        self.hardware_major = info.hardware_major
        self.k = protocol.torque_counts_per_nm(self.hardware_major)
        self.clip = TorqueClip(self.hardware_major, self.cfg.torque_scale)
        log.info("%s; K = %d", said, self.k)
        t.send(protocol.encode_set_periods(self.cfg.period_ms, 0, 0, t.device_id))
        # servo on follows in _loop, once the first position set passed the checks

    # -- frame sets --------------------------------------------------------------

    def _take(self, frame: protocol.Positions) -> bool:
        """Add one position frame to the set being assembled; True when it completes the set."""
        self.stream.arrived(frame.timestamp, time.time())
        f = frame.finger
        self._asm[4 * f : 4 * f + 4] = frame.radians
        self._mask |= 1 << f
        if self._mask != 0xF:
            return False
        self._mask = 0
        self._set_stamp = frame.timestamp
        self.stream.complete(frame.timestamp)  # hand_late when this set came too long after the last
        return True

    def _other(self, frame: protocol.Frame | None) -> None:
        """A frame that is not a position frame: the latency probe's reply."""
        if isinstance(frame, protocol.HandInfo) and self.probe is not None:
            self.stream.arrived(frame.timestamp, time.time())
            self.probe.answered(self.stream.local(frame.timestamp), frame)

    def _drain_sets(self, q: np.ndarray) -> int:
        """Take every queued frame; q (16,) gets the newest complete set.  Returns how many sets completed."""
        complete = 0
        for frame in self.transport.read_available(4096):
            if isinstance(frame, protocol.Positions):
                if self._take(frame):
                    complete += 1
                    q[:] = self._asm
            else:
                self._other(frame)
        return complete

    def _next_set(self, q: np.ndarray, res: RunResult) -> float:
        """Fill q (16,) from the next complete set of 4 position frames; returns its bus stamp.

        Frames already queued are read first; when they hold several complete
        sets the newest is used and the older ones count as superseded (missed).
        Silence is judged only after the queue is empty, so a stall of this
        process is never taken for a silent hand.
        """
        complete = self._drain_sets(q)
        if complete:
            res.superseded_sets += complete - 1
            return self._set_stamp
        t = self.transport
        while True:
            if self._stop.is_set():
                raise OperatorStop("expected to run on, got a stop request from the operator")
            now = time.time()
            remaining = self.stream.silent_deadline() - now
            if remaining <= 0:
                complete = self._drain_sets(q)  # what came while this process was not running
                if complete:
                    res.superseded_sets += complete - 1
                    return self._set_stamp
                crash = self.hand_health(0.3) if self.hand_health is not None else None
                if crash:
                    raise SimCrashed(crash)
                raise self.stream.silent(now, [f for f in range(4) if self._mask >> f & 1])
            frame = t.poll(min(remaining, 0.05))
            if isinstance(frame, protocol.Positions):
                if self._take(frame):
                    q[:] = self._asm
                    return self._set_stamp
            elif frame is not None:
                self._other(frame)

    def _plan(self, tips_in: np.ndarray, step: int, res: RunResult) -> Step:
        """One checked planner call.  tips_in: (F, 3) -> :class:`~deploy.planner_file.Step`
        (its ``reason`` is acted on when the step is taken)."""
        tp = time.perf_counter()
        self.guard.check_input(tips_in)
        out = self.planner.plan(tips_in, self.cfg.axis, self.cfg.sense_at(step))
        self.guard.check_output(out.tips, out.joints)
        res.planner.add(time.perf_counter() - tp)
        return out

    def _squeeze_normals(self, normals: np.ndarray | None) -> np.ndarray | None:
        """The planner's normals when the squeeze follows them (else None: toward the centroid)."""
        return normals if self.cfg.squeeze_along == "normals" else None

    # -- main --------------------------------------------------------------------

    def run(self) -> RunResult:
        """Start the hand, run the rotation, stop safely.  Never raises a :class:`DeployError`."""
        res = RunResult()
        res.commanded_peak_deg = self.cfg.sense * self.cfg.angle_deg
        torch_threads = torch.get_num_threads()
        torch.set_num_threads(1)
        # subnormal floats (the planner's far-out grades, its solver's tiny terms) take microcode
        # assists on x86: an AOTInductor step took 250 us instead of 165 us on some grasps; flushed
        # to zero (values below 2.2e-308 in float64) the step time does not hang on the input
        flush = torch.set_flush_denormal(True)
        rt = set_realtime(self.cfg.rt_priority)
        res.realtime = rt.detail
        # another thread of this process holding the GIL (a simulated hand in a thread, the user's
        # own) hands it over after the switch interval: 0.2 ms instead of Python's 5 ms
        switch = sys.getswitchinterval()
        sys.setswitchinterval(_SWITCH_INTERVAL_S)
        gc_was_on = gc.isenabled()
        if self.cfg.gc_off:
            # a full collection of a big heap stalls the thread for 100+ ms: move what exists to the
            # permanent generation and collect nothing during the run (per-cycle garbage is acyclic)
            gc.freeze()
            gc.disable()
        res.started_wall = time.time()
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
            res.stopped_wall = time.time()
            res.safe_stop_errors = safe_stop(self.transport, self.hardware_major)
            try:
                self.recorder.close()
            finally:
                torch.set_num_threads(torch_threads)
                if flush:
                    torch.set_flush_denormal(False)  # a fresh process's default
                sys.setswitchinterval(switch)
                rt.restore()
                if self.cfg.gc_off:
                    gc.unfreeze()
                    if gc_was_on:
                        gc.enable()
            res.unknown_frames = self.transport.unknown_frames
            res.bad_frames = self.transport.bad_frames
            res.unknown_samples = list(self.transport.unknown_samples)
            res.trace = self.recorder.trace
            self._measure_rotation(res)
        return res

    def _measure_rotation(self, res: RunResult) -> None:
        """The rotation reached, over the run's trace (at most 4000 rows, and the last): one batched fit."""
        tips0 = getattr(self, "_tips0", None)
        rows = res.trace.rows
        if tips0 is None or not len(rows):
            return
        idx = np.unique(np.r_[np.linspace(0, len(rows) - 1, min(len(rows), _ROTATION_SAMPLES)).astype(int), len(rows) - 1])
        tips = np.stack([self.model.fingertips(rows[i, 1:17]) for i in idx])  # (T, F, 3)
        rot = _rotation_deg(tips0, tips, self.cfg.axis)  # (T,)
        for t, r in zip(rows[idx, 0], rot):
            res.rotation.add(np.array([t, r]))
        res.rotation_final_deg = float(rot[-1])
        res.rotation_peak_deg = float(rot[np.argmax(np.abs(rot))])

    def _loop(self, res: RunResult) -> None:
        cfg, model = self.cfg, self.model
        act, act_idx = self.active, self.active_arr
        q = np.zeros(16)
        self.stream.expect_first(time.time(), cfg.startup_timeout_s)  # the first set may take a while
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
        normals0 = self.planner.normals(tips0) if cfg.squeeze_m > 0 else None
        grip = GripControl(model, cfg.squeeze_m, cfg.grip, self.period_s)
        squeeze = grip.step(goal, tips0, self._squeeze_normals(normals0))  # (16,) PD only
        # the start pose is within the limits and the planner's range: servo on, and act on the
        # next set (the first one is old by now)
        self.transport.send(protocol.encode_system_on(self.transport.device_id))
        stamp = self._next_set(q, res)
        predicted = tips0.copy()
        # filter state (driver): previous raw / filtered position and velocity
        # start the filter at its fixed point: its DC gain is 2 * 0.198 / (1 - 0.6) = 0.99, so a
        # filtered position started at q0 would read as a velocity of -0.0033 q0 / dt
        x_prev, xf = q0.copy(), q0 * (2 * _FILTER_B / (1.0 - _FILTER_A))
        v_prev, vf = np.zeros(16), np.zeros(16)
        total = cfg.total_steps
        cycle_steps = 2 * cfg.steps_per_half
        steps = 0
        since_step = 0
        commanded_deg = 0.0
        lookahead: tuple[int, Step] | None = None
        t_first = time.perf_counter()
        t_end = None if cfg.max_run_s is None else t_first + cfg.max_run_s
        next_progress = t_first
        next_rss = t_first
        self.started.set()
        first = True
        prev_stamp = stamp
        prev_sent = 0.0
        peak_so_far = 0.0
        self._tips0 = tips0
        g_next: np.ndarray | None = None
        try:
            while True:
                if not first:
                    stamp = self._next_set(q, res)
                first = False
                # time between the sets from the hand's stamps: the driver divides by its fixed 3 ms,
                # which after a stall (skipped sets) would read the jump as a huge velocity and kick
                # the fingers through the D term
                set_gap = stamp - prev_stamp
                dt = min(max(set_gap, 0.5 * self.period_s), 20 * self.period_s) if 0.0 < set_gap < 1.0 else self.period_s
                prev_stamp = stamp
                t0 = time.perf_counter()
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
                    if steps >= total and cfg.run_for_s is not None and time.perf_counter() - t_first < cfg.run_for_s:
                        total += cycle_steps  # run_for_s: one more out-and-back cycle
                    if steps >= total:
                        res.final_tracking_error = step_err
                        break
                    if lookahead is not None and lookahead[0] == steps:
                        planned = lookahead[1]
                    else:
                        tips_in = predicted if cfg.planner_feedback == "predicted" else model.fingertips(q)
                        planned = self._plan(tips_in, steps, res)
                    lookahead = None
                    if planned.reason and cfg.planner_checks:
                        res.final_tracking_error = step_err
                        raise GraspLimit(f"expected the planner to accept step {steps + 1} of {total}, got a "
                                         f"refusal by its {planned.reason} check at {commanded_deg:+.1f} deg "
                                         f"commanded")
                    tips_next, joints_next = planned.tips, planned.joints
                    new_goal = goal.copy()
                    new_goal[act_idx] = joints_next.reshape(12)  # (F, J) -> (12,) in planner order
                    self.shaper.check_target(new_goal, act)
                    goal = self.shaper.clamp(new_goal)
                    squeeze = grip.step(goal, tips_next, self._squeeze_normals(planned.normals))
                    predicted = tips_next
                    commanded_deg += cfg.sense_at(steps) * cfg.step_deg
                    res.step_cycles_total += since_step
                    if steps == 0:
                        res.first_step_s = t0 - t_first
                    steps += 1
                    res.planner_steps = steps
                    since_step = 0
                    did_step = True
                else:
                    since_step += 1
                cmd = self.shaper.step(cmd, goal)
                # joint PD (duty counts) / K + gravity compensation (N m), the gravity of the previous
                # set's joints (computed after that cycle's torques went out; 3 ms change nothing)
                tau = (self.kp * (cmd + squeeze - q) - self.kd * vf) / self.k
                if cfg.gravity_compensation:
                    tau = tau + (g_next if g_next is not None else model.gravity_torques(q, self.gravity))
                tau = self.clip(tau)
                for msg in protocol.encode_hand_torques(tau, self.hardware_major, self.transport.device_id):
                    self.transport.send(msg)
                t1 = time.perf_counter()
                sent_wall = time.time()
                if res.cycles:
                    res.torque_gap.add(sent_wall - prev_sent)
                    res.set_gap.add(set_gap)
                prev_sent = sent_wall
                res.cycles += 1
                late = self.stream.torques_sent(sent_wall, stamp)  # loop_overrun beyond the budget
                res.lateness.add(late)
                # -- the cycle's idle time: nothing below delays this cycle's torques --
                e_cmd = np.abs(cmd[act_idx] - q[act_idx])
                kc = int(e_cmd.argmax())
                self.tracking.cycle(float(e_cmd[kc]), act[kc])
                self.frozen.cycle(q, cmd + squeeze)  # the PD target: a squeezing finger pushes toward it
                squeeze = grip.cycle(q, cmd)  # the next cycle's squeeze (fixed unless control.grip.enabled)
                if cfg.gravity_compensation:
                    g_next = model.gravity_torques(q, self.gravity)
                dev = self.transport.device_id
                if self.probe is not None and self.probe.due(sent_wall):  # hand_late on late answers
                    self.transport.send(protocol.encode_hand_info_request(dev))
                    self.probe.sent(time.time())
                self.recorder.row(t0 - t_first, q, cmd, tau)
                # look ahead: with predicted feedback the next planner input is known, so the
                # next step is computed now, after the torque frames went out
                if cfg.lookahead and cfg.planner_feedback == "predicted" and lookahead is None and steps < total:
                    lookahead = (steps, self._plan(predicted, steps, res))
                tf = time.perf_counter()
                self.recorder.service()
                res.files.add(time.perf_counter() - tf)
                if t1 >= next_rss:
                    res.rss_mb.add(np.array([t1 - t_first, rss_mb()]))
                    next_rss = t1 + _RSS_EVERY_S
                if self.progress is not None and t1 >= next_progress:  # the rotation reached so far (about 1 ms)
                    next_progress = t1 + cfg.progress_s
                    rot = float(_rotation_deg(tips0, model.fingertips(q)[None], cfg.axis)[0])
                    if abs(rot) > abs(peak_so_far):
                        peak_so_far = rot
                    self.progress(Progress(t1 - t_first, steps, total, rot, commanded_deg, peak_so_far,
                                           res.deadline_misses + res.superseded_sets, res.cycles))
                t2 = time.perf_counter()
                loop_dt = t1 - t0
                res.loop.add(loop_dt)
                (res.loop_planner if did_step else res.loop_other).add(loop_dt)
                res.busy.add(t2 - t0)
                # missed: torques later than one period after the set's stamp, or the cycle's work
                # longer than a period
                if late > self.period_s or t2 - t0 > self.period_s:
                    res.deadline_misses += 1
                if t_end is not None and t1 > t_end:
                    raise TimeLimit(f"expected the run to finish within max_run_s = {cfg.max_run_s} s, got longer")
        finally:
            res.max_tracking_error = self.tracking.max_seen
            res.missed_cycles = res.deadline_misses + res.superseded_sets
            res.max_set_gap_s = self.stream.max_gap_seen
            res.max_torque_gap_s = self.stream.max_torque_gap_seen
            res.max_reply_s = 0.0 if self.probe is None else self.probe.max_seen
            res.duration_s = time.perf_counter() - t_first
            if res.cycles:
                last = q
                if math.isnan(res.final_tracking_error):
                    res.final_tracking_error = float(np.abs(goal[act_idx] - last[act_idx]).max())
                res.final_fingertip_error_m = float(np.linalg.norm(model.fingertips(last) - model.fingertips(goal), axis=1).max())
