"""Planner file loading (the contract) and the scripted stand-in planner."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from deploy.kinematics import PLANNER_FINGERS, HandModel
from deploy.planner_file import LoadedPlanner, PlannerFileError, load_planner
from deploy.safety import PlannerFault
from deploy.sim_hand import DEFAULT_POSE_DEG


class _NoRanges(torch.nn.Module):
    def forward(self, x: torch.Tensor, axis: int, sense: int) -> tuple[torch.Tensor, torch.Tensor]:
        return x, torch.zeros(x.shape[0], 3, 4)


class _BadShape(torch.nn.Module):
    def __init__(self):
        super().__init__()
        self.register_buffer("input_lower", torch.zeros(3, 3))
        self.register_buffer("input_upper", torch.ones(3, 3))

    def forward(self, x: torch.Tensor, axis: int, sense: int) -> tuple[torch.Tensor, torch.Tensor]:
        return x, torch.zeros(x.shape[0], 3, 3)


def _save(module: torch.nn.Module, path) -> str:
    torch.jit.save(torch.jit.script(module), str(path))
    return str(path)


def test_missing_file_and_not_torchscript(tmp_path):
    with pytest.raises(PlannerFileError, match="expected a planner file at"):
        load_planner(tmp_path / "none.pt")
    junk = tmp_path / "junk.pt"
    junk.write_bytes(b"not a zip")
    with pytest.raises(PlannerFileError, match="expected a TorchScript planner"):
        load_planner(junk)


def test_missing_ranges(tmp_path):
    with pytest.raises(PlannerFileError, match=r"expected attribute input_lower \(F=3, 3\)"):
        load_planner(_save(_NoRanges(), tmp_path / "p.pt"))


def test_wrong_output_shape(tmp_path):
    p = load_planner(_save(_BadShape(), tmp_path / "p.pt"))
    with pytest.raises(PlannerFault, match=r"shapes \(1, 3, 3\) and \(1, 3, 4\), got \(1, 3, 3\) and \(1, 3, 3\)"):
        p(np.zeros((3, 3)), 0, 1)


def test_planner_errors_are_planner_stops():
    assert PlannerFileError.stop_reason == "planner"


def test_standin_is_a_rigid_half_degree_rotation(standin: LoadedPlanner, model: HandModel):
    q0 = np.radians(DEFAULT_POSE_DEG)
    tips = model.fingertips(q0)
    for axis in range(3):
        for sense in (1, -1):
            nxt, joints = standin(tips, axis, sense)
            c = tips.mean(0)
            # rigid: distances kept, centroid kept
            np.testing.assert_allclose(np.linalg.norm(nxt - nxt.mean(0), axis=1), np.linalg.norm(tips - c, axis=1), atol=1e-12)
            np.testing.assert_allclose(nxt.mean(0), c, atol=1e-12)
            # 0.5 degrees about the axis, with the sense's sign
            a, b = (tips[0] - c), (nxt[0] - c)
            i, j = [(1, 2), (2, 0), (0, 1)][axis]
            ang = math.degrees(math.atan2(b[j], b[i]) - math.atan2(a[j], a[i]))
            assert ang == pytest.approx(0.5 * sense, abs=1e-9)
            # kinematically consistent: FK of the returned joints gives the returned tips
            q = q0.copy()
            for k, f in enumerate(PLANNER_FINGERS):
                q[4 * f : 4 * f + 4] = joints[k]
            np.testing.assert_allclose(model.fingertips(q), nxt, atol=1e-7)
            assert np.all(q >= model.lower - 1e-9) and np.all(q <= model.upper + 1e-9)


def test_standin_steps_chain_and_ranges(standin: LoadedPlanner, model: HandModel):
    tips = model.fingertips(np.radians(DEFAULT_POSE_DEG))
    x = tips
    for _ in range(6):
        x, _ = standin(x, 0, 1)
    for _ in range(6):
        x, _ = standin(x, 0, -1)
    np.testing.assert_allclose(x, tips, atol=1e-12)  # out and back returns to the grasp
    assert np.all(standin.input_lower < tips) and np.all(tips < standin.input_upper)
    reach = standin.module.reach_deg
    assert reach.shape == (3, 2) and float(reach.min()) >= 10.0  # built for ±10° on every axis


def test_standin_script_checks_arguments(standin: LoadedPlanner):
    with pytest.raises(Exception, match="sense"):
        standin.module(torch.zeros(1, 3, 3, dtype=torch.float64), 0, 2)
    with pytest.raises(Exception, match="axis"):
        standin.module(torch.zeros(1, 3, 3, dtype=torch.float64), 3, 1)
