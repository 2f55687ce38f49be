"""The four-fold summary: rows per held-out object and axis, goals counted over the folds, the figure."""

from __future__ import annotations

import json

import pytest

from anfis_torch.training.folds import main, merged_stops, summarize_folds


def _report(obj: str, agree: list[bool], ratio: float, dropped: int = 0) -> dict:
    runs = [{"sense": 1 if i % 2 == 0 else -1, "sequence_index": i // 2, "stop_deg": 10.0 + (0.0 if a else 5.0),
             "reference_stop_deg": 10.0, "stop_reason": "friction", "reference_stop_reason": "friction",
             "stop_agree": a} for i, a in enumerate(agree)]
    loop = {"max_angle_deg": 35.0, "per_run": runs, "analytical": {"reached_deg": 10.0},
            "anfis": {"reached_deg": 12.0, "rotation_error_deg": 0.5, "grasp_distortion_mm": 0.8,
                      "fingertip_error_mm": 1.0, "limit_violations": 0, "stop_agreement": sum(agree) / len(agree),
                      "runs": len(agree)}}
    phys = {"ratio": ratio, "off_axis_deg": 2.0, "dropped": dropped}
    return {"split": {"test_object": obj}, "ik": {"mean_mse_rad2": 1e-5},
            "closed_loop": {a: loop for a in "XYZ"},
            "physics": {**{a: {"anfis": phys, "analytical": dict(phys, ratio=1.0)} for a in "XYZ"},
                        "sliding_sweep": {"0.7": {a: {"anfis": dict(phys, ratio=0.6), "analytical": phys} for a in "XYZ"}}}}


def test_goals_are_counted_over_the_folds(tmp_path):
    reports = [_report("sphere", [True, True, False, True], 0.95), _report("egg", [False, False], 0.4, dropped=1)]
    data, md = summarize_folds(reports)
    assert len(data["rows"]) == 6 and {r["object"] for r in data["rows"]} == {"sphere", "egg"}
    g = data["goals"]
    assert g["stop_agreement"] == pytest.approx(9 / 18)  # weighted by runs: (3 x 3 of 12) + (0 of 6)
    assert g["anfis"]["ratio_0.9_1.1_pairs"] == 3 and g["anfis"]["ratio_below_0.5_pairs"] == 3
    assert g["anfis"]["dropped"] == 3 and g["analytical"]["ratio_0.9_1.1_pairs"] == 6
    assert g["anfis"]["friction"]["0.7"]["ratio_0.8_1.25_pairs"] == 0
    assert "| egg | Z |" in md and "stop agreement 50 % of the held-out runs (goal ≥ 90 %; the physics stop ended 0" in md
    # the analytical runs the data set's physics stop ended are counted per row and over the folds
    stopped = json.loads(json.dumps(reports[1]))
    stopped["closed_loop"]["Y"]["per_run"][0]["reference_stop_reason"] = "physics"
    d2, md2 = summarize_folds([reports[0], stopped])
    assert [r["physics_stops"] for r in d2["rows"]] == [0, 0, 0, 0, 1, 0] and d2["goals"]["physics_stops"] == 1
    assert "| egg | Y | 1.00e-05 | 10.0 | 1 | 12.0 |" in md2
    assert "| – / – | – |" in md  # reports without contact spin and link contacts (older runs)
    rep = json.loads(json.dumps(reports[0]))
    rep["closed_loop"]["Z"] = dict(rep["closed_loop"]["Z"], analytical={"reached_deg": 10.0, "contact_spin_share": 0.97},
                                   anfis=dict(rep["closed_loop"]["Z"]["anfis"], contact_spin_share=0.93))
    rep["physics"]["Z"] = {"anfis": dict(rep["physics"]["Z"]["anfis"], link_contact_grasps=2),
                           "analytical": dict(rep["physics"]["Z"]["analytical"], link_contact_grasps=1)}
    md_z = [ln for ln in summarize_folds([rep])[1].splitlines() if ln.startswith("| sphere | Z | 1.00 |")]
    assert len(md_z) == 1 and md_z[0].endswith("| 0.97 / 0.93 | 1 / 2 |"), md_z
    merged = merged_stops(reports)
    assert len(merged["X"]["per_run"]) == 6 and merged["X"]["anfis"]["stop_agreement"] == pytest.approx(3 / 6)
    # the command rebuilds the summary and the figure of a sweep directory
    for i, rep in enumerate(reports):
        (tmp_path / str(i)).mkdir()
        (tmp_path / str(i) / "report.json").write_text(json.dumps(rep))
    assert main([str(tmp_path)]) == 0
    assert (tmp_path / "stop_agreement.png").stat().st_size > 10_000
    assert "stop_agreement.png" in (tmp_path / "summary.md").read_text()
    # the physics figure: one panel per friction (the default and 0.7 here), linked from the summary
    assert (tmp_path / "physics_folds.png").stat().st_size > 10_000
    assert "physics_folds.png" in (tmp_path / "summary.md").read_text()
    assert json.loads((tmp_path / "summary.json").read_text())["goals"]["stop_agreement"] == pytest.approx(0.5)


