"""End-to-end contract of ``python train.py`` on a shrunk config, and every config composes."""

import json
import math

import pytest
import torch
from hydra.utils import instantiate

from .conftest import compose_train as _compose

def test_run_directory_contract(smoke_run):
    out, report = smoke_run
    for name in ("report.json", "report.md", "planner.pt", "planner.pt2", "banks.pt", "figures"):
        assert (out / name).exists(), name
    assert list((out / "tensorboard").glob("events.out.tfevents.*"))
    assert (out / "checkpoints" / "last.ckpt").exists()
    assert len(list((out / "figures").glob("*.png"))) >= 4
    on_disk = json.loads((out / "report.json").read_text())
    assert on_disk == json.loads(json.dumps(report))
    sp = on_disk["split"]
    assert isinstance(sp["test_object"], str) and sp["n_train"] > 0 and sp["n_test"] > 0
    from anfis_torch.data.dataset import load_dataset

    data = load_dataset(on_disk["dataset"]["path"])
    assert sp["n_train"] + sp["n_test"] == len(data)
    # every object but the held-out one trains (the smoke run's extra object too)
    assert sp["train_objects"] == [n for n in data.object_names if n != sp["test_object"]] and len(sp["train_objects"]) == 4
    assert set(on_disk["pp"]["mse_mm2"]) == {f"f{f}_{c}" for f in (1, 2, 3) for c in "xyz"}
    assert set(on_disk["ik"]["mse_rad2"]) == {f"f{f}_q{j}" for f in (1, 2, 3) for j in (1, 2, 3, 4)}
    for block, key in (("pp", "mean_mse_mm2"), ("ik", "mean_mse_rad2")):
        vals = list(on_disk[block]["mse_mm2" if block == "pp" else "mse_rad2"].values())
        assert math.isclose(on_disk[block][key], sum(vals) / len(vals), rel_tol=1e-9)
    assert set(on_disk["closed_loop"]) == {"X", "Y", "Z"}
    for axis in "XYZ":
        loop = on_disk["closed_loop"][axis]
        m = loop["anfis"]
        for k in ("reached_deg", "rotation_error_deg", "grasp_distortion_mm", "fingertip_error_mm", "stop_agreement"):
            assert isinstance(m[k], float) and math.isfinite(m[k]), (axis, k)
        assert isinstance(m["limit_violations"], int) and 0.0 <= m["stop_agreement"] <= 1.0
        assert 0.0 < loop["analytical"]["reached_deg"] <= loop["max_angle_deg"]
        runs = loop["per_run"]
        assert len(runs) == m["runs"] and {r["sense"] for r in runs} == {1, -1}
        assert m["stop_agreement"] == pytest.approx(sum(r["stop_agree"] for r in runs) / len(runs))
        for r in runs:  # a learned run stops with a reason of its own, never past the range
            assert 0.0 <= r["stop_deg"] <= loop["max_angle_deg"] + 1e-9 and r["stop_reason"]
            assert r["stop_agree"] == (abs(r["stop_deg"] - r["reference_stop_deg"]) <= 1.0 + 1e-9)
    obj = on_disk["objective"]  # the sweep objective: validation sequences of the training objects
    assert obj["data"] == "validation sequences of the training objects" and math.isfinite(obj["value"])
    from anfis_torch.training.datamodule import BANK_NAMES

    assert set(obj["per_bank"]) | set(obj["skipped"]) == set(BANK_NAMES) and obj["per_bank"]
    assert on_disk["train_seconds"] > 0 and on_disk["planner"] == "planner.pt"


