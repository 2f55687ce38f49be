"""A simulated Allegro V4 hand: a node on the CAN bus speaking the V4 protocol.

``python -m deploy.run ... bus=sim`` runs it in a process of its own on a
private ``udp_multicast`` group (:mod:`deploy.hand_node`, through
:func:`make_node`), so that it does not share the loop's interpreter, GIL or
fate.  Tests also run it as a thread beside the loop on a ``virtual`` bus
(:meth:`SimHand.start`), and ``python -m deploy.sim_hand`` runs one alone.  It
answers like the hand:

* system on/off (servo), set periods (position streaming every N ms, 0 stops it),
  position frames of the four fingers every period, RTR requests for one
  position frame, hand information (hardware 4.x, right hand, status bits) and
  serial number;
* torque (duty) frames drive a joint model, one decoupled joint per axis:
  ``I_j qdd = duty / K - G_j(q) - b qd - friction``, with ``I_j`` the diagonal
  of the finger's inertia matrix at the start pose (URDF inertials) plus a
  motor armature, gravity ``G(q)`` from the URDF inertials, viscous damping,
  Coulomb friction (stiction as an implicit impulse) and inelastic joint stops
  ``stop_margin`` outside the URDF limits (the URDF limits are the xacro's
  mechanical range moved 0.1 rad inwards).  Semi-implicit Euler at ``substep_s``.
  The hand rests in its start pose (the pose it was left in) until the servo
  first goes on, so the start does not depend on how long the PC takes to start;
  after a servo off, gravity acts.
* faults after ``fault_after_s`` seconds of servo on: ``silent`` (sends nothing
  more), ``garbage`` (adds malformed or foreign frames to every broadcast, of
  the kinds ``garbage_kinds``), ``frozen_joint`` (joint ``frozen_joint`` stuck
  where it is), ``latency`` (every outgoing frame held back ``latency_ms``),
  ``crash`` (the simulation raises, as a bug would).  The wall-clock time the
  fault began is in :meth:`SimHand.stats` (``fault_started_wall``).

The numbers of the joint model (armature, damping, friction) are not measured
on a hand: they are chosen so the driver's default PD gains (kp 4000, kd
150-300 counts) are well damped at the 3 ms cycle, as on the real hand, and
stay stable when the torques come late: with the driver's velocity filter and
a 3 ms hold, an armature of 1e-3 kg m^2 left the thumb's joint 13 in a limit
cycle (saturated torque) with 2 ms of extra delay, 3e-3 (damping ratio 0.9)
with 12-15 ms.  A geared DC motor reflects ``J_rotor N^2`` (1e-8 to 1e-7 kg
m^2 at N of a few hundred: 1e-3 to 1e-2 kg m^2), so both are plausible.

Shapes: joint vectors ``(16,)`` in URDF order.
"""

from __future__ import annotations

import argparse
import dataclasses
import heapq
import logging
import signal
import threading
import time
from dataclasses import dataclass
from typing import Any, Mapping, Sequence

import can
import numpy as np

from . import protocol
from .kinematics import HandModel, load_hand_model
from .realtime import set_realtime
from .transport import HAND_ACCEPTS, BusConfig, Transport, open_bus

__all__ = ["FAULTS", "GARBAGE_KINDS", "SimParams", "SimHand", "SimulatedCrash", "DEFAULT_POSE_DEG", "params_from_config",
           "make_node", "main"]

log = logging.getLogger(__name__)

FAULTS: tuple[str, ...] = ("silent", "garbage", "frozen_joint", "latency", "crash")
#: Garbage frames, by kind: 0 unknown command id, 1 position id with a short payload, 2 extended id,
#: 3 another device id, 4 error frame, 5 serial reply with non-ASCII bytes, 6 a PC -> hand command.
#: 1, 4 and 6 are bad for the PC (on the hand's own ids, or error frames); 0, 2, 3 are foreign; 5 is valid.
GARBAGE_KINDS: tuple[int, ...] = tuple(range(7))


class SimulatedCrash(RuntimeError):
    """The ``crash`` fault: the simulated hand fails as a bug in it would."""

