"""The real loop against the simulated hand (a thread) on a virtual bus: a short rotation, stops.

The fault drills through the deploy entry point, with the hand in its own process,
are in ``test_deploy_drills.py``.
"""

from __future__ import annotations

import json
import threading
import time
from pathlib import Path

import can
import numpy as np
import pytest
import torch

from deploy import protocol
from deploy.kinematics import PLANNER_FINGERS, HandModel
from deploy.loop import active_joints
from deploy.outputs import SUMMARY_KEYS, write_run_dir
from deploy.planner_file import LoadedPlanner, load_planner
from deploy.recorder import RunRecorder
from deploy.safety import STOP_REASONS
from deploy.sim_hand import SimParams
from deploy.transport import Transport
from deploy_testing import FailingSendBus, assert_safe_stop_last, private_channel, quick_config, run_against_sim


def test_short_rotation_tracks_and_completes(model: HandModel, standin: LoadedPlanner, tmp_path):
    # the planner waits for the fingers to be within 0.001 rad (no advance after N cycles), so the
    # grasp reaches the peak even on a loaded machine; low friction keeps the PD deadband below that
    # no gravity: the bound below is on tracking; a scheduler stall on a loaded machine lets the
    # fingers sag under gravity for as long as it lasts (gravity compensation: test_gravity_*)
    cfg = quick_config(angle_deg=2.0, reach_tol=0.001, max_cycles_per_step=300, gravity=(0.0, 0.0, 0.0))
    run = run_against_sim(model, standin, cfg, SimParams(friction=0.002, gravity=(0.0, 0.0, 0.0)),
                          recorder=RunRecorder(tmp_path))
    res = run.result
    assert res.stop_reason == "completed", res.message
    assert res.planner_steps == cfg.total_steps == 8
    assert res.cycles >= cfg.settle_cycles + res.planner_steps
    assert res.unknown_frames == 0
    act = active_joints()
    # the fingers followed the commanded joints all along, and ended on the last target
    err = np.abs(res.commanded[:, act] - res.measured[:, act])
    assert err.max() == pytest.approx(res.max_tracking_error)
    assert res.max_tracking_error < 0.05, f"expected tracking within 0.05 rad, got {res.max_tracking_error:.4f}"
    assert res.final_tracking_error <= cfg.reach_tol
    # out by 2 degrees and back: the measured grasp turned and came back
    peak = res.rotation_deg[np.argmax(np.abs(res.rotation_deg))]
    assert 1.4 < peak < 2.6, (
        f"expected a peak rotation near 2 degrees, got {peak:.2f} (missed {res.missed_cycles}, "
        f"superseded {res.superseded_sets}, loop max {res.loop_s.max() * 1e3:.1f} ms, cycles {res.cycles})"
    )  # 1.64 typical: 0.001 rad per joint reads as ~0.3°
    # back at the grasp: fingertips within 0.3 mm of the last target (the PD has no integral
    # term: friction leaves up to reach_tol per joint); rotation back within 0.6 degrees (what
    # 0.3 mm at the tips' 2-3 cm from their centroid allows)
    assert res.final_fingertip_error_m < 3e-4
    assert abs(res.rotation_deg[-1]) < 0.6
    # the commanded target never moved more than the step bound per cycle
    assert np.abs(np.diff(res.commanded, axis=0)).max() <= cfg.max_target_step + 1e-12
    # every torque frame within the driver's per-joint duty limits
    lim = np.asarray(protocol.PWM_LIMIT_PER_JOINT) / 1200
    assert np.all(np.abs(res.torque) <= lim + 1e-12)
    # the ring finger held still
    ring = res.commanded[:, 8:12]
    assert np.ptp(ring, axis=0).max() == 0.0
    assert_safe_stop_last(run)
    # the run directory: streamed files and the end-of-run ones
    paths = write_run_dir(res, tmp_path, cfg)
    summary = json.loads(paths["summary"].read_text())
    assert tuple(summary) == SUMMARY_KEYS and tuple(summary["loop_ms"]) == ("p50", "p99", "max")
    assert summary["stop_reason"] == "completed" and summary["planner_steps"] == 8 and summary["cycles"] == res.cycles
    assert 0.0 < summary["loop_ms"]["p50"] <= summary["loop_ms"]["p99"] <= summary["loop_ms"]["max"]
    assert summary["rotation_deg"]["commanded_peak"] == 2.0
    assert summary["rotation_deg"]["reached_peak"] == pytest.approx(peak, abs=0.3)  # every 10 cycles vs the trace
    rows = np.loadtxt(tmp_path / "joints.csv", delimiter=",", skiprows=1)
    assert rows.shape == (res.cycles, 49)
    np.testing.assert_allclose(rows[:, 1:17], res.measured, atol=1e-6)  # the CSV is the trace (%.7g)
    logged = list(can.ASCReader(str(tmp_path / "can.asc")))
    assert len(logged) == len(run.traffic) and logged[-1].arbitration_id == 0x104
    assert paths["plot"].stat().st_size > 10_000


