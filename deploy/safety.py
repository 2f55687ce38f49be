"""Safety for the deploy loop: limits, watchdog, planner checks, safe stop.

What is enforced, and where:

* joint targets clamped inside the URDF limits (minus a margin), and a bound on
  how far a commanded target may move in one 3 ms cycle (:class:`TargetShaper`);
* a planner target further outside the limits than a tolerance, or a measured
  joint beyond the limits plus a margin, stops the run (:class:`LimitViolation`);
* per-joint torque clips (:class:`TorqueClip`); the protocol clips the duty
  again to the driver's per-joint PWM limits where frames are encoded;
* a watchdog: no complete set of four position frames for a few cycles
  (:class:`Watchdog`);
* planner checks: NaN/inf outputs, inputs outside the planner's training
  ranges, a tracking error that keeps growing (:class:`PlannerGuard`,
  :class:`TrackingMonitor`);
* every exit, normal or not, ends with zero torque on all four fingers, then
  servo off, then the bus closed (:func:`safe_stop`).

The exception tree: every stop is a :class:`DeployError` whose
``stop_reason`` is one of :data:`STOP_REASONS`.

Shapes: ``(16,)`` joint vectors in URDF order; fingertips ``(F, 3)``, F = 3.
"""

from __future__ import annotations

import logging
from typing import TYPE_CHECKING, Iterable, Sequence

import numpy as np

from deploy import protocol

if TYPE_CHECKING:  # pragma: no cover
    from deploy.transport import Transport

__all__ = [
    "STOP_REASONS",
    "DeployError",
    "SafetyStop",
    "WatchdogTimeout",
    "LimitViolation",
    "PlannerFault",
    "TrackingFault",
    "BusFault",
    "HandNotResponding",
    "OperatorStop",
    "TargetShaper",
    "TorqueClip",
    "Watchdog",
    "PlannerGuard",
    "TrackingMonitor",
    "check_measured_limits",
    "safe_stop",
]

log = logging.getLogger(__name__)

#: The ``stop_reason`` values of ``summary.json``.
STOP_REASONS: tuple[str, ...] = ("completed", "watchdog", "limit", "planner", "tracking", "operator", "bus_error")


class DeployError(RuntimeError):
    """Base of the deploy exceptions; ``stop_reason`` names the summary's stop reason."""

    stop_reason: str = "bus_error"


class SafetyStop(DeployError):
    """A safety check stopped the run."""


class WatchdogTimeout(SafetyStop):
    """No complete set of position frames within the watchdog time."""

    stop_reason = "watchdog"


class LimitViolation(SafetyStop):
    """A joint (measured, or a planner target) outside the allowed range."""

    stop_reason = "limit"


class PlannerFault(SafetyStop):
    """The planner gave NaN, was fed an input outside its training range, or is unusable."""

    stop_reason = "planner"


class TrackingFault(SafetyStop):
    """The fingers do not follow the targets (an error that keeps growing or is too large)."""

    stop_reason = "tracking"


class BusFault(DeployError):
    """The CAN bus failed (send or receive error)."""

    stop_reason = "bus_error"


class HandNotResponding(BusFault):
    """The hand did not answer during start-up."""


class OperatorStop(DeployError):
    """The operator stopped the run (Ctrl-C)."""

    stop_reason = "operator"


# --- targets and torques ----------------------------------------------------