#: Start pose of the simulated hand (degrees, URDF order): a three-finger
#: precision grasp, index and middle flexed towards the opposed thumb (tips
#: 5-6 cm apart), ring at the driver's home pose (5, -5, 50, 45).  The finger
#: joints are the project IK's posture for these fingertips (the redundant joint
#: resolved toward mid-range, as every IK of the project does).  From it the
#: grasp can turn ±30° about X inside the joint limits (Y: -24.5/+30, Z: -26.5/+22.5).
DEFAULT_POSE_DEG: tuple[float, ...] = (0.0, 56.16, 30.41, 26.64) * 2 + (5.0, -5.0, 50.0, 45.0) + (63.11, 32.22, 42.65, 37.19)


@dataclass
class SimParams:
    """Parameters of the simulated hand (SI units, angles in rad unless *_deg)."""

    initial_pose_deg: Sequence[float] = DEFAULT_POSE_DEG
    gravity: Sequence[float] = (0.0, 0.0, -9.81)  # palm frame, m/s^2
    armature: float = 3.0e-3  # kg m^2, reflected motor inertia added to every joint
    damping: float = 0.02  # N m s / rad
    friction: float = 0.005  # N m, Coulomb
    stop_margin: float = 0.1  # rad, mechanical stops outside the URDF limits
    substep_s: float = 0.0005
    hardware_version: int = 0x0401  # major 4 (byte 1), minor 1
    firmware_version: int = 0x0203
    hand_type: int = 0  # right
    temperature_c: int = 35
    serial: str = "SIM00001"
    noise_counts: float = 0.0  # std of encoder noise, counts
    seed: int = 0
    fault: str | None = None
    fault_after_s: float = 1.0  # after servo on
    frozen_joint: int = 1
    latency_ms: float = 20.0
    garbage_per_cycle: int = 2
    garbage_kinds: Sequence[int] = GARBAGE_KINDS
    record: bool = True  # keep the received commands (tests; grows with the run)

    def __post_init__(self) -> None:
        if self.fault is not None and self.fault not in FAULTS:
            raise ValueError(f"expected sim.fault one of {FAULTS} or null, got {self.fault!r}")
        if len(self.initial_pose_deg) != 16:
            raise ValueError(f"expected 16 initial joint angles, got {len(self.initial_pose_deg)}")
        if not 0 <= self.frozen_joint < 16:
            raise ValueError(f"expected sim.frozen_joint in 0..15, got {self.frozen_joint}")
        self.garbage_kinds = tuple(int(k) for k in self.garbage_kinds)
        if not self.garbage_kinds or not set(self.garbage_kinds) <= set(GARBAGE_KINDS):
            raise ValueError(f"expected sim.garbage_kinds a non-empty subset of {GARBAGE_KINDS}, got {self.garbage_kinds}")


@dataclass
class _Received:
    time: float
    frame: protocol.Frame