def test_measured_feedback_without_lookahead(model: HandModel, standin: LoadedPlanner):
    cfg = quick_config(planner_feedback="measured", lookahead=False)
    run = run_against_sim(model, standin, cfg)
    assert run.result.stop_reason == "completed", run.result.message
    assert run.result.planner_steps == cfg.total_steps
    assert_safe_stop_last(run)


def test_foreign_frames_are_counted_and_the_run_completes(model: HandModel, standin: LoadedPlanner):
    """Frames of other devices (unknown ids, extended ids, another device id) and a serial reply
    with odd bytes: counted, never a stop."""
    run = run_against_sim(model, standin, quick_config(), SimParams(fault="garbage", fault_after_s=0.05,
                                                                    garbage_per_cycle=3, garbage_kinds=(0, 2, 3, 5)))
    res = run.result
    assert res.stop_reason == "completed", res.message
    assert run.sim.garbage_sent > 10 and res.bad_frames == 0
    last_read = max(m.timestamp for m in run.traffic if m.is_rx)
    foreign = [m for m in run.bus_frames if _is_foreign(m)]
    assert len(foreign) == run.sim.garbage_sent * 3 // 4 or len(foreign) >= 10
    assert res.unknown_frames == sum(m.timestamp <= last_read for m in foreign) > 10
    assert_safe_stop_last(run)


def _is_foreign(msg: can.Message) -> bool:
    try:
        protocol.decode(msg)
    except protocol.ProtocolError:
        return True
    return False


def test_small_latency_is_tolerated(model: HandModel, standin: LoadedPlanner):
    run = run_against_sim(model, standin, quick_config(), SimParams(fault="latency", fault_after_s=0.05, latency_ms=2.0))
    assert run.result.stop_reason == "completed", run.result.message
    # the probe saw the latency: without it the reply takes 0.35-0.61 ms here, with it 2.18-2.25 ms;
    # the reply's bus stamp, mapped to local time, may come out a few tenths of a ms early (1.84 ms
    # once under the CI's load), so the bound lies between the two
    assert run.result.max_reply_s > 0.0015
    assert_safe_stop_last(run)


class _SlowPlanner(LoadedPlanner):
    """The stand-in, but one call (the n-th) takes ``stall_s``: this process late, the hand on time."""

    def __init__(self, inner: LoadedPlanner, n: int, stall_s: float):
        super().__init__(inner.module, inner.source)
        self.calls, self.n, self.stall_s = 0, n, stall_s
        self.stalled_at: float | None = None

    def plan(self, tips, axis, sense):
        self.calls += 1
        if self.calls == self.n:
            self.stalled_at = time.time()
            time.sleep(self.stall_s)
        return super().plan(tips, axis, sense)


def test_a_stall_of_this_process_is_a_loop_overrun(model: HandModel, standin: LoadedPlanner):
    """The hand's sets keep coming while the loop sleeps in a planner call: loop_overrun, not a silent hand."""
    slow = _SlowPlanner(standin, n=8 * 2 + 4, stall_s=0.6)  # after the warm-up's 8 calls, a few steps in
    run = run_against_sim(model, slow, quick_config(angle_deg=5.0))
    res = run.result
    assert res.stop_reason == "loop_overrun", res.message
    assert "while the hand's position sets came on time" in res.message
    assert slow.stalled_at is not None and res.stopped_wall - slow.stalled_at >= 0.6
    assert_safe_stop_last(run)


def test_a_thread_crash_of_the_simulated_hand_is_named(model: HandModel, standin: LoadedPlanner):
    run = run_against_sim(model, standin, quick_config(angle_deg=5.0), SimParams(fault="crash", fault_after_s=0.1),
                          expect_sim_error=True)
    res = run.result
    assert res.stop_reason == "sim_crashed" and "SimulatedCrash" in res.message, res.message
    assert res.stopped_wall > run.sim.fault_started_wall
    assert_safe_stop_last(run)


