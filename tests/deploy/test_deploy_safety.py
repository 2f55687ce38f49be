"""Safety pieces alone: clamps, step bound, torque clips, watchdog, planner and tracking checks, safe stop."""

from __future__ import annotations

import can
import numpy as np
import pytest

from deploy import protocol
from deploy.safety import (
    STOP_REASONS,
    BusFault,
    DeployError,
    LimitViolation,
    OperatorStop,
    PlannerFault,
    PlannerGuard,
    TargetShaper,
    TorqueClip,
    TrackingFault,
    TrackingMonitor,
    Watchdog,
    WatchdogTimeout,
    check_measured_limits,
    safe_stop,
)
from deploy.transport import Transport
from deploy_testing import FailingSendBus, private_channel

LO = np.full(16, -0.5)
HI = np.full(16, 1.0)


def test_exception_tree_reasons():
    assert {e.stop_reason for e in (WatchdogTimeout, LimitViolation, PlannerFault, TrackingFault, BusFault, OperatorStop)} == set(
        STOP_REASONS
    ) - {"completed"}
    assert all(issubclass(e, DeployError) for e in (WatchdogTimeout, BusFault, OperatorStop))


def test_target_clamp_and_step_bound():
    s = TargetShaper(LO, HI, margin=0.01, max_step=0.02, limit_tolerance=0.05)
    goal = np.linspace(-1, 2, 16)
    np.testing.assert_allclose(s.clamp(goal), np.clip(goal, -0.49, 0.99))
    cmd = np.zeros(16)
    nxt = s.step(cmd, goal)
    assert np.abs(nxt - cmd).max() == pytest.approx(0.02)
    for _ in range(200):
        cmd = s.step(cmd, goal)
    np.testing.assert_allclose(cmd, s.clamp(goal))


def test_target_outside_tolerance_is_a_limit_stop():
    s = TargetShaper(LO, HI, margin=0.01, max_step=0.02, limit_tolerance=0.05)
    t = np.zeros(16)
    t[3] = 1.04
    s.check_target(t, range(16))  # within tolerance: clamped later, no stop
    t[3] = 1.06
    with pytest.raises(LimitViolation, match=r"joint 3 within \[-0.5000, 1.0000\] rad \(tolerance 0.05 rad\), got 1.0600"):
        s.check_target(t, range(16))
    s.check_target(t, [0, 1, 2])  # joint 3 not driven by the planner


def test_measured_limits():
    q = np.zeros(16)
    q[7] = -0.7
    with pytest.raises(LimitViolation, match="measured joint 7"):
        check_measured_limits(q, LO, HI, margin=0.1)
    check_measured_limits(q, LO, HI, margin=0.25)


def test_torque_clip_per_joint():
    clip = TorqueClip(hardware_major=4)
    np.testing.assert_allclose(clip(np.full(16, 5.0)), np.asarray(protocol.PWM_LIMIT_PER_JOINT) / 1200)
    half = TorqueClip(hardware_major=4, scale=0.5)
    assert half(np.full(16, -5.0))[12] == pytest.approx(-0.5 * 525 / 1200)
    with pytest.raises(PlannerFault, match="finite joint torques"):
        clip(np.full(16, np.nan))


def test_watchdog_deadline_and_message():
    w = Watchdog(period_s=0.003, cycles=4)
    w.feed(10.0)
    assert w.deadline() == pytest.approx(10.012)
    err = w.trip(10.0153, [0, 2])
    assert isinstance(err, WatchdogTimeout)
    assert "every 3.0 ms (watchdog 4 cycles = 12.0 ms), got none for 15.3 ms" in str(err) and "[0, 2]" in str(err)


def test_planner_guard():
    g = PlannerGuard(np.zeros((3, 3)), np.full((3, 3), 0.1), margin=0.005)
    g.check_input(np.full((3, 3), 0.104))
    bad = np.full((3, 3), 0.05)
    bad[1, 2] = 0.2
    with pytest.raises(PlannerFault, match=r"f2.z within the training range \[0.0000, 0.1000\] m .* got 0.2000"):
        g.check_input(bad)
    with pytest.raises(PlannerFault, match="finite planner inputs"):
        g.check_input(np.full((3, 3), np.nan))
    with pytest.raises(PlannerFault, match="finite planner outputs"):
        g.check_output(np.zeros((3, 3)), np.full((3, 4), np.inf))
    with pytest.raises(PlannerFault, match=r"shapes \(3, 3\) and \(3, 4\)"):
        g.check_output(np.zeros((3, 3)), np.zeros((3, 3)))


def test_tracking_monitor_growing_and_hard_bound():
    m = TrackingMonitor(max_error=0.2, growing_steps=3, min_error=0.03)
    for e in (0.01, 0.02, 0.04, 0.035, 0.05, 0.06):  # a dip resets the count
        m.step(e, joint=1)
    with pytest.raises(TrackingFault, match="growing for 3 planner steps to 0.0700 rad at joint 1"):
        m.step(0.07, joint=1)
    m2 = TrackingMonitor(max_error=0.2, growing_steps=3, min_error=0.03)
    for e in (0.01, 0.015, 0.02, 0.025, 0.028):  # growing but small: fine
        m2.step(e, joint=2)
    m2.cycle(0.19, joint=5)
    with pytest.raises(TrackingFault, match="below 0.2000 rad, got 0.2100 rad at joint 5"):
        m2.cycle(0.21, joint=5)
    assert m2.max_seen == pytest.approx(0.21)


def _safe_stop_with_failures(fail_at):
    ch = private_channel("ss")
    monitor = can.Bus(interface="virtual", channel=ch)
    t = Transport(FailingSendBus(ch, fail_at=fail_at, error="arbitration lost"))
    try:
        errors = safe_stop(t)
        got = []
        while (m := monitor.recv(0.0)) is not None:
            got.append(protocol.decode(m))
    finally:
        monitor.shutdown()
    assert t.closed and t.bus._is_shutdown
    return errors, got


ZERO = [protocol.TorqueCommand(f, (0, 0, 0, 0)) for f in range(4)]


def test_safe_stop_order():
    errors, got = _safe_stop_with_failures(set())
    assert errors == [] and got == [protocol.SetPeriods(0, 0, 0)] + ZERO + [protocol.SystemOff()]


def test_safe_stop_retries_a_failed_frame():
    errors, got = _safe_stop_with_failures({2})  # first try of finger 0's zero torque fails
    assert len(errors) == 1 and "0x180 (try 1)" in errors[0]
    assert got == [protocol.SetPeriods(0, 0, 0)] + ZERO + [protocol.SystemOff()]


def test_safe_stop_goes_on_after_a_lost_frame():
    errors, got = _safe_stop_with_failures({2, 3})  # both tries fail: the rest still goes out
    assert len(errors) == 2
    assert got == [protocol.SetPeriods(0, 0, 0)] + ZERO[1:] + [protocol.SystemOff()]
