"""``model.partition`` (grid | subclust | fcm) and per-input MF counts through the Hydra config,
the Lightning module, its checkpoints, the bank checkpoint and the planner file."""

from __future__ import annotations

import pytest
import torch
from hydra.utils import instantiate

from anfis_torch.fis import load_banks_checkpoint
from anfis_torch.planning import ANFISPlanner
from anfis_torch.training.datamodule import BANK_NAMES, PP_BANKS
from anfis_torch.training.export import export_planner, export_planner_pt2, save_banks

from .conftest import compose_train

LAYOUT = {k: (12, 3, [f"q{j}" for j in range(12)]) if k == "ik" else (9, 3, [f"p{j}" for j in range(9)])
          for k in BANK_NAMES}  # what RotationDataModule.layout() gives


def _data(seed=0, n=240):
    """Fingertip-like inputs around 4 grasps per bank, smooth targets: ``{bank: (x (N, S, 3), y (N, S))}``."""
    g = torch.Generator().manual_seed(seed)
    out = {}
    for name, (s, d, _) in LAYOUT.items():
        grasps = torch.rand(4, s, d, generator=g, dtype=torch.float64) * 0.05
        x = grasps.repeat(n // 4, 1, 1) + 0.004 * torch.randn(n, s, d, generator=g, dtype=torch.float64)
        w = torch.randn(s, d, generator=g, dtype=torch.float64) * 30
        out[name] = (x, torch.sin((x * w).sum(-1)))
    return out


@pytest.mark.parametrize("overrides, partition", [
    (["model.partition=subclust"], "subclust"),
    (["model.partition=subclust", "model.n_rules=5", "model.subclust.radii=0.3"], "subclust"),
    (["model.partition=fcm", "model.n_rules=4", "model.fcm.seed=2"], "fcm"),
    (["model.n_mfs=[3,2,2]"], "grid"),
    (["model.n_mfs=[3,2,2]", "model.ik_n_mfs=null"], "grid"),
])
def test_config_builds_the_rule_base(overrides, partition, tmp_path):
    cfg = compose_train(overrides + [f"run_dir={tmp_path}", f"data.cache_dir={tmp_path}"])
    module = instantiate(cfg.model)
    data = _data()
    module.build(LAYOUT)
    module.init_from_data({k: x for k, (x, _) in data.items()}, {k: y for k, (_, y) in data.items()})
    assert set(module.banks) == set(LAYOUT)
    for name, bank in module.banks.items():
        assert bank.partition == partition and bank.n_systems == LAYOUT[name][0]
        if partition == "grid":  # the IK and normal banks: model.ik_n_mfs (3 by default), else n_mfs
            ik = cfg.model.ik_n_mfs
            want = [ik] * 3 if ik is not None and name in ("ik", "normal") else [3, 2, 2]
            assert bank.mf_counts == want and bank.mf_type == "gbell", (name, bank.mf_counts)
        else:
            assert bank.mf_type == "gauss"
            if cfg.model.n_rules is not None:
                assert bank.n_rules == cfg.model.n_rules
    if partition == "subclust" and cfg.model.n_rules is None:  # MATLAB's own count per system
        assert max(int(b.rules.active.sum(1).min()) for b in module.banks.values()) >= 2
    report = module.structure()
    assert report["partition"] == partition and report["rules"] == max(b.n_rules for b in module.banks.values())
    assert report["ik_rules"] == module.banks["ik"].n_rules
    if partition == "grid":
        assert report["n_mfs"] == [3, 2, 2] and report["ik_n_mfs"] == module.banks["ik"].config()["n_mfs"]


@pytest.mark.parametrize("value", [1, [2, 1, 2], "three"])
def test_bad_ik_mf_counts_are_refused(value, tmp_path):
    from anfis_torch.training.module import HybridANFISModule

    with pytest.raises(ValueError, match="expected model.ik_n_mfs null, an integer >= 2 or a list of them"):
        HybridANFISModule(ik_n_mfs=value)


def test_clustered_banks_survive_checkpoints_and_the_planner_file(tmp_path):
    cfg = compose_train(["model.partition=subclust", f"run_dir={tmp_path}", f"data.cache_dir={tmp_path}"])
    module = instantiate(cfg.model)
    data = _data(1)
    module.build(LAYOUT)
    module.init_from_data({k: x for k, (x, _) in data.items()}, {k: y for k, (_, y) in data.items()})
    counts = {k: b.rules.active.sum(1).tolist() for k, b in module.banks.items()}
    # a Lightning checkpoint rebuilds the exact structure (rule counts per system included)
    ckpt = {"state_dict": module.state_dict()}
    module.on_save_checkpoint(ckpt)
    again = instantiate(cfg.model)
    again.on_load_checkpoint(ckpt)
    again.load_state_dict(ckpt["state_dict"])
    x = data["ik"][0][:7]
    for k, b in again.banks.items():
        assert b.rules.active.sum(1).tolist() == counts[k]
    torch.testing.assert_close(again.banks["ik"](x), module.banks["ik"](x), rtol=0, atol=0)
    # the bank checkpoint that anfis-fis export reads
    save_banks(module.banks, {k: {"systems": v[2], "inputs": ["x", "y", "z"]} for k, v in LAYOUT.items()},
               tmp_path / "banks.pt")
    banks, _ = load_banks_checkpoint(tmp_path / "banks.pt")
    torch.testing.assert_close(banks["pp_x_pos"](x[:, :9]), module.banks["pp_x_pos"](x[:, :9]), rtol=0, atol=0)
    # the planner stacks six PP banks of different rule counts; its files equal the eager planner
    pp = [module.banks[k] for k in PP_BANKS]  # in PP_KEYS order
    assert len({b.n_rules for b in pp}) > 1
    planner = ANFISPlanner(pp, module.banks["ik"], True, torch.zeros(3, 3), torch.full((3, 3), 0.05),
                           pp_frame="centroid", normal_bank=module.banks["normal"])
    frozen = export_planner(planner, tmp_path / "planner.pt")
    program = export_planner_pt2(planner, tmp_path / "planner.pt2")
    p = torch.rand(5, 3, 3, dtype=torch.float64) * 0.05
    for axis, sense in ((0, 1), (2, -1)):
        want = planner(p, axis, sense)
        got = frozen(p, axis, sense)
        torch.testing.assert_close(got[0], want[0], rtol=0, atol=1e-15)
        torch.testing.assert_close(got[1], want[1], rtol=0, atol=1e-15)
        torch.testing.assert_close(frozen.normals(p), planner.normals(p), rtol=0, atol=1e-15)
    assert program is not None


@pytest.mark.parametrize("overrides, match", [
    (["model.partition=cluster"], "expected model.partition 'grid', 'subclust' or 'fcm', got 'cluster'"),
    (["model.partition=fcm"], "expected model.n_rules for model.partition=fcm"),
    (["model.partition=subclust", "model.n_rules=0"], "expected model.n_rules an integer >= 1 or null, got 0"),
    (["model.n_mfs=[3,1,2]"], r"expected model.n_mfs an integer >= 2 \(or a list of them"),
])
def test_bad_rule_base_settings_are_named(overrides, match, tmp_path):
    cfg = compose_train(overrides + [f"run_dir={tmp_path}", f"data.cache_dir={tmp_path}"])
    from anfis_torch.training.pipeline import _make

    with pytest.raises(ValueError, match=match):
        _make(cfg.model)


def test_grid_counts_must_match_the_inputs(tmp_path):
    module = instantiate(compose_train(["model.n_mfs=[3,2]", f"run_dir={tmp_path}"]).model)
    with pytest.raises(ValueError, match="expected 3 MF counts"):
        module.build(LAYOUT)
