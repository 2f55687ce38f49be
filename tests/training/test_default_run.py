"""The default ``python train.py`` run meets the issue's goals on the held-out box (slow: ~40 s)."""

import pytest

from .conftest import compose_train


@pytest.mark.slow
def test_default_run_meets_goals(tmp_path):
    from anfis_torch.training import run

    cfg = compose_train([f"run_dir={tmp_path / 'out'}", f"data.cache_dir={tmp_path / 'cache'}", "logger=none",
                         "trainer.enable_progress_bar=false"])
    report = run(cfg)
    assert report["split"]["test_object"] == "box"
    assert report["ik"]["mean_mse_rad2"] <= 1.8e-5  # a tenth of the paper's 1.8e-4
    assert report["train_seconds"] < 60
    for axis in "XYZ":
        m = report["closed_loop"][axis]["anfis"]
        assert m["rotation_error_deg"] <= 1.0, (axis, m)
        assert m["grasp_distortion_mm"] <= 1.0, (axis, m)
        assert m["limit_violations"] == 0, (axis, m)
    # the physics check of both planners on the held-out object stays within its 30 s
    ph = report["physics"]
    assert all(ph[a][p]["grasps"] == 5 for a in "XYZ" for p in ("anfis", "analytical"))
    assert ph["seconds"]["planning"] + ph["seconds"]["physics"] < 30.0, ph["seconds"]
