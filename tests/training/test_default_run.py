"""``python train.py`` with its built-in defaults, as a user runs it (2-4 min on 2 cores).

One run, shared by the checks: it meets the issue's goals on the held-out box, its output has
no warning and no line twice, and its checkpoint holds what was evaluated and exported.
"""

import json
import os
import re
import subprocess
import sys
from pathlib import Path

import pytest
import torch

REPO = Path(__file__).resolve().parents[2]


@pytest.fixture(scope="module")
def default_run(tmp_path_factory):
    """(run dir, report, combined stdout+stderr) of ``python train.py`` (defaults, own data cache).

    The run generates its data set (the four objects and the extra training objects, with the
    physics stop), as a user's first run does.
    """
    root = tmp_path_factory.mktemp("default")
    env = dict(os.environ, PYTHONPATH=str(REPO) + os.pathsep + os.environ.get("PYTHONPATH", ""),
               ANFIS_DATA_CACHE=str(root / "cache"))
    p = subprocess.run([sys.executable, "train.py", f"hydra.run.dir={root / 'out'}"], cwd=REPO, env=env,
                       capture_output=True, text=True, timeout=900)
    out = p.stdout + p.stderr
    assert p.returncode == 0, out[-4000:]
    return root / "out", json.loads((root / "out" / "report.json").read_text()), out


def test_default_run_meets_the_goals(default_run):
    """What the default run (held-out box, full range) reaches of issue 11's goals; the ones it
    misses (rotation error and grasp distortion at full range, stop agreement) are in the README."""
    _, report, _ = default_run
    assert report["split"]["test_object"] == "box"
    assert report["ik"]["mean_mse_rad2"] <= 1.8e-5  # a tenth of the paper's 1.8e-4
    assert report["pp"]["mean_mse_mm2"] <= 1e-3
    assert report["objective"]["data"] == "validation sequences of the training objects"
    for axis, top in zip("XYZ", (35.0, 18.0, 60.0)):
        loop = report["closed_loop"][axis]
        assert loop["max_angle_deg"] == top
        m = loop["anfis"]
        assert m["limit_violations"] == 0, (axis, m)
        assert all(r["stop_deg"] <= top for r in loop["per_run"])
        assert m["reached_deg"] >= 0.5 * loop["analytical"]["reached_deg"], (axis, m)  # no early give-up
    # the tripod pinches the box along Z: turning about Z, every contact spins by about the whole
    # step relative to the object (docs/physics.md "Why the object lags about Z"); about X and Y little
    spin = {a: report["closed_loop"][a]["analytical"]["contact_spin_share"] for a in "XYZ"}
    assert spin["Z"] > 0.8 and spin["X"] < 0.5 and spin["Y"] < 0.5, spin
    # the physics check turned the held-out box with both planners from every grasp, none dropped,
    # each by at least 0.6 of the angle its planner commanded
    ph = report["physics"]
    for a in "XYZ":
        for p in ("anfis", "analytical"):
            assert ph[a][p]["grasps"] == 5 and ph[a][p]["dropped"] == 0, (a, p)
            assert ph[a][p]["ratio"] >= 0.6, (a, p, ph[a][p]["ratio"])


def test_default_run_output_is_quiet(default_run):
    _, _, out = default_run
    lines = [ln for ln in out.splitlines() if ln.strip()]
    noisy = [ln for ln in lines if re.search(r"warn|deprecat|GPU available|TPU available|💡|Tip:", ln, re.I)]
    assert not noisy, "\n".join(noisy)
    bodies = [re.sub(r"^\[[^\]]*\]", "", ln) for ln in lines]  # without the time stamp
    twice = sorted({b for b in bodies if bodies.count(b) > 1})
    assert not twice, twice
    assert any("closed loop Z: up to 60 deg" in ln for ln in lines)
    assert any(ln.endswith(")") and "evaluation: " in ln for ln in lines)  # the stages, timed, in one line


def test_checkpoint_is_what_was_exported(default_run):
    out, report, _ = default_run
    from anfis_torch.fis import load_banks_checkpoint

    ckpt = torch.load(out / "checkpoints" / "last.ckpt", map_location="cpu", weights_only=False)
    banks, _ = load_banks_checkpoint(out / "banks.pt")
    for name, bank in banks.items():
        for key, value in bank.state_dict().items():
            torch.testing.assert_close(ckpt["state_dict"][f"banks.{name}.{key}"], value, atol=0, rtol=0)
    assert ckpt["hybrid_restored"] is True and ckpt["epoch"] == 30  # after the last of 30 epochs
    for name, state in ckpt["hybrid"].items():
        assert len(state["train_rmse"]) == 30 and state["optimizer"]["t"] == 30  # Adam's step count
        assert state["best_epoch"].tolist() == report["best_epoch"][name]
        assert state["last_epoch_params"] is not None  # training may go on from the last epoch