class TargetShaper:
    """Clamp joint targets inside the limits and bound their change per cycle.

    lower, upper: (16,) URDF limits (rad); margin: kept inside them (rad);
    max_step: largest change of a commanded target in one cycle (rad).
    """

    def __init__(self, lower: np.ndarray, upper: np.ndarray, margin: float, max_step: float, limit_tolerance: float) -> None:
        lower, upper = np.asarray(lower, float), np.asarray(upper, float)
        if lower.shape != (16,) or upper.shape != (16,):
            raise ValueError(f"expected limits of shape (16,), got {lower.shape} and {upper.shape}")
        if not np.all(upper - lower > 2 * margin):
            raise ValueError(f"expected a margin below half of every joint range, got margin {margin} rad")
        if max_step <= 0:
            raise ValueError(f"expected a positive step bound, got {max_step}")
        self.lower, self.upper = lower, upper
        self.lo, self.hi = lower + margin, upper - margin
        self.max_step = float(max_step)
        self.limit_tolerance = float(limit_tolerance)

    def check_target(self, target: np.ndarray, joints: Iterable[int]) -> None:
        """Raise :class:`LimitViolation` if a planner target is further than the tolerance outside the URDF range."""
        idx = list(joints)
        t = target[idx]
        bad = (t < self.lower[idx] - self.limit_tolerance) | (t > self.upper[idx] + self.limit_tolerance)
        if bad.any():
            k = idx[int(np.flatnonzero(bad)[0])]
            raise LimitViolation(
                f"expected planner target of joint {k} within [{self.lower[k]:.4f}, {self.upper[k]:.4f}] rad "
                f"(tolerance {self.limit_tolerance} rad), got {target[k]:.4f} rad"
            )

    def clamp(self, target: np.ndarray) -> np.ndarray:
        """Target inside [lower + margin, upper - margin].  (16,) -> (16,)"""
        return np.minimum(np.maximum(target, self.lo), self.hi)

    def step(self, commanded: np.ndarray, goal: np.ndarray) -> np.ndarray:
        """Move the commanded target towards the (clamped) goal by at most ``max_step``.  (16,) -> (16,)"""
        d = np.clip(self.clamp(goal) - commanded, -self.max_step, self.max_step)
        return self.clamp(commanded + d)


def check_measured_limits(q: np.ndarray, lower: np.ndarray, upper: np.ndarray, margin: float) -> None:
    """Raise :class:`LimitViolation` if a measured joint is beyond a limit by more than ``margin``.  q: (16,)"""
    bad = (q < lower - margin) | (q > upper + margin)
    if bad.any():
        k = int(np.flatnonzero(bad)[0])
        raise LimitViolation(
            f"expected measured joint {k} within [{lower[k] - margin:.4f}, {upper[k] + margin:.4f}] rad "
            f"(URDF limits ± {margin}), got {q[k]:.4f} rad"
        )


class TorqueClip:
    """Per-joint torque clips (nominal N·m) below the driver's duty limits.

    limits_nm: (16,) = scale x duty limit / K.
    """

    def __init__(self, hardware_major: int, scale: float = 1.0) -> None:
        if not 0.0 < scale <= 1.0:
            raise ValueError(f"expected a torque scale in (0, 1], got {scale}")
        k = protocol.torque_counts_per_nm(hardware_major)
        self.limits_nm = scale * np.asarray(protocol.duty_limits(hardware_major), float) / k

    def __call__(self, tau: np.ndarray) -> np.ndarray:
        if not np.all(np.isfinite(tau)):
            raise PlannerFault(f"expected finite joint torques, got {tau}")
        return np.clip(tau, -self.limits_nm, self.limits_nm)


# --- watchdog and planner checks ---------------------------------------------


class Watchdog:
    """Trips when no complete set of position frames came for ``cycles`` periods."""

    def __init__(self, period_s: float, cycles: int) -> None:
        if cycles < 1:
            raise ValueError(f"expected at least 1 watchdog cycle, got {cycles}")
        self.period_s = float(period_s)
        self.cycles = int(cycles)
        self.timeout_s = self.period_s * self.cycles
        self.last: float | None = None

    def feed(self, now: float) -> None:
        self.last = now

    def deadline(self) -> float:
        assert self.last is not None, "feed the watchdog before asking for its deadline"
        return self.last + self.timeout_s

    def trip(self, now: float, partial: Sequence[int]) -> WatchdogTimeout:
        """The exception to raise at ``now`` (with the fingers seen since the last set)."""
        waited = (now - self.last) * 1e3 if self.last is not None else float("nan")
        return WatchdogTimeout(
            f"expected a complete set of 4 position frames every {self.period_s * 1e3:.1f} ms "
            f"(watchdog {self.cycles} cycles = {self.timeout_s * 1e3:.1f} ms), got none for {waited:.1f} ms "
            f"(fingers seen since the last set: {sorted(partial)})"
        )


