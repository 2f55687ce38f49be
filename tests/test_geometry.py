"""Rotations and grasp geometry: Kabsch fit, twist and swing angles, distances and areas."""

from __future__ import annotations

import math

import pytest
import torch

from anfis_torch.geometry import (
    axis_index,
    axis_rotation,
    best_fit_rotation,
    grasp_area,
    rotation_about_axis,
    rpy_matrix,
    swing_angle,
    tip_distances,
    twist_about,
    twist_angle,
)


def _rot(axis: int, deg: float) -> torch.Tensor:
    """Rotation about a palm axis written out by hand (3, 3)."""
    c, s = math.cos(math.radians(deg)), math.sin(math.radians(deg))
    m = torch.eye(3, dtype=torch.float64)
    i, j = [(1, 2), (2, 0), (0, 1)][axis]
    m[i, i], m[i, j], m[j, i], m[j, j] = c, -s, s, c
    return m


def test_axis_rotation_equals_hand_written_matrices():
    for axis in range(3):
        got = axis_rotation(torch.tensor([axis, axis]), torch.tensor([0.3, -1.2], dtype=torch.float64))
        torch.testing.assert_close(got[0], _rot(axis, math.degrees(0.3)))
        torch.testing.assert_close(got[1], _rot(axis, math.degrees(-1.2)))


def test_rpy_is_z_then_y_then_x():
    r, p, y = 0.2, -0.4, 1.1
    expected = _rot(2, math.degrees(y)) @ _rot(1, math.degrees(p)) @ _rot(0, math.degrees(r))
    torch.testing.assert_close(rpy_matrix(torch.tensor([r, p, y], dtype=torch.float64)), expected)


def test_rotation_about_axis_recovers_known_rotation_with_translation():
    g = torch.Generator().manual_seed(0)
    p0 = torch.rand(4, 3, 3, generator=g, dtype=torch.float64)
    angles = torch.tensor([0.0, 5.0, -12.5, 40.0, 179.0], dtype=torch.float64)
    for axis in range(3):
        rot = torch.stack([_rot(axis, float(a)) for a in angles])  # (T, 3, 3)
        centre = p0.mean(1, keepdim=True)
        p = torch.einsum("tij,bfj->btfi", rot, p0 - centre) + centre.unsqueeze(1) + 0.01  # + a translation
        got = rotation_about_axis(p0[:, None], p, axis)  # (4, T)
        torch.testing.assert_close(got, angles.expand(4, -1), atol=1e-9, rtol=0)


def test_best_fit_rotation_is_a_proper_rotation_for_a_reflection():
    p0 = torch.tensor([[0.0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1]], dtype=torch.float64)
    mirrored = p0 * torch.tensor([1.0, 1.0, -1.0], dtype=torch.float64)
    r = best_fit_rotation(p0, mirrored)
    assert torch.linalg.det(r).item() == pytest.approx(1.0)


def test_twist_ignores_a_small_tilt_to_first_order_and_swing_measures_it():
    tilt = _rot(0, 2.0)  # 2 deg about X
    for axis_deg in (10.0, -30.0):
        r = _rot(2, axis_deg) @ tilt  # mostly about Z
        assert math.degrees(twist_angle(r, 2).item()) == pytest.approx(axis_deg, abs=0.02)
        assert math.degrees(swing_angle(r, 2).item()) == pytest.approx(2.0, abs=1e-6)
    assert swing_angle(_rot(2, 50.0), 2).item() == pytest.approx(0.0, abs=1e-7)


def test_twist_about_any_direction_is_the_axis_angle_formula():
    """The quaternion twist about u against the axis-angle form 2 atan(tan(a/2) k.u), random rotations."""
    g = torch.Generator().manual_seed(3)
    k = torch.nn.functional.normalize(torch.randn(20, 3, generator=g, dtype=torch.float64), dim=-1)
    a = torch.rand(20, generator=g, dtype=torch.float64) * 3.0 - 1.5  # rad
    u = torch.nn.functional.normalize(torch.randn(20, 3, generator=g, dtype=torch.float64), dim=-1)
    kx = torch.zeros(20, 3, 3, dtype=torch.float64)
    kx[:, 0, 1], kx[:, 0, 2], kx[:, 1, 2] = -k[:, 2], k[:, 1], -k[:, 0]
    kx = kx - kx.transpose(1, 2)  # skew(k)
    r = torch.eye(3, dtype=torch.float64) + a.sin()[:, None, None] * kx + (1 - a.cos())[:, None, None] * kx @ kx
    want = 2.0 * torch.atan(torch.tan(a / 2) * (k * u).sum(-1))
    torch.testing.assert_close(twist_about(r, u), want, rtol=0, atol=1e-12)
    # about a palm axis it is twist_angle (to rounding)
    for axis in range(3):
        e = torch.eye(3, dtype=torch.float64)[axis].expand(20, 3)
        torch.testing.assert_close(twist_about(r, e), twist_angle(r, axis), rtol=0, atol=1e-15)


def test_distances_and_area_of_a_right_triangle():
    p = torch.tensor([[[0.0, 0, 0], [0.03, 0, 0], [0, 0.04, 0]]], dtype=torch.float64)
    torch.testing.assert_close(tip_distances(p), torch.tensor([[0.03, 0.04, 0.05]], dtype=torch.float64))
    assert grasp_area(p).item() == pytest.approx(0.5 * 0.03 * 0.04)


def test_axis_index_accepts_names_and_refuses_others():
    assert [axis_index(a) for a in ("x", "Y", "z", 0, 2)] == [0, 1, 2, 0, 2]
    for bad in ("w", 3, True, None):
        with pytest.raises(ValueError, match="expected an axis X, Y, Z"):
            axis_index(bad)