class SimHand:
    """The simulated hand on ``bus`` (owned: shut down by :meth:`stop`).

    In a thread of this process: a context manager, or :meth:`start` / :meth:`stop`.
    In the calling thread (its own process): :meth:`serve` until an event is set.
    """

    def __init__(self, bus: can.BusABC, model: HandModel | None = None, params: SimParams | None = None) -> None:
        self.params = params or SimParams()
        self.model = model or load_hand_model()
        p = self.params
        self.transport = Transport(bus, accept=HAND_ACCEPTS, name="sim-hand")
        self.q = np.radians(np.asarray(p.initial_pose_deg, float))  # (16,)
        self.qd = np.zeros(16)
        self.gravity = np.asarray(p.gravity, float)
        self.inertia = self.model.mass_matrix_diagonal(self.q) + p.armature  # (16,)
        self.stop_lo = self.model.lower - p.stop_margin
        self.stop_hi = self.model.upper + p.stop_margin
        self.k = protocol.torque_counts_per_nm((p.hardware_version >> 8) & 0xFF)
        self.duty = np.zeros(16)
        self.servo_on = False
        self.period_s = 0.0
        self.servo_on_since: float | None = None
        self.resting = True  # the joints stay in the start pose until the first servo on
        self.broadcasts = 0
        self.garbage_sent = 0
        self.torque_frames = 0
        self.received: list[_Received] = []
        self.frozen_at: float | None = None
        self.fault_started_wall: float | None = None
        self.servo_on_wall: float | None = None
        self._rng = np.random.default_rng(p.seed)
        self._t_phys: float | None = None
        self._g = np.zeros(16)
        self._t_g = -1.0
        self._next_broadcast = 0.0
        self._delayed: list[tuple[float, int, can.Message]] = []
        self._events: list[tuple[float, protocol.Frame]] = []
        self._seq = 0
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._rt_priority: int | None = None
        self._lock = threading.Lock()
        self.error: BaseException | None = None

    # -- lifetime --------------------------------------------------------------

    def start(self, rt_priority: int | None = None) -> "SimHand":
        """Run :meth:`serve` in a thread of this process (an error ends up in :attr:`error`),
        under SCHED_FIFO at ``rt_priority`` where the OS allows it."""
        if self._thread is not None:
            raise RuntimeError("expected a stopped simulated hand, got one already running")
        self._rt_priority = rt_priority
        self._thread = threading.Thread(target=self._thread_main, name="sim-hand", daemon=True)
        self._thread.start()
        return self

    def stop(self) -> None:
        """Stop the thread and shut the bus down (idempotent)."""
        if self.transport.closed:
            return
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=2.0)
            if not self._thread.is_alive() and self.error is None:
                for frame in self.transport.read_available(256):  # what arrived last still counts
                    self._handle(frame, time.perf_counter())
                self._integrate(time.perf_counter())
        self.transport.close()

    def __enter__(self) -> "SimHand":
        return self if self._thread is not None else self.start()

    def __exit__(self, *exc: object) -> None:
        self.stop()

    def state(self) -> tuple[np.ndarray, np.ndarray]:
        """(q, qd), both (16,), copied under the lock."""
        with self._lock:
            return self.q.copy(), self.qd.copy()

    def crash_report(self, grace_s: float = 0.0) -> str | None:
        """What killed the hand's thread, or None while it runs (the loop's ``hand_health``)."""
        if self.error is None and self._thread is not None and grace_s > 0:
            self._thread.join(timeout=grace_s)
        if self.error is None:
            return None
        return f"the simulated hand's thread died: {type(self.error).__name__}: {self.error}"

    def stats(self, **context: Any) -> dict[str, Any]:
        """What the hand did (for the run's ``run_info.json``); wall-clock times from ``time.time()``.
        ``context`` (what the run says at its end) is not needed here."""
        p = self.params
        return {"fault": p.fault, "fault_after_s": p.fault_after_s, "fault_started_wall": self.fault_started_wall,
                "servo_on_wall": self.servo_on_wall, "broadcasts": self.broadcasts, "garbage_sent": self.garbage_sent,
                "torque_frames": self.torque_frames, "frozen_joint": p.frozen_joint if p.fault == "frozen_joint" else None,
                "frozen_at_rad": self.frozen_at}

    # -- the hand's work ------------------------------------------------------------

    def _thread_main(self) -> None:
        set_realtime(self._rt_priority, who="sim-hand thread")  # this thread only; it ends with the thread
        try:
            self.serve(self._stop)
        except BaseException as err:  # kept for whoever started us
            self.error = err
            log.exception("simulated hand stopped on an error")

    def serve(self, stop: threading.Event) -> None:
        """Be the hand until ``stop`` is set; an error (or the ``crash`` fault) propagates."""
        while not stop.is_set():
            now = time.perf_counter()
            if self.period_s > 0.0 and now >= self._next_broadcast:
                self._integrate(now)
                self._broadcast(now)
                self._next_broadcast += self.period_s
                if self._next_broadcast < now:  # fell behind: do not burst
                    self._next_broadcast = now + self.period_s
            elif self.period_s == 0.0:
                self._integrate(now)
            self._release(now)
            if self.params.fault == "crash" and self._fault_active(now):
                raise SimulatedCrash(f"simulated crash (sim.fault=crash) {self.params.fault_after_s} s after servo on")
            wake = now + 0.002
            if self.period_s > 0.0:
                wake = min(wake, self._next_broadcast)
            if self._delayed:
                wake = min(wake, self._delayed[0][0])
            frame = self.transport.poll(max(0.0, wake - time.perf_counter()))
            if frame is not None:
                self._handle(frame, time.perf_counter())
                for frame in self.transport.read_available(64):
                    self._handle(frame, time.perf_counter())

    def _fault_active(self, now: float) -> bool:
        p = self.params
        active = p.fault is not None and self.servo_on_since is not None and now - self.servo_on_since >= p.fault_after_s
        if active and self.fault_started_wall is None:
            self.fault_started_wall = time.time() - (now - (self.servo_on_since + p.fault_after_s))  # type: ignore[operator]
        return active

    def _integrate(self, now: float) -> None:
        """Advance the joint model to ``now``, applying queued commands at their arrival times."""
        for t, frame in self._events:
            self._advance(t)
            self._apply(frame, t)
        self._events.clear()
        self._advance(now)

    def _advance(self, now: float) -> None:
        if self._t_phys is None:
            self._t_phys = now
            return
        p = self.params
        h = p.substep_s
        n = int((now - self._t_phys) / h)
        if n <= 0:
            return
        self._t_phys += n * h
        if self.resting:  # in the start pose, as the hand was left, until the servo first goes on
            return
        n = min(n, 200)  # a stalled thread does not integrate seconds at once
        if now - self._t_g > 0.003:  # gravity changes little in 3 ms; each evaluation costs 0.1-0.5 ms
            self._g = self.model.gravity_torques(self.q, self.gravity)  # (16,)
            self._t_g = now
        frozen = self._fault_active(now) and p.fault == "frozen_joint"
        if frozen and self.frozen_at is None:
            self.frozen_at = float(self.q[p.frozen_joint])
        tau_m = self.duty / self.k if self.servo_on else np.zeros(16)
        fr = p.friction * h / self.inertia
        q, qd = self.q.copy(), self.qd.copy()
        for _ in range(n):
            tau = tau_m - self._g - p.damping * qd
            v = qd + h * tau / self.inertia
            v = np.where(np.abs(v) <= fr, 0.0, v - np.sign(v) * fr)
            q = q + h * v
            lo, hi = q < self.stop_lo, q > self.stop_hi
            if lo.any() or hi.any():
                q = np.clip(q, self.stop_lo, self.stop_hi)
                v = np.where((lo & (v < 0)) | (hi & (v > 0)), 0.0, v)
            if frozen:
                q[p.frozen_joint] = self.frozen_at
                v[p.frozen_joint] = 0.0
            qd = v
        with self._lock:
            self.q, self.qd = q, qd

    # -- frames out ---------------------------------------------------------------

    def _send(self, msg: can.Message, now: float) -> None:
        if self._fault_active(now):
            if self.params.fault == "silent":
                return
            if self.params.fault == "latency":
                self._seq += 1
                heapq.heappush(self._delayed, (now + self.params.latency_ms * 1e-3, self._seq, msg))
                return
        self.transport.send(msg)

    def _release(self, now: float) -> None:
        while self._delayed and self._delayed[0][0] <= now:
            _, _, msg = heapq.heappop(self._delayed)
            self.transport.send(msg)

    def _positions(self, finger: int) -> can.Message:
        q = self.q[4 * finger : 4 * finger + 4]
        if self.params.noise_counts > 0:
            q = q + self._rng.normal(0.0, self.params.noise_counts * protocol.RAD_PER_COUNT, 4)
        return protocol.encode_positions(finger, q.tolist())

    def _broadcast(self, now: float) -> None:
        for f in range(4):
            self._send(self._positions(f), now)
        self.broadcasts += 1
        if self.params.fault == "garbage" and self._fault_active(now):
            for _ in range(self.params.garbage_per_cycle):
                self.transport.send(self._garbage())
                self.garbage_sent += 1

    def _garbage(self) -> can.Message:
        """Frames a PC must not choke on: each kind of ``garbage_kinds`` in turn (see :data:`GARBAGE_KINDS`)."""
        kinds = self.params.garbage_kinds
        kind = kinds[self.garbage_sent % len(kinds)]
        r = bytes(self._rng.integers(0, 256, 8, dtype=np.uint8).tolist())
        if kind == 0:  # unknown command id
            return can.Message(arbitration_id=0x7F0, data=r, is_extended_id=False)
        if kind == 1:  # position id, short payload
            return can.Message(arbitration_id=0x084, data=r[:5], is_extended_id=False)
        if kind == 2:  # extended id
            return can.Message(arbitration_id=0x1ABCDE, data=r, is_extended_id=True)
        if kind == 3:  # another device id on a position id
            return can.Message(arbitration_id=0x081, data=r, is_extended_id=False)
        if kind == 4:  # an error frame
            return can.Message(arbitration_id=0x0, is_error_frame=True, is_extended_id=False)
        if kind == 5:  # serial reply with non-ASCII bytes
            return can.Message(arbitration_id=0x220, data=b"\xff" * 8, is_extended_id=False)
        return protocol.encode_set_periods(7, 7, 7)  # a PC -> hand command: understood, but not for the PC

    # -- frames in ------------------------------------------------------------------

    def _handle(self, frame: protocol.Frame, now: float) -> None:
        """Commands that act on the joints wait for the next integration; requests are answered now."""
        if self.params.record:
            self.received.append(_Received(now, frame))
        if isinstance(frame, (protocol.TorqueCommand, protocol.SystemOn, protocol.SystemOff)):
            self._events.append((now, frame))
            if isinstance(frame, protocol.TorqueCommand):
                self.torque_frames += 1
        elif isinstance(frame, protocol.SetPeriods):
            self.period_s = frame.position_ms * 1e-3
            self._next_broadcast = now + self.period_s
        elif isinstance(frame, protocol.PositionRequest):
            self._integrate(now)
            self._send(self._positions(frame.finger), now)
        elif isinstance(frame, protocol.HandInfoRequest):
            p = self.params
            self._integrate(now)
            info = protocol.HandInfo(p.hardware_version, p.firmware_version, p.hand_type, p.temperature_c, int(self.servo_on))
            self._send(protocol.encode_hand_info(info), now)
        elif isinstance(frame, protocol.SerialRequest):
            self._send(protocol.encode_serial(self.params.serial), now)

    def _apply(self, frame: protocol.Frame, now: float) -> None:
        if isinstance(frame, protocol.TorqueCommand):
            self.duty[4 * frame.finger : 4 * frame.finger + 4] = frame.duty
        elif isinstance(frame, protocol.SystemOn):
            self.resting = False
            if not self.servo_on:
                self.servo_on_since = now
                self.servo_on_wall = time.time() - (time.perf_counter() - now)
            self.servo_on = True
        elif isinstance(frame, protocol.SystemOff):
            self.servo_on = False
            self.duty[:] = 0.0