class PlannerGuard:
    """Checks around one planner call.

    lower, upper: (F, 3) training input ranges of the planner; margin (m) added
    on both sides.
    """

    def __init__(self, lower: np.ndarray, upper: np.ndarray, margin: float) -> None:
        lower, upper = np.asarray(lower, float), np.asarray(upper, float)
        if lower.shape != (3, 3) or upper.shape != (3, 3):
            raise ValueError(f"expected planner input ranges of shape (3, 3), got {lower.shape} and {upper.shape}")
        self.lower, self.upper, self.margin = lower, upper, float(margin)

    def check_input(self, tips: np.ndarray) -> None:
        """tips: (F, 3) planner input (palm frame, m)."""
        if not np.all(np.isfinite(tips)):
            raise PlannerFault(f"expected finite planner inputs, got {tips.tolist()}")
        lo, hi = self.lower - self.margin, self.upper + self.margin
        bad = (tips < lo) | (tips > hi)
        if bad.any():
            f, a = (int(v) for v in np.argwhere(bad)[0])
            raise PlannerFault(
                f"expected planner input f{f + 1}.{'xyz'[a]} within the training range "
                f"[{self.lower[f, a]:.4f}, {self.upper[f, a]:.4f}] m (margin {self.margin} m), got {tips[f, a]:.4f} m"
            )

    @staticmethod
    def check_output(tips_next: np.ndarray, joints_next: np.ndarray) -> None:
        """tips_next: (F, 3), joints_next: (F, J)."""
        if tips_next.shape != (3, 3) or joints_next.shape != (3, 4):
            raise PlannerFault(
                f"expected planner outputs of shapes (3, 3) and (3, 4), got {tips_next.shape} and {joints_next.shape}"
            )
        if not (np.all(np.isfinite(tips_next)) and np.all(np.isfinite(joints_next))):
            raise PlannerFault(
                f"expected finite planner outputs, got fingertips {tips_next.tolist()} and joints {joints_next.tolist()}"
            )


class TrackingMonitor:
    """Stops a run whose tracking error is too large or keeps growing.

    The error is ``max |commanded - measured|`` over the planner's 12 joints.
    ``max_error``: hard bound at any cycle; ``growing_steps``: stop when the
    error at planner steps increased that many steps in a row while above
    ``min_error`` (a stuck joint that the targets keep leaving behind).
    """

    def __init__(self, max_error: float, growing_steps: int, min_error: float) -> None:
        self.max_error, self.growing_steps, self.min_error = float(max_error), int(growing_steps), float(min_error)
        self._prev: float | None = None
        self._rising = 0
        self.max_seen = 0.0

    def cycle(self, error: float, joint: int) -> None:
        self.max_seen = max(self.max_seen, error)
        if not error <= self.max_error:  # also NaN
            raise TrackingFault(
                f"expected tracking error below {self.max_error:.4f} rad, got {error:.4f} rad at joint {joint}"
            )

    def step(self, error: float, joint: int) -> None:
        """Called when the planner advances, with the error left from the previous target."""
        if self._prev is not None and error > self._prev and error > self.min_error:
            self._rising += 1
        else:
            self._rising = 0
        self._prev = error
        if self._rising >= self.growing_steps:
            raise TrackingFault(
                f"expected the tracking error to settle, got it growing for {self._rising} planner steps "
                f"to {error:.4f} rad at joint {joint} (threshold {self.min_error:.4f} rad)"
            )


# --- safe stop ---------------------------------------------------------------


def safe_stop(transport: "Transport", hardware_major: int = 4, attempts: int = 2) -> list[str]:
    """Stop streaming, zero torque on all four fingers, servo off, then close the bus.

    Each frame is tried up to ``attempts`` times, and the next ones are sent even
    if one failed; the bus is closed in any case.  Returns the errors met (empty
    when every frame went out at the first try).
    """
    errors: list[str] = []
    frames = [protocol.encode_set_periods(0, 0, 0, transport.device_id)]
    frames += [protocol.encode_duty(f, (0, 0, 0, 0), hardware_major, transport.device_id) for f in range(4)]
    frames.append(protocol.encode_system_off(transport.device_id))
    try:
        for msg in frames:
            for attempt in range(1, attempts + 1):
                try:
                    transport.send(msg)
                    break
                except Exception as err:  # keep going: the rest of the stop matters more
                    errors.append(f"{msg.arbitration_id:#05x} (try {attempt}): {err}")
                    log.error("safe stop: could not send frame %#05x (try %d): %s", msg.arbitration_id, attempt, err)
    finally:
        transport.close()
    return errors