def test_planner_file_loads_alone_and_matches(smoke_run):
    out, report = smoke_run
    planner = torch.jit.load(str(out / "planner.pt"))
    lo, hi = planner.input_lower, planner.input_upper
    assert lo.shape == hi.shape == (3, 3) and bool((hi > lo).all())
    p = (lo + hi) / 2
    nxt, q = planner(p.unsqueeze(0).repeat(4, 1, 1), 2, 1)
    assert nxt.shape == (4, 3, 3) and q.shape == (4, 3, 4)
    assert bool(planner.in_range(p.unsqueeze(0)).all())
    assert not bool(planner.in_range((hi + 0.01).unsqueeze(0)).any())
    with pytest.raises(Exception, match="expected axis"):
        planner(p.unsqueeze(0), 3, 1)
    # the one-step errors in the report are reproduced by the file itself
    from anfis_torch.data.dataset import load_dataset, split_leave_one_object_out

    ds = load_dataset(report["dataset"]["path"])
    _, test = split_leave_one_object_out(ds, report["split"]["test_object"])
    p_k, p_next = torch.as_tensor(test.p_k), torch.as_tensor(test.p_next)
    sq = torch.zeros(len(test), 9, dtype=torch.float64)
    for a in range(3):
        for s in (-1, 1):
            m = torch.as_tensor((test.axis == a) & (test.sense == s))
            if bool(m.any()):
                sq[m] = ((planner(p_k[m], a, s)[0] - p_next[m]) * 1000).reshape(-1, 9) ** 2
    assert sq.mean().item() == pytest.approx(report["pp"]["mean_mse_mm2"], rel=1e-9)


def test_a_run_loads_back_as_it_was_evaluated(smoke_run, smoke_cache):
    """``load_run``: the run's banks, data split and stop thresholds, its planner equal to the file's."""
    import math as m

    from anfis_torch.training import load_run

    out, report = smoke_run
    cfg = _compose(["experiment=smoke", f"run_dir={out}", f"data.cache_dir={smoke_cache}"])
    run = load_run(out, cfg=cfg)
    assert len(run.data.test) == report["split"]["n_test"] and len(run.data.train) == report["split"]["n_fit"]
    cal = report["stop_calibration"]
    assert run.planner.feasibility.ik_tol == pytest.approx(cal["residual_tol_mm"] / 1000.0)
    assert run.planner.feasibility.cos_cap == pytest.approx(m.cos(m.radians(cal["cap_deg"])))
    scripted = torch.jit.load(str(out / "planner.pt"))
    p = torch.as_tensor(run.data.test.p_k).to(run.planner.input_lower.dtype)
    for axis, sense in ((0, 1), (2, -1)):
        with torch.no_grad():
            got, want = run.planner.plan(p, axis, sense), scripted.plan(p, axis, sense)
        for g, w in zip(got[:3], want[:3]):
            assert float((g - w).abs().max()) <= 1e-12
        assert torch.equal(got[3], want[3])
    with pytest.raises(FileNotFoundError, match=r"\.hydra/config\.yaml"):
        load_run(out)  # a run made without Hydra's main has no saved configuration
    with pytest.raises(FileNotFoundError, match="banks.pt"):
        load_run(out / "figures", cfg=cfg)


@pytest.mark.filterwarnings("error::DeprecationWarning")
def test_planner_pt2_equals_the_torchscript_file(smoke_run):
    """planner.pt2 (torch.export) through the deploy loader: the TorchScript file's numbers."""
    from deploy.planner_file import load_planner

    out, report = smoke_run
    pt2 = load_planner(out / "planner.pt2")
    assert pt2.kind == "exported_program" and pt2.banks == ["X-", "X+", "Y-", "Y+", "Z-", "Z+"]
    with pytest.warns(DeprecationWarning):  # the TorchScript loader, the reference here
        ts = torch.jit.load(str(out / "planner.pt"))
    assert pt2.input_lower.tolist() == ts.input_lower.tolist() and pt2.input_upper.tolist() == ts.input_upper.tolist()
    lo, hi = ts.input_lower, ts.input_upper
    g = torch.Generator().manual_seed(0)
    p = lo + (hi - lo) * (torch.rand(6, 3, 3, generator=g, dtype=lo.dtype) * 1.2 - 0.1)  # some outside the range
    for bank, key in enumerate(pt2.banks):
        axis, sense = "XYZ".index(key[0]), 1 if key[1] == "+" else -1
        nxt, q, normal, reason, inside, _ = pt2.module(p, torch.tensor(bank))
        want_nxt, want_q, want_n, want_r = ts.plan(p, axis, sense)
        torch.testing.assert_close(nxt, want_nxt, atol=1e-12, rtol=0)
        torch.testing.assert_close(q, want_q, atol=1e-12, rtol=0)
        torch.testing.assert_close(normal, want_n, atol=1e-12, rtol=0)
        assert reason.tolist() == want_r.tolist()
        assert inside.tolist() == ts.in_range(p).tolist()
        one_p, one_q = pt2(p[0].numpy(), axis, sense)  # the loop's call, batch 1
        torch.testing.assert_close(torch.as_tensor(one_p), want_nxt[0], atol=1e-12, rtol=0)
        torch.testing.assert_close(torch.as_tensor(one_q), want_q[0], atol=1e-12, rtol=0)
    assert not all(inside.tolist()) and any(inside.tolist())