def params_from_config(cfg: Mapping[str, Any], pose_deg: Sequence[float] = DEFAULT_POSE_DEG) -> SimParams:
    """SimParams from the deploy config's ``sim`` section (defaults: the dataclass's), at ``pose_deg``.

    ``sim.gravity`` falls back to ``control.gravity``; ``record`` is off (a long run would grow it).
    """
    s = dict(cfg.get("sim", {}) or {})
    c = cfg.get("control", {}) or {}
    known = {f.name for f in dataclasses.fields(SimParams)}
    kwargs = {k: v for k, v in s.items() if k in known and v is not None}
    if "gravity" not in kwargs and c.get("gravity") is not None:
        kwargs["gravity"] = c["gravity"]
    for key in ("gravity", "garbage_kinds"):
        if key in kwargs:
            kwargs[key] = tuple(kwargs[key])
    kwargs.update(initial_pose_deg=tuple(float(v) for v in pose_deg), record=False)
    return SimParams(**kwargs)


def make_node(bus: can.BusABC, config: Mapping[str, Any], start_pose_deg: Sequence[float]) -> SimHand:
    """The hand-node factory of :mod:`deploy.hand_node`: the simulated hand of a deploy config."""
    return SimHand(bus, load_hand_model(config.get("urdf")), params_from_config(config, start_pose_deg))


