"""The learned planner's stop thresholds, chosen on validation sequences (anfis_torch/training/stops.py)."""

import dataclasses

import pytest
import torch


def _planner(out, report, feasibility=None):
    from anfis_torch.fis import load_banks_checkpoint
    from anfis_torch.planning import ANFISPlanner
    from anfis_torch.training.datamodule import PP_BANKS

    banks, _ = load_banks_checkpoint(out / "banks.pt")
    lo = torch.tensor(report["planner_input_range"]["lower"], dtype=torch.float64)
    hi = torch.tensor(report["planner_input_range"]["upper"], dtype=torch.float64)
    return ANFISPlanner([banks[n] for n in PP_BANKS], banks["ik"], report["model"]["pp_residual"], lo, hi,
                        pp_frame=report["model"]["pp_frame"], normal_bank=banks["normal"], feasibility=feasibility)


@pytest.mark.parametrize("tol_mm, cap", [(1.0, 75.0), (0.3, 60.0)])
def test_the_first_refused_state_is_where_the_checked_rollout_stops(smoke_run, tol_mm, cap):
    """One free rollout and batched checks give each run's stop exactly as the rollout that checks every step."""
    from anfis_torch.data.dataset import load_dataset
    from anfis_torch.hand import AllegroHand
    from anfis_torch.planning import AnalyticalSettings, Feasibility
    from anfis_torch.training.evaluation import rollout_learned
    from anfis_torch.training.stops import first_refusal, free_rollout

    out, report = smoke_run
    hand = AllegroHand(dtype=torch.float64)
    feas = Feasibility(hand, dataclasses.replace(AnalyticalSettings(), cap_deg=cap), residual_tol=tol_mm / 1000.0)
    ds = load_dataset(report["dataset"]["path"])
    p0 = torch.as_tensor(ds.seq_p0)  # every start grasp of every object
    n = 80  # 40 deg: beyond where some of them stop
    stops = []
    for axis in range(3):
        for sense in (1, -1):
            checked = rollout_learned(_planner(out, report, feas), hand, p0, axis, sense, n)
            tips, joints, normals = free_rollout(_planner(out, report), hand, p0, axis, sense, n)
            got = first_refusal(feas, tips, joints, normals)
            assert got.tolist() == checked.n_steps.tolist(), (axis, sense)
            stops += got.tolist()
    assert any(0 < s < n for s in stops)  # some runs stop inside the range: the comparison means something


def test_the_choice_is_made_on_validation_sequences_and_installed(smoke_run):
    """The run's report carries the chosen pair, scored on validation runs of the training objects only,
    and the best candidate (agreement, then mean stop error) is the one chosen."""
    from anfis_torch.data.dataset import load_dataset

    out, report = smoke_run
    cal = report["stop_calibration"]
    assert cal["data"] == "validation sequences of the training objects" and cal["runs"] > 0
    ds = load_dataset(report["dataset"]["path"])
    test_id = ds.object_names.index(report["split"]["test_object"])
    assert cal["runs"] <= 2 * int((ds.seq_object != test_id).sum())
    rows = cal["candidates"]
    assert len(rows) == 20
    best = max(rows, key=lambda r: (r["agreement"], -r["mean_stop_error_deg"]))
    assert (cal["residual_tol_mm"], cal["cap_deg"]) == (best["residual_tol_mm"], best["cap_deg"])
    scripted = torch.jit.load(str(out / "planner.pt"))  # the exported planner stops with the chosen checks
    p0 = torch.as_tensor(ds.seq_p0[:1])
    with torch.no_grad():
        nxt, q, nrm, why = scripted.plan(p0, 2, 1)
    from anfis_torch.hand import AllegroHand
    from anfis_torch.planning import AnalyticalSettings
    from anfis_torch.training.stops import feasibility_of

    feas = feasibility_of(cal, AllegroHand(dtype=torch.float64), AnalyticalSettings(), torch.float64)
    assert why.tolist() == feas(nxt, q, nrm).tolist()


def test_no_validation_data_keeps_the_first_candidates(smoke_run):
    from anfis_torch.hand import AllegroHand
    from anfis_torch.planning import AnalyticalSettings
    from anfis_torch.training.stops import calibrate_stops

    out, report = smoke_run
    cal = calibrate_stops(_planner(out, report), AllegroHand(dtype=torch.float64), None, AnalyticalSettings(),
                          [2.0, 1.0], [70.0], [35.0, 18.0, 60.0])
    assert (cal["residual_tol_mm"], cal["cap_deg"], cal["runs"], cal["data"]) == (2.0, 70.0, 0, "none")


def test_bad_candidates_are_refused(tmp_path):
    from anfis_torch.training.pipeline import check_config
    from .conftest import compose_train

    cfg = compose_train(["experiment=smoke", f"run_dir={tmp_path}", "evaluation.stop_calibration.cap_deg=[190]"])
    with pytest.raises(ValueError, match="stop_calibration"):
        check_config(cfg)
    cfg = compose_train(["experiment=smoke", f"run_dir={tmp_path}", "evaluation.stop_calibration.residual_tol_mm=[]"])
    with pytest.raises(ValueError, match="stop_calibration"):
        check_config(cfg)
