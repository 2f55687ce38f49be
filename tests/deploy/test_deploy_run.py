"""The Hydra entry point: config mapping, run directory, Ctrl-C, and a hand in another process."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from dataclasses import fields
from pathlib import Path

import can
import pytest

from deploy import protocol
from deploy.kinematics import HandModel
from deploy.loop import LoopConfig
from deploy.outputs import SUMMARY_KEYS
from deploy.run import bus_config, loop_config, sim_start_pose
from deploy.sim_hand import DEFAULT_POSE_DEG, SimParams, params_from_config

REPO = Path(__file__).resolve().parents[2]
CONFIG_DIR = REPO / "configs" / "deploy"


def _compose(overrides=()):
    from hydra import compose, initialize_config_dir
    from omegaconf import OmegaConf

    with initialize_config_dir(version_base="1.3", config_dir=str(CONFIG_DIR)):
        cfg = compose(config_name="deploy", overrides=["planner=x.pt", *overrides])
    return OmegaConf.to_container(cfg, resolve=False)


def test_yaml_defaults_equal_code_defaults():
    """The config file and the dataclasses say the same: driver gains, bounds, sim model."""
    c = _compose()
    real = loop_config(_compose(["bus=socketcan"]))  # a real bus: the strict stall budgets
    got, ref = loop_config(c), LoopConfig(axis=0, angle_deg=30.0, cycles=5)
    for f in fields(LoopConfig):
        assert getattr(real, f.name) == getattr(ref, f.name), f"expected {f.name} = {getattr(ref, f.name)}, got {getattr(real, f.name)}"
    # the simulated hand beside the loop: stall budgets for a machine that stops now and then
    assert (got.silent_ms, got.max_gap_ms, got.overrun_ms) == (250.0, 150.0, 150.0)
    assert loop_config(_compose(["safety.max_gap_ms=40"])).max_gap_ms == 40.0
    got_s, ref_s = params_from_config(c), SimParams(record=False)
    for f in fields(SimParams):
        assert getattr(got_s, f.name) == getattr(ref_s, f.name), f"sim.{f.name}"


def test_command_line_choices():
    c = _compose(["axis=z", "sense=-1", "angle=12", "cycles=2", "sim.fault=silent", "sim.fault_after_s=0.5"])
    lc = loop_config(c)
    assert (lc.axis, lc.sense, lc.angle_deg, lc.cycles, lc.total_steps) == (2, -1, 12.0, 2, 96)
    assert params_from_config(c).fault == "silent" and params_from_config(c).fault_after_s == 0.5
    assert loop_config(_compose(["control.rt_priority=null"])).rt_priority is None
    assert loop_config(_compose(["control.grip.enabled=false"])).grip.enabled is False
    assert loop_config(_compose(["control.grip.max_m=0.004"])).grip.max_m == 0.004
    with pytest.raises(ValueError, match="control.grip keys"):
        loop_config(_compose(["+control.grip.depth=1"]))
    with pytest.raises(ValueError, match="max_gap_ms < silent_ms"):
        loop_config(_compose(["safety.silent_ms=20"]))
    with pytest.raises(ValueError, match=r"expected an axis X, Y, Z \(or 0, 1, 2\), got 'w'"):
        loop_config(_compose(["axis=w"]))


def test_bus_presets():
    sc = bus_config(_compose(["bus=socketcan", "channel=can1"]))
    assert (sc.interface, sc.channel, sc.bitrate) == ("socketcan", "can1", 1_000_000)
    pc = bus_config(_compose(["bus=pcan"]))
    assert (pc.interface, pc.channel) == ("pcan", "PCAN_USBBUS1")
    sim, again = bus_config(_compose()), bus_config(_compose())
    assert sim.interface == "udp_multicast" and sim.channel.startswith("239.")  # a private group and port per run
    assert (sim.channel, sim.options["port"]) != (again.channel, again.options["port"])
    with pytest.raises(ValueError, match="expected bus one of"):
        bus_config(_compose(["bus=kvaser"]))


def test_sim_start_at_planner_centre(model: HandModel, standin):
    import numpy as np

    c = _compose(["sim.start=planner_centre"])
    pose = np.radians(sim_start_pose(c, model, standin))
    centre = (standin.input_lower + standin.input_upper) / 2
    tips = model.fingertips(pose)
    # on the planner's own path (the stand-in snaps the centre to its path), inside its box
    assert np.all(tips > standin.input_lower) and np.all(tips < standin.input_upper)
    assert np.linalg.norm(tips - centre, axis=1).max() < 0.01
    # the pose is the planner's: its next step moves the joints by one step only
    _, joints = standin(model.fingertips(pose), 0, 1)
    assert np.abs(joints - np.stack([pose[4 * f : 4 * f + 4] for f in (0, 3, 1)])).max() < 0.02
    assert sim_start_pose(_compose(["sim.start=default"]), model, standin) == DEFAULT_POSE_DEG
    assert sim_start_pose(_compose(), model, standin) == sim_start_pose(c, model, standin)  # the default


# timing budgets a loaded CI machine does not trip, as in deploy_testing.quick_config
TOLERANT = ("safety.silent_ms=500", "safety.max_gap_ms=300", "safety.overrun_ms=300", "safety.max_latency_ms=80",
            "safety.latency_probe_s=0.1")


def _cli(args, **kw):
    env = dict(os.environ, PYTHONPATH=str(REPO) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    return subprocess.Popen([sys.executable, "-m", "deploy.run", *args], cwd=REPO, env=env, text=True,
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, **kw)


def test_cli_run_directory(standin_path, tmp_path):
    run_dir = tmp_path / "deep" / "run"
    # the files (about 13 kB each) flush every 50 ms and rotate at 2 kB, one older part kept
    p = _cli([f"planner={standin_path}", "axis=x", "angle=1", "cycles=1", "bus=sim", f"hydra.run.dir={run_dir}",
              "record.flush_s=0.05", "record.max_file_mb=0.002", "record.keep_files=1", *TOLERANT])
    out, _ = p.communicate(timeout=120)
    assert p.returncode == 0, out
    summary = json.loads((run_dir / "summary.json").read_text())
    assert tuple(summary) == SUMMARY_KEYS and summary["stop_reason"] == "completed" and summary["planner_steps"] == 4
    for name in ("run_info.json", "joints.csv", "can.asc", "joints_f1_index.png", ".hydra/config.yaml", "sim_hand.log"):
        assert (run_dir / name).is_file(), name
    # the last line: stop reason, rotation reached against commanded, missed cycles (once, not twice)
    final = [ln for ln in out.splitlines() if "stop reason" in ln]
    assert len(final) == 1, out
    rot = summary["rotation_deg"]
    for part in ("stop reason completed", f"rotation reached {rot['reached_peak']:+.2f} deg of +1.0 commanded about x",
                 f"missed {summary['missed_cycles']} of {summary['cycles']} cycles", "loop p99", "sim_hand: "):
        assert part in final[0], (part, final[0])
    info = json.loads((run_dir / "run_info.json").read_text())
    assert info["hand_node"]["factory"] == "deploy.sim_hand:make_node" and info["hand_node"]["returncode"] == 0
    assert info["hand_node"]["pid"] != os.getpid() and info["bus"]["interface"] == "udp_multicast"
    assert info["realtime"].startswith("loop: ")  # SCHED_FIFO, or why not
    for name in ("can.asc", "joints.csv"):
        parts = info["files"]["parts"][name]
        older = run_dir / name.replace(".", ".1.")
        assert parts["older_parts"] == 1 and older.is_file(), (name, parts)  # rotated at least once, one kept
        assert not older.with_name(name.replace(".", ".2.")).exists()
        assert older.stat().st_size >= 2000 and older.read_text().startswith("date " if name == "can.asc" else "time_s,")


def test_cli_ctrl_c_stops_safely(standin_path, tmp_path):
    run_dir = tmp_path / "run"
    p = _cli([f"planner={standin_path}", "angle=10", "cycles=50", f"hydra.run.dir={run_dir}", *TOLERANT])
    lines = []
    for line in p.stdout:  # wait until the loop runs
        lines.append(line)
        if "K = 1200" in line:
            break
    time.sleep(1.0)
    p.send_signal(signal.SIGINT)
    out, _ = p.communicate(timeout=60)
    assert p.returncode == 0, "".join(lines) + out
    summary = json.loads((run_dir / "summary.json").read_text())
    assert summary["stop_reason"] == "operator" and summary["cycles"] > 100
    sent = [m for m in can.ASCReader(str(run_dir / "can.asc")) if not m.is_rx]
    last = [protocol.decode(m) for m in sent[-5:]]
    assert last == [protocol.TorqueCommand(f, (0, 0, 0, 0)) for f in range(4)] + [protocol.SystemOff()]


def test_hand_in_another_process_over_udp_multicast(standin, model, tmp_path):
    """The simulated hand as its own process (python -m deploy.sim_hand), the loop here."""
    pytest.importorskip("msgpack")
    from deploy.hand_node import private_udp_bus
    from deploy.loop import DeployLoop
    from deploy.transport import Transport

    bus = private_udp_bus()  # a group and port of its own: other runs on this host do not hear it
    group, port = bus.channel, bus.options["port"]
    env = dict(os.environ, PYTHONPATH=str(REPO) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    hand = subprocess.Popen([sys.executable, "-m", "deploy.sim_hand", "--interface", "udp_multicast", "--channel", group,
                             "--port", str(port)], cwd=REPO, env=env, text=True, stdout=subprocess.PIPE, stderr=subprocess.STDOUT)
    try:
        assert "ready" in hand.stdout.readline()
        t = Transport.from_config(bus)
        from deploy_testing import quick_config

        res = DeployLoop(t, standin, model, quick_config()).run()
    finally:
        hand.send_signal(signal.SIGINT)
        try:
            hand.wait(timeout=10)
        except subprocess.TimeoutExpired:  # no process left behind, and what it said
            hand.kill()
            out, _ = hand.communicate(timeout=10)
            pytest.fail(f"the simulated hand did not stop on SIGINT within 10 s: {out[-2000:]}")
    assert res.stop_reason == "completed", res.message
    assert res.planner_steps == 6 and res.hand_info is not None and res.serial.full == "SAH040SIM00001"


def test_deploy_imports_no_training_code():
    """deploy uses the hand model, the geometry and the file writer of anfis_torch, and nothing else of it."""
    code = (
        "import sys, deploy.run, deploy.loop, deploy.sim_hand, deploy.standin_planner, deploy.hand_node\n"
        "allowed = ('anfis_torch', 'anfis_torch.hand', 'anfis_torch.geometry', 'anfis_torch.io')\n"
        "bad = sorted(m for m in sys.modules if m.split('.')[0] in ('lightning', 'pytorch_lightning', 'tensorboard', 'hydra')"
        " or (m.startswith('anfis_torch') and not any(m == a or m.startswith(a + '.') for a in allowed)))\n"
        "assert not bad, bad\n"
    )
    env = dict(os.environ, PYTHONPATH=str(REPO) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    p = subprocess.run([sys.executable, "-c", code], cwd=REPO, env=env, capture_output=True, text=True, timeout=120)
    assert p.returncode == 0, p.stderr