def test_a_hand_that_is_not_a_v4_is_refused(model: HandModel, standin: LoadedPlanner):
    """Hardware 3.2: refused at start-up with what it reported; the servo never goes on, no torque is sent."""
    run = run_against_sim(model, standin, quick_config(), SimParams(hardware_version=0x0302, serial="OLD00007"))
    res = run.result
    assert res.stop_reason == "wrong_hand", res.message
    for part in ("hardware major 4", "0x0302", "V3.2", "SAH040OLD00007", "firmware 0x0203", "right hand"):
        assert part in res.message, (part, res.message)
    assert res.cycles == 0 and run.sim.servo_on_since is None and run.sim.torque_frames == 4  # the safe stop's zeros
    assert all(d == 0 for r in run.sim.received if isinstance(r.frame, protocol.TorqueCommand) for d in r.frame.duty)
    for major in (0x05, 0x01):  # newer or older: the same
        res = run_against_sim(model, standin, quick_config(), SimParams(hardware_version=major << 8)).result
        assert res.stop_reason == "wrong_hand" and f"V{major}.0" in res.message


def test_a_serial_number_with_non_ascii_bytes_is_read(model: HandModel, standin: LoadedPlanner, caplog):
    raw = b"AB\xffCD\x0112"
    with caplog.at_level("WARNING", logger="deploy.loop"):
        run = run_against_sim(model, standin, quick_config(), SimParams(serial=raw))
    res = run.result
    assert res.stop_reason == "completed", res.message
    assert res.serial.raw == raw and res.serial.full == "SAH040AB\\xffCD\\x0112"
    assert any("non-ASCII" in r.getMessage() and "41 42 ff 43 44 01 31 32" in r.getMessage() for r in caplog.records)


class _NaNPlanner(torch.nn.Module):
    def __init__(self):
        super().__init__()
        self.register_buffer("input_lower", torch.full((3, 3), -1.0, dtype=torch.float64))
        self.register_buffer("input_upper", torch.full((3, 3), 1.0, dtype=torch.float64))

    def forward(self, x: torch.Tensor, axis: int, sense: int) -> tuple[torch.Tensor, torch.Tensor]:
        return x, torch.full((x.shape[0], 3, 4), float("nan"), dtype=x.dtype)


class _BeyondLimits(torch.nn.Module):
    def __init__(self, upper: torch.Tensor):
        super().__init__()
        self.register_buffer("input_lower", torch.full((3, 3), -1.0, dtype=torch.float64))
        self.register_buffer("input_upper", torch.full((3, 3), 1.0, dtype=torch.float64))
        self.register_buffer("upper", upper)

    def forward(self, x: torch.Tensor, axis: int, sense: int) -> tuple[torch.Tensor, torch.Tensor]:
        return x, (self.upper + 0.2).expand(x.shape[0], 3, 4).to(x.dtype)


def _scripted(module: torch.nn.Module, tmp_path, name: str) -> LoadedPlanner:
    path = tmp_path / name
    torch.jit.save(torch.jit.script(module), str(path))
    return load_planner(path)


def test_nan_planner_stops(model: HandModel, tmp_path):
    run = run_against_sim(model, _scripted(_NaNPlanner(), tmp_path, "nan.pt"), quick_config())
    assert run.result.stop_reason == "planner" and "finite planner outputs" in run.result.message
    assert run.result.planner_steps == 0
    assert_safe_stop_last(run)


def test_input_outside_training_range_stops(model: HandModel, standin_path, tmp_path):
    narrow = torch.jit.load(str(standin_path))
    narrow.input_upper.copy_(narrow.input_lower + 0.001)  # a planner that saw almost nothing
    torch.jit.save(narrow, str(tmp_path / "narrow.pt"))
    run = run_against_sim(model, load_planner(tmp_path / "narrow.pt"), quick_config())
    assert run.result.stop_reason == "planner" and "training range" in run.result.message
    assert run.sim.servo_on_since is None, "expected the servo never switched on for a start pose the planner never saw"
    assert run.result.cycles == 0
    assert_safe_stop_last(run)


def test_target_beyond_limits_stops(model: HandModel, tmp_path):
    upper = torch.tensor(np.stack([model.upper[4 * f : 4 * f + 4] for f in PLANNER_FINGERS]))
    run = run_against_sim(model, _scripted(_BeyondLimits(upper), tmp_path, "lim.pt"), quick_config())
    assert run.result.stop_reason == "limit" and "planner target of joint" in run.result.message
    assert_safe_stop_last(run)


def test_operator_request_stop(model: HandModel, standin: LoadedPlanner):
    def arm(loop):
        threading.Thread(target=lambda: loop.started.wait(5) and threading.Timer(0.1, loop.request_stop).start()).start()

    run = run_against_sim(model, standin, quick_config(angle_deg=8.0), before_run=arm)
    assert run.result.stop_reason == "operator" and run.result.cycles > 0
    assert_safe_stop_last(run)