def test_the_physics_figure_has_a_panel_per_friction_and_draws_out_of_range_ratios(tmp_path):
    from anfis_torch.training.figures import plot_fold_physics
    from anfis_torch.training.folds import RATIO_BANDS

    rows = summarize_folds([_report("sphere", [True], 0.95), _report("egg", [False], 2.5, dropped=1)])[0]["rows"]
    fig = plot_fold_physics(rows, tmp_path / "p.png", RATIO_BANDS, top=1.6)
    assert len(fig.axes) == 2  # the default contact and mu 0.7
    ax = fig.axes[0]
    # the egg's ratio 2.5 lies above the axis: drawn as a triangle at the top, the sphere's 0.95 where it is
    pts = [(line.get_marker(), list(line.get_ydata())) for line in ax.get_lines() if len(line.get_ydata())]
    assert ("^", [1.6, 1.6, 1.6]) in pts and ("s", [0.95, 0.95, 0.95]) in pts
    assert [t.get_text() for t in ax.texts] == ["1 / 1"] * 3  # the egg's three axes: a drop by each planner
    assert (tmp_path / "p.png").stat().st_size > 10_000
    # reports without physics: no figure
    bare = _report("box", [True], 1.0)
    del bare["physics"]
    for i, rep in enumerate([bare]):
        (tmp_path / "bare" / str(i)).mkdir(parents=True)
        (tmp_path / "bare" / str(i) / "report.json").write_text(json.dumps(rep))
    assert main([str(tmp_path / "bare")]) == 0
    assert not (tmp_path / "bare" / "physics_folds.png").exists()


def test_the_fingertip_turn_table_sets_each_held_out_object_beside_the_others():
    turn = {"data": {"sphere": 0.26, "cylinder": 0.39, "box": 0.41, "egg": 0.31}}
    reports = []
    for obj, learned in (("sphere", 0.39), ("box", 0.33)):
        rep = _report(obj, [True], 1.0)
        rep["tip_turn"] = {a: dict(turn, learned_test=learned) for a in "XYZ"}
        reports.append(rep)
    data, md = summarize_folds(reports)
    sphere_z = next(r for r in data["rows"] if r["object"] == "sphere" and r["axis"] == "Z")
    assert sphere_z["tip_turn_data"] == 0.26 and sphere_z["tip_turn_training"] == [0.31, 0.41]
    assert "| sphere | Z | 0.260 | 0.310–0.410 | 0.390 | 1.50 |" in md
    assert "| box | X | 0.410 | 0.260–0.390 | 0.330 | 0.80 |" in md
    assert "fingertips turn per 0.5°" in md
    # reports without the table (older runs) still summarise
    assert "fingertips turn" not in summarize_folds([_report("egg", [True], 1.0)])[1]
    # an extra object that did not train in the fold (data.extra_shapes=unlike_test) is not in its range
    rep = _report("egg", [True], 1.0)
    rep["split"]["train_objects"] = ["sphere", "cylinder", "box", "extra1_cylinder"]
    data = {"sphere": 0.26, "cylinder": 0.39, "box": 0.41, "egg": 0.31, "extra0_ellipsoid": 0.2, "extra1_cylinder": 0.45}
    rep["tip_turn"] = {a: {"data": data, "learned_test": 0.3} for a in "XYZ"}
    egg = summarize_folds([rep])[0]["rows"][0]
    assert egg["tip_turn_training"] == [0.26, 0.45]