def test_banks_checkpoint_exports_to_fis(smoke_run, tmp_path):
    from anfis_torch.fis import export_banks, load_banks_checkpoint, read_bank

    out, _ = smoke_run
    banks, names = load_banks_checkpoint(out / "banks.pt")
    assert set(banks) == {"ik", "normal", "pp_x_neg", "pp_x_pos", "pp_y_neg", "pp_y_pos", "pp_z_neg", "pp_z_pos"}
    export_banks(banks, tmp_path, names)
    ik = read_bank(tmp_path / "ik")
    x = torch.rand(5, 3, dtype=torch.float64) * 0.01 + banks["ik"].input_lower[0]
    torch.testing.assert_close(ik(x), banks["ik"](x), atol=1e-12, rtol=0)


def test_exported_pp_systems_say_their_frame_target_and_units(smoke_run, tmp_path):
    """The default run: PP inputs relative to the contact centroid, the displacement as target, metres."""
    from anfis_torch.fis import export_banks, load_banks_checkpoint, load_fis

    out, _ = smoke_run
    banks, names = load_banks_checkpoint(out / "banks.pt")
    export_banks(banks, tmp_path, names)
    index = json.loads((tmp_path / "pp_z_pos" / "index.json").read_text())
    assert index["inputs"] == ["x_rel_centroid_m", "y_rel_centroid_m", "z_rel_centroid_m"]
    assert [s["name"] for s in index["systems"]][:3] == ["f1_dx_m", "f1_dy_m", "f1_dz_m"]
    m = index["meaning"]
    assert m["frame"] == "centroid" and m["residual"] is True and m["units"] == {"inputs": "m", "output": "m"}
    assert "displacement P_k+1 - P_k" in m["output"] and "about Z, sense +" in m["rotation"]
    fis = load_fis(tmp_path / "pp_z_pos" / "f2_dy_m.fis")
    assert [v.name for v in fis.inputs] == index["inputs"] and fis.outputs[0].name == "f2_dy_m"
    lo, hi = fis.inputs[0].range
    assert 0.0 < hi - lo < 0.1  # metres (a fingertip's spread about the centroid), not mm
    normal = json.loads((tmp_path / "normal" / "index.json").read_text())
    assert normal["inputs"] == index["inputs"] and normal["systems"][0]["name"] == "f1_nx"
    ik = json.loads((tmp_path / "ik" / "index.json").read_text())
    assert ik["inputs"] == ["x_palm_m", "y_palm_m", "z_palm_m"] and ik["systems"][0]["name"] == "f1_q1_rad"
    # the TensorBoard tags and the MF figure use the same names and units
    from anfis_torch.training.figures import plot_mf_banks

    fig = plot_mf_banks(banks, banks, tmp_path / "mf.png", names)
    labels = {ax.get_xlabel() for ax in fig.axes}
    assert {"x_rel_centroid_m", "z_palm_m"} <= labels and not any("mm" in lbl for lbl in labels)


