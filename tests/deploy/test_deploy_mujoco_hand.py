"""The MuJoCo hand node (bus=mujoco): V4 node behaviour of the simulated hand, physics, and a full deploy run."""

from __future__ import annotations

import json

import can
import numpy as np
import pytest

from deploy import protocol
from deploy.grasp_force import squeeze_offset
from deploy.kinematics import HandModel
from deploy.mujoco_hand import MujocoHand, MujocoParams, object_motion, start_grasp
from deploy.outputs import SUMMARY_KEYS
from deploy_testing import private_channel

KP = np.full(16, 4000.0)


def _mul(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    import mujoco

    out = np.zeros(4)
    mujoco.mju_mulQuat(out, a, b)
    return out
KD = np.array((150.0, 200.0, 150.0, 150.0) * 3 + (300.0, 200.0, 200.0, 150.0))


@pytest.fixture(scope="module")
def box_grasp():
    from anfis_torch.hand import AllegroHand
    from anfis_torch.sim import hand_q16

    grasp, spec = start_grasp("box", axis=0, index=0)
    return grasp, hand_q16(AllegroHand(), grasp.q)


def _hand(model: HandModel, box_grasp, **kw) -> MujocoHand:
    grasp, q16 = box_grasp
    p = MujocoParams(initial_pose_deg=tuple(np.degrees(q16)), object="box", object_centre=grasp.centre.tolist(),
                     object_rot=grasp.rot.tolist(), record=False, **kw)  # fmt: skip
    return MujocoHand(can.Bus(interface="virtual", channel=private_channel("mj")), model, p)


def _drive(hand: MujocoHand, model: HandModel, seconds: float, control) -> None:
    """The deploy loop's control law (joint PD + gravity compensation at 3 ms), synchronously;
    ``control(i, q) -> (goal (16,), squeeze (16,))`` the targets of cycle ``i`` at joints ``q``."""
    g = np.asarray(hand.params.gravity, float)
    lim = np.asarray(protocol.PWM_LIMIT_PER_JOINT) / protocol.TORQUE_COUNTS_V4
    q_prev, t = hand.scene.hand_q(), float(hand._t_phys)
    for i in range(int(round(seconds / 0.003))):
        q = hand.scene.hand_q()
        q_goal, squeeze = control(i, q)
        tau = (KP * (q_goal + squeeze - q) - KD * (q - q_prev) / 0.003) / protocol.TORQUE_COUNTS_V4
        q_prev = q
        hand.duty = np.clip(tau + model.gravity_torques(q, g), -lim, lim) * protocol.TORQUE_COUNTS_V4
        t += 0.003
        hand._advance(t)


def test_world_waits_for_servo_on_then_the_deploy_squeeze_holds_the_object(model, box_grasp):
    """Before servo on nothing moves; with the loop's PD and its 2 mm squeeze toward the fingertip
    centroid the box stays in the hand for 1 s under gravity (fingers up), all three tips on it."""
    grasp, q16 = box_grasp
    hand = _hand(model, box_grasp)
    try:
        hand._advance(0.0)
        hand._advance(0.5)  # servo off: the world waits
        centre0, _ = hand.scene.object_pose()
        assert np.array_equal(centre0, grasp.centre) and np.allclose(hand.scene.hand_q(), q16, rtol=0, atol=1e-12)  # via degrees
        hand.servo_on, hand.servo_on_since = True, 0.5
        squeeze = squeeze_offset(model, q16, model.fingertips(q16), 0.002)
        _drive(hand, model, 1.0, lambda i, q: (q16, squeeze))
        centre, _ = hand.scene.object_pose()
        import mujoco

        from anfis_torch.sim import finger_contacts

        mujoco.mj_forward(hand.scene.model, hand.scene.data)
        assert np.linalg.norm(centre - grasp.centre) < 0.004 and finger_contacts(hand.scene).all()
        assert np.abs(hand.scene.hand_qd()).max() < 0.05  # fingers still
    finally:
        hand.transport.close()


def test_frozen_joint_fault_holds_the_joint(model, box_grasp):
    hand = _hand(model, box_grasp, fault="frozen_joint", fault_after_s=0.0, frozen_joint=1)
    try:
        hand._advance(0.0)
        hand.servo_on, hand.servo_on_since = True, 0.0
        hand.duty[:] = 0.0
        hand.duty[1] = 300.0  # pushes joint 1
        hand.duty[2] = 300.0
        q0 = hand.scene.hand_q()
        hand._advance(0.2)
        q = hand.scene.hand_q()
        assert q[1] == q0[1] and abs(q[2] - q0[2]) > 0.01
    finally:
        hand.transport.close()


def test_object_motion_from_a_trace():
    from deploy.mujoco_hand import ObjectTrace

    t = np.linspace(0, 1, 11)
    ang = np.radians(np.where(t < 0.2, 0.0, (t - 0.2) * 25))  # turns about z after 0.2 s, 20 deg at 1 s
    quat = np.stack([np.cos(ang / 2), 0 * ang, 0 * ang, np.sin(ang / 2)], 1)
    start = np.array([np.cos(0.3), np.sin(0.3), 0, 0])  # any start orientation
    quat = np.stack([_mul(qi, start) for qi in quat])
    centre = np.zeros((11, 3))
    tr = ObjectTrace(t, centre, quat, centre.copy(), np.full(11, 3))
    m = object_motion(tr, axis=2, t_start=0.2, t_end=1.0)
    assert m["rotation_deg"]["final"] == pytest.approx(20.0) and m["rotation_deg"]["peak"] == pytest.approx(20.0)
    assert m["off_axis_deg_max"] == pytest.approx(0.0, abs=1e-5) and m["dropped"] is False
    fell = ObjectTrace(t, centre + np.array([0, 0, -0.05]) * (t[:, None] > 0.5), quat, centre.copy(), np.full(11, 3))
    assert object_motion(fell, 2, 0.2, 1.0)["dropped"] is True
    assert object_motion(None, 2, 0.0, 1.0)["dropped"] is None


def test_bus_mujoco_run_completes_and_ends_with_zero_torque_then_servo_off(model, box_grasp, tmp_path):
    """``python -m deploy.run bus=mujoco``: the loop drives the MuJoCo hand holding the box, completes,
    and the last frames it sends are zero torque on all four fingers, then servo off.

    The hand runs on the wall clock, in its own process: on a loaded machine the loop misses
    cycles, the fingers get late torques and may lose the object, so the timing budgets and the
    tracking and limit stops are widened here (a lost object is reported in the summary, not a
    failure of this test)."""
    from hydra import compose, initialize_config_dir
    from omegaconf import OmegaConf

    from deploy.run import run_deploy
    from deploy.standin_planner import save_standin_planner

    _, q16 = box_grasp
    planner = save_standin_planner(tmp_path / "standin_box.pt", model=model, q0=q16, max_deg=4.0)
    from test_deploy_run import CONFIG_DIR, TOLERANT

    with initialize_config_dir(version_base="1.3", config_dir=str(CONFIG_DIR)):
        cfg = compose(config_name="deploy", overrides=[f"planner={planner}", "bus=mujoco", "sim.object=box", "axis=x",
                                                       "angle=2", "cycles=1", *TOLERANT,
                                                       "safety.tracking_max_error_rad=2.0",
                                                       "safety.measured_limit_margin_rad=0.5"])  # fmt: skip
    c = OmegaConf.to_container(cfg, resolve=False)
    c.pop("hydra", None)
    summary = run_deploy(c, tmp_path / "run", install_sigint=False)
    assert summary["stop_reason"] == "completed", summary
    assert tuple(summary) == SUMMARY_KEYS and summary["planner_steps"] == 8
    assert isinstance(summary["object_dropped"], bool)
    rot = summary["object_rotation_deg"]
    assert set(rot) == {"commanded_peak", "peak", "final"} and rot["commanded_peak"] == 2.0
    assert json.loads((tmp_path / "run" / "summary.json").read_text()) == summary
    info = json.loads((tmp_path / "run" / "run_info.json").read_text())
    assert info["object"]["object"] == "box" and info["bus"]["preset"] == "mujoco"
    assert info["hand_node"]["factory"] == "deploy.mujoco_hand:make_node" and info["hand_node"]["returncode"] == 0
    sent = [m for m in can.ASCReader(str(tmp_path / "run" / "can.asc")) if not m.is_rx]
    last = [protocol.decode(m) for m in sent[-5:]]
    assert last == [protocol.TorqueCommand(f, (0, 0, 0, 0)) for f in range(4)] + [protocol.SystemOff()]


def test_a_grasp_opened_3_mm_drops_the_sphere_unless_the_loop_grip_follows(model):
    """The targets open the grasp by 3 mm (every fingertip out from the centroid, over 0.9 s, then
    held 0.6 s) with the loop's 2 mm squeeze: fixed, the springs relax and the sphere falls out of
    the hand; with :class:`GripControl` (encoders only) each finger's squeeze deepens to about
    5 mm (4.6-5.4) and the sphere stays within 2 mm of where it was held (measured: fell / 0.7 mm)."""
    from anfis_torch.grip import GripSettings
    from anfis_torch.hand import AllegroHand
    from anfis_torch.sim import hand_q16
    from deploy.grasp_force import GripControl

    grasp, _ = start_grasp("sphere", axis=0, index=0)
    q16 = hand_q16(AllegroHand(), grasp.q)
    tips = model.fingertips(q16)
    out = (tips - tips.mean(0)) / np.linalg.norm(tips - tips.mean(0), axis=1, keepdims=True)
    moved, depth = {}, {}
    for on in (False, True):
        p = MujocoParams(initial_pose_deg=tuple(np.degrees(q16)), object="sphere", object_centre=grasp.centre.tolist(),
                         object_rot=grasp.rot.tolist(), record=False)  # fmt: skip
        hand = MujocoHand(can.Bus(interface="virtual", channel=private_channel("mj")), model, p)
        try:
            hand._advance(0.0)
            hand.servo_on, hand.servo_on_since = True, 0.0
            grip = GripControl(model, 0.002, GripSettings(enabled=on), 0.003)
            centre0, _ = hand.scene.object_pose()
            at = {}

            def control(i: int, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
                if i % 10 == 0:  # a planner step: new targets, 3 mm open at 60 % of the run
                    goal_tips = tips + out * 3e-3 * min(1.0, i / 300)
                    at["goal"], _ = model.solve_fingertips(q16, goal_tips)
                    grip.step(at["goal"], goal_tips, None)
                return at["goal"], grip.cycle(q, at["goal"])

            _drive(hand, model, 1.5, control)
            moved[on] = float(np.linalg.norm(hand.scene.object_pose()[0] - centre0))
            depth[on] = grip.depth.copy()
        finally:
            hand.transport.close()
    assert moved[False] > 0.02  # fell out of the hand
    assert moved[True] < 0.002
    np.testing.assert_array_equal(depth[False], 0.002)
    assert (depth[True] > 0.004).all() and (depth[True] <= 0.006).all()
