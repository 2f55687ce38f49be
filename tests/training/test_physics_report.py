"""Every training run's report carries the physics check: the held-out object's rotation in MuJoCo."""

import json
import math


def test_report_has_physics_per_axis_and_planner(smoke_run):
    out, report = smoke_run
    on_disk = json.loads((out / "report.json").read_text())
    ph = on_disk["physics"]
    assert ph["object"] == on_disk["split"]["test_object"]
    keys = {"commanded_deg", "object_deg", "ratio", "off_axis_deg", "translation_mm", "slip_mm",
            "contact_lost_steps", "link_contact_steps", "link_contact_grasps", "dropped", "grasps", "per_grasp"}
    for axis in "XYZ":
        assert set(ph[axis]) == {"anfis", "analytical"}
        for planner, m in ph[axis].items():
            assert keys <= set(m), (axis, planner)
            assert m["grasps"] == len(m["per_grasp"]) >= 1
            assert m["link_contact_grasps"] == sum(g["link_contact_steps"] > 0 for g in m["per_grasp"])
            for g in m["per_grasp"]:
                assert isinstance(g["sequence"], int) and isinstance(g["dropped"], bool)
                assert 0 <= g["link_contact_steps"] <= g["steps"]
                assert g["commanded_deg"] <= 2.0 + 1e-9  # the smoke run's maximum
                for k in ("object_deg", "off_axis_deg", "translation_mm", "slip_mm"):
                    assert isinstance(g[k], float) and math.isfinite(g[k])
        # each planner's plan runs to where its closed loop stopped (the learned one on its own checks)
        forward = [r for r in on_disk["closed_loop"][axis]["per_run"] if r["sense"] == 1]
        for planner, key in (("anfis", "stop_deg"), ("analytical", "reference_stop_deg")):
            assert [g["steps"] for g in ph[axis][planner]["per_grasp"]] == [round(r[key] / 0.5) for r in forward]
    assert ph["settings"]["contact"]["sliding"] == 1.0 and ph["seconds"]["physics"] > 0
    assert (out / "figures" / "physics_rotation.png").stat().st_size > 10_000
    md = (out / "report.md").read_text()
    assert "## Physics: the held-out" in md and "| X | anfis |" in md and "Per grasp:" in md