def main(argv: Sequence[str] | None = None) -> int:
    """Run the simulated hand as its own process (e.g. on ``udp_multicast``) until Ctrl-C (SIGINT), also
    when started from a background job, which a shell starts with SIGINT ignored."""
    ap = argparse.ArgumentParser(prog=f"python -m {__spec__.name}", description=__doc__.splitlines()[0])
    ap.add_argument("--interface", default="udp_multicast")
    ap.add_argument("--channel", default="239.74.163.2")
    ap.add_argument("--urdf", default=None)
    ap.add_argument("--fault", default=None, choices=FAULTS)
    ap.add_argument("--fault-after-s", type=float, default=1.0)
    ap.add_argument("--port", type=int, default=None, help="udp_multicast port (python-can default 43113)")
    args = ap.parse_args(argv)
    signal.signal(signal.SIGINT, signal.default_int_handler)  # Python leaves an inherited SIG_IGN as it is
    logging.basicConfig(level=logging.INFO)
    opts = {} if args.port is None else {"port": args.port}
    bus = open_bus(BusConfig(interface=args.interface, channel=args.channel, options=opts))
    hand = SimHand(bus, load_hand_model(args.urdf), SimParams(fault=args.fault, fault_after_s=args.fault_after_s, record=False))
    print(f"sim hand ready on {args.interface} {args.channel}", flush=True)
    try:
        hand.serve(threading.Event())
    except KeyboardInterrupt:
        pass
    finally:
        hand.transport.close()
    return 0


if __name__ == "__main__":  # pragma: no cover
    raise SystemExit(main())