def test_ctrl_c_in_the_loop(model: HandModel, standin: LoadedPlanner):
    import _thread
    import signal

    def arm(loop):
        threading.Thread(target=lambda: loop.started.wait(5) and threading.Timer(0.1, _thread.interrupt_main).start()).start()

    # interrupt_main does nothing where SIGINT is ignored, as in a test run started from a background job
    previous = signal.signal(signal.SIGINT, signal.default_int_handler)
    try:
        run = run_against_sim(model, standin, quick_config(angle_deg=8.0), before_run=arm)
    finally:
        signal.signal(signal.SIGINT, previous)
    assert run.result.stop_reason == "operator" and run.result.message == "Ctrl-C"
    assert_safe_stop_last(run)


def test_bus_error_stops(model: HandModel, standin: LoadedPlanner):
    ch = private_channel("be")
    run = run_against_sim(model, standin, quick_config(angle_deg=5.0), host_bus=FailingSendBus(ch, fail_at=[200], error="transmit error counter overflow"), channel=ch)
    assert run.result.stop_reason == "bus_error" and "transmit error counter overflow" in run.result.message
    assert_safe_stop_last(run)


def test_no_hand_on_the_bus(model: HandModel, standin: LoadedPlanner):
    from deploy.loop import DeployLoop

    ch = private_channel("none")
    monitor = can.Bus(interface="virtual", channel=ch)
    try:
        loop = DeployLoop(Transport(can.Bus(interface="virtual", channel=ch)), standin, model, quick_config(startup_timeout_s=0.1))
        res = loop.run()
        frames = [protocol.decode(m) for m in iter(lambda: monitor.recv(0.0), None)]
    finally:
        monitor.shutdown()
    assert res.stop_reason == "hand_silent" and "hand information and serial number" in res.message
    assert res.cycles == 0
    assert frames[-5:] == [protocol.TorqueCommand(f, (0, 0, 0, 0)) for f in range(4)] + [protocol.SystemOff()]


def test_stop_reasons_are_the_contract():
    assert STOP_REASONS == ("completed", "operator", "time_limit", "grasp_limit", "hand_silent", "hand_late", "loop_overrun",
                            "sim_crashed", "frozen_joint", "bad_frames", "limit", "planner", "tracking", "wrong_hand",
                            "hand_fault", "bus_error")


GOLDEN = Path(__file__).resolve().parent / "golden"


def _key(m: can.Message) -> tuple:
    return (m.arbitration_id, m.is_rx, m.is_remote_frame, m.dlc, bytes(m.data))


def _distinct(keys: list[tuple]) -> list[tuple]:
    """Drop repeats of a frame (start-up requests are asked again every 0.1 s on a slow bus)."""
    out: list[tuple] = []
    for k in keys:
        if k not in out:
            out.append(k)
    return out


def test_start_up_and_shut_down_match_the_recorded_transcript(model: HandModel, standin: LoadedPlanner):
    """Recorded with the simulated hand (tests/deploy/golden/*.asc): the V4 driver's start-up
    (servo off, RTR hand info, RTR serial, periods 3/0/0 ms, then servo on once the first
    position set passed the checks) and our safe stop."""
    run = run_against_sim(model, standin, quick_config())
    traffic = run.traffic
    servo_on = next(i for i, m in enumerate(traffic) if not m.is_rx and m.arbitration_id == 0x100)
    positions = (0x080, 0x084, 0x088, 0x08C)  # streaming starts before servo on: how many came is timing
    start = [_key(m) for m in traffic[: servo_on + 1] if m.arbitration_id not in positions]
    assert {m.arbitration_id for m in traffic[:servo_on] if m.is_rx} >= set(positions)  # servo on after a full set
    stop_at = max(i for i, m in enumerate(traffic) if not m.is_rx and m.arbitration_id == 0x204)
    stop = [_key(m) for m in traffic[stop_at:] if not m.is_rx]
    assert _distinct(start) == [_key(m) for m in can.ASCReader(str(GOLDEN / "startup.asc"))]
    assert stop == [_key(m) for m in can.ASCReader(str(GOLDEN / "shutdown.asc"))]


def test_gravity_compensation_holds_the_fingers_against_gravity(model: HandModel, standin: LoadedPlanner):
    """Sim and loop both with gravity from the project URDF's inertials: compensation removes
    the steady sag that the PD alone leaves."""
    final = {}
    for comp in (True, False):
        cfg = quick_config(angle_deg=1.0, max_cycles_per_step=40, gravity_compensation=comp)
        res = run_against_sim(model, standin, cfg, SimParams(friction=0.002)).result
        assert res.stop_reason == "completed", res.message
        final[comp] = res.final_tracking_error
    assert final[True] < 0.5 * final[False], final
