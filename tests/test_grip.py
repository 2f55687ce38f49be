"""The grip regulator's law and its squeeze step (anfis_torch/grip.py)."""

from __future__ import annotations

import numpy as np
import pytest

from anfis_torch.grip import GripRegulator, GripSettings, squeeze_direction
from anfis_torch.sim import PhysicsSettings


def test_depth_follows_the_surface_from_where_the_grasp_settled_between_the_squeeze_and_the_bound():
    s = GripSettings(enabled=True, max_m=0.006, gain=0.5)
    reg = GripRegulator(3, 0.002, s)
    inward = np.eye(3)
    planned = np.zeros((3, 3))
    # the settled grasp: two fingers 1 mm short of their plan, the third 0.8 mm past it (a force
    # balance, not a drift): nothing changes
    settled = np.array([[-0.001, 0.0, 0.0], [0.0, -0.001, 0.0], [0.0, 0.0, 0.0008]])
    np.testing.assert_array_equal(reg.update(settled, planned, inward), 0.002)
    np.testing.assert_array_equal(reg.reference, [-0.001, -0.001, 0.0008])
    # then finger 0 goes 2 mm further (the surface moved away): wants 4 mm; finger 1 is pushed
    # 1 mm back (the plan presses in): held at the 2 mm squeeze; finger 2 lost the object (9 mm
    # further): wants 11 mm, bounded at 6 mm
    moved = settled + np.array([[0.002, 0, 0], [0, -0.001, 0], [0, 0, 0.009]])
    np.testing.assert_allclose(reg.update(moved, planned, inward), [0.003, 0.002, 0.004], atol=1e-15)
    for _ in range(40):
        reg.update(moved, planned, inward)
    np.testing.assert_allclose(reg.depth, [0.004, 0.002, 0.006], atol=1e-9)
    # motion across the normal is not squeeze
    across = GripRegulator(3, 0.002, s)
    across.update(np.zeros((3, 3)), planned, inward)
    np.testing.assert_allclose(across.update(np.array([[0, 0.004, 0], [0.004, 0, 0], [0, 0.004, 0]]), planned, inward),
                               0.002, atol=1e-15)
    with pytest.raises(ValueError, match="expected measured"):
        reg.update(np.zeros((2, 3)), planned, inward)


def test_squeeze_direction_is_the_damped_least_squares_step():
    rng = np.random.default_rng(0)
    jac = rng.normal(size=(5, 3, 3, 4)) * 0.03  # (T, F, 3, J)
    u = rng.normal(size=(5, 3, 3))
    u /= np.linalg.norm(u, axis=-1, keepdims=True)
    got = squeeze_direction(jac, u, damping=0.0)
    for t in range(5):
        for f in range(3):
            want = np.linalg.pinv(jac[t, f]) @ u[t, f]  # minimum-norm solution of J dq = u
            np.testing.assert_allclose(got[t, f], want, rtol=1e-9, atol=1e-9)
    # damping shortens the step
    assert (np.linalg.norm(squeeze_direction(jac, u), axis=-1) < np.linalg.norm(got, axis=-1)).all()
    with pytest.raises(ValueError, match="expected jac"):
        squeeze_direction(jac, u[..., :2])


def test_grip_settings_check_and_come_from_the_physics_config():
    with pytest.raises(ValueError, match="gain"):
        GripSettings(gain=0.0)
    with pytest.raises(ValueError, match="max_m"):
        GripSettings(max_m=0.05)
    s = PhysicsSettings.from_mapping({"grip": {"enabled": False, "max_m": 0.005}})
    assert s.grip == GripSettings(enabled=False, max_m=0.005)
    assert PhysicsSettings().grip.enabled  # the default
    with pytest.raises(ValueError, match="unknown"):
        PhysicsSettings.from_mapping({"grip": {"depth": 1}})