@pytest.mark.parametrize("overrides", [
    [],
    ["experiment=paper"],
    ["experiment=smoke"],
    ["experiment=jang"],
    ["model.mf=gauss", "model.n_mfs=3"],
    ["logger=none"],
    ["data.val_source=none", "model.select_on=train"],
])
def test_every_config_instantiates(overrides, tmp_path):
    cfg = _compose(overrides + [f"run_dir={tmp_path}", f"data.cache_dir={tmp_path}"])
    dm = instantiate(cfg.data)
    module = instantiate(cfg.model)
    trainer = instantiate(cfg.trainer, logger=False, enable_checkpointing=False)
    assert trainer.max_epochs == cfg.trainer.max_epochs
    assert module.hparams.n_mfs == cfg.model.n_mfs and dm.test_object == cfg.data.test_object
    assert module.hparams.ik_n_mfs == cfg.model.ik_n_mfs and dm.ik_jitter_copies == cfg.data.ik_jitter_copies
    if cfg.get("logger"):
        assert instantiate(cfg.logger) is not None
    for cb in cfg.callbacks.values():
        assert instantiate(cb) is not None
    assert set(cfg.evaluation.max_angle_deg) == {"X", "Y", "Z"}


def test_an_interrupted_run_resumes_to_the_same_result(tmp_path, monkeypatch, smoke_cache):
    """Interrupted after epoch 2 of 3, then ``ckpt_path=.../last.ckpt``: the same banks and report
    (the session's smoke data; no physics: the banks and the closed loop say whether it resumed)."""
    from anfis_torch.fis import load_banks_checkpoint
    from anfis_torch.training import HybridANFISModule, run

    common = ["experiment=smoke", f"data.cache_dir={smoke_cache}", "logger=none", "figures=false",
              "physics.enabled=false"]
    full = run(_compose(common + [f"run_dir={tmp_path / 'full'}"]))

    original = HybridANFISModule.on_train_epoch_start

    def power_cut(self):
        if self.current_epoch == 2:
            raise RuntimeError("power cut")
        original(self)

    monkeypatch.setattr(HybridANFISModule, "on_train_epoch_start", power_cut)
    with pytest.raises(RuntimeError, match="power cut"):
        run(_compose(common + [f"run_dir={tmp_path / 'cut'}"]))
    assert not (tmp_path / "cut" / "planner.pt").exists()
    monkeypatch.setattr(HybridANFISModule, "on_train_epoch_start", original)
    ckpt = tmp_path / "cut" / "checkpoints" / "last.ckpt"
    state = torch.load(ckpt, map_location="cpu", weights_only=False)
    assert state["hybrid_restored"] is False and len(state["hybrid"]["ik"]["train_rmse"]) == 2
    resumed = run(_compose(common + [f"run_dir={tmp_path / 'resumed'}", f"ckpt_path={ckpt}"]))
    a, _ = load_banks_checkpoint(tmp_path / "full" / "banks.pt")
    b, _ = load_banks_checkpoint(tmp_path / "resumed" / "banks.pt")
    for name in a:
        for key, value in a[name].state_dict().items():
            torch.testing.assert_close(b[name].state_dict()[key], value, atol=1e-12, rtol=0)
    assert resumed["best_epoch"] == full["best_epoch"] and resumed["resumed_from"] == str(ckpt)
    assert resumed["ik"]["mean_mse_rad2"] == pytest.approx(full["ik"]["mean_mse_rad2"], rel=1e-9)
    for axis in "XYZ":
        assert resumed["closed_loop"][axis]["anfis"]["reached_deg"] == pytest.approx(
            full["closed_loop"][axis]["anfis"]["reached_deg"], rel=1e-9)


def test_a_planner_that_overshoots_its_feasible_range_is_stopped(smoke_run):
    """Asked for 100 deg about Z (beyond any grasp's range), the trained planner runs on without its
    checks, and stops with a reason of its own with them, every accepted state inside the margins."""
    from anfis_torch.data.dataset import load_dataset
    from anfis_torch.fis import load_banks_checkpoint
    from anfis_torch.hand import AllegroHand
    from anfis_torch.planning import AnalyticalSettings, ANFISPlanner, Feasibility, StopReason
    from anfis_torch.training.datamodule import PP_BANKS
    from anfis_torch.training.evaluation import rollout_learned

    out, report = smoke_run
    banks, _ = load_banks_checkpoint(out / "banks.pt")
    hand = AllegroHand(dtype=torch.float64)
    lo = torch.tensor(report["planner_input_range"]["lower"], dtype=torch.float64)
    hi = torch.tensor(report["planner_input_range"]["upper"], dtype=torch.float64)

    def planner(feasibility):
        return ANFISPlanner([banks[n] for n in PP_BANKS], banks["ik"], report["model"]["pp_residual"], lo, hi,
                            pp_frame=report["model"]["pp_frame"], normal_bank=banks["normal"], feasibility=feasibility)

    ds = load_dataset(report["dataset"]["path"])
    g = ds.initial_grasps(report["split"]["test_object"])
    m = torch.as_tensor(g.axis == 2).nonzero()[:, 0][:2]
    p0 = torch.as_tensor(g.p0)[m]
    n = 200  # 100 deg in 0.5 deg steps
    with torch.no_grad():
        free = rollout_learned(planner(None), hand, p0, 2, 1, n)
        checked = rollout_learned(planner(Feasibility(hand, AnalyticalSettings())), hand, p0, 2, 1, n)
    assert len(p0) >= 1 and free.n_steps.tolist() == [n] * len(p0)  # no checks: it never stops
    assert bool((checked.n_steps < n).all()), checked.n_steps
    assert all(StopReason(int(r)) not in (StopReason.ACCEPTED, StopReason.MAX_ANGLE) for r in checked.reason)
    margin = AnalyticalSettings().joint_margin
    for b in range(len(p0)):
        q = checked.joints[b, 1 : int(checked.n_steps[b]) + 1]  # the accepted steps' joints
        assert bool((q >= hand.lower_f + margin - 1e-9).all() and (q <= hand.upper_f - margin + 1e-9).all())


def test_the_analytical_reference_stops_where_the_data_sets_physics_check_did(smoke_run, smoke_cache):
    """``closed_loop(physics=...)``: the analytical planner's runs end at the data set's physics stops
    (reason ``physics``, the reference stop there), runs without one as before; ``dataset_physics_stops``
    reads them from the sequence table."""
    import dataclasses

    import numpy as np

    from anfis_torch.hand import AllegroHand
    from anfis_torch.planning import AnalyticalPlanner, StopReason
    from anfis_torch.training import load_run
    from anfis_torch.training.evaluation import closed_loop, dataset_physics_stops
    from anfis_torch.training.pipeline import evaluation_grasps

    out, _ = smoke_run
    run = load_run(out, cfg=_compose(["experiment=smoke", f"run_dir={out}", f"data.cache_dir={smoke_cache}"]))
    ds = run.data.dataset
    grasps, seqs = evaluation_grasps(run.data, 2)
    hand, analytical = AllegroHand(dtype=torch.float64), AnalyticalPlanner(AllegroHand(dtype=torch.float64))
    axis, seq = 0, seqs[0][0]
    # the sequence table says the physics check ended the first grasp's forward run after 3 steps
    reason, steps = ds.seq_reason.copy(), ds.seq_steps.copy()
    reason[:, 0] = np.where(reason[:, 0] == int(StopReason.PHYSICS), int(StopReason.MAX_ANGLE), reason[:, 0])
    reason[seq, 0], steps[seq, 0] = int(StopReason.PHYSICS), 3
    marked = dataclasses.replace(ds, seq_reason=reason, seq_steps=steps)
    stops = dataset_physics_stops(marked, seqs[axis])
    big = torch.iinfo(torch.int64).max
    assert stops[0, 0] == 3 and (stops[1:, 0] == big).all()
    with torch.no_grad():
        plain, _ = closed_loop(run.planner, hand, analytical, {axis: grasps[axis]}, [3.0, 3.0, 3.0], senses=(1,))
        cut, runs = closed_loop(run.planner, hand, analytical, {axis: grasps[axis]}, [3.0, 3.0, 3.0], senses=(1,),
                                physics={axis: stops})
    rows, before = cut["X"]["per_run"], plain["X"]["per_run"]
    assert before[0]["reference_stop_deg"] > 1.5  # the planner alone goes further than the physics stop
    assert rows[0]["reference_stop_deg"] == 1.5 and rows[0]["reference_stop_reason"] == "physics"
    assert int(runs["X+"]["analytical"].n_steps[0]) == 3
    assert [r["reference_stop_deg"] for r in rows[1:]] == [r["reference_stop_deg"] for r in before[1:]]
