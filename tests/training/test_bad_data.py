"""Bad data and bad settings are refused on the way in, with a clear message and no planner file."""

from __future__ import annotations

import logging
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
import torch

from anfis_torch.data.dataset import Dataset, DatasetFormatError, DatasetValueError
from anfis_torch.training import cached_dataset, run
from anfis_torch.training.export import PlannerExportError, export_planner

from .conftest import compose_train


@pytest.fixture(scope="module")
def small(tmp_path_factory) -> tuple[Dataset, Path]:
    """The smoke run's data set (1 sequence per object and axis) and its cache file."""
    cache = tmp_path_factory.mktemp("cache")
    return cached_dataset(cache, seed=0, sequences_per_axis=1, clean="none")


def _run(tmp_path: Path, *overrides: str) -> None:
    run(compose_train(["experiment=smoke", f"run_dir={tmp_path / 'out'}", f"data.cache_dir={tmp_path / 'cache'}",
                       "logger=none", "figures=false", *overrides]))


def _nothing_written(tmp_path: Path) -> None:
    out = tmp_path / "out"
    assert not (out / "planner.pt").exists() and not (out / "banks.pt").exists()
    assert not (out / "checkpoints").exists() or not list((out / "checkpoints").iterdir())


def _with(ds: Dataset, name: str, rows, value: float) -> Dataset:
    arr = getattr(ds, name).copy()
    arr[rows] = value
    return replace(ds, **{name: arr}, metadata=dict(ds.metadata))


@pytest.mark.parametrize("name, value, message", [
    ("q_k", float("nan"), r"expected finite q_k, got NaN/inf in 3 samples \(first: sample 17"),
    ("p_next", float("nan"), r"expected finite p_next, got NaN/inf in 3 samples \(first: sample 17"),
    ("q_k", 1e6, r"expected q_k within the URDF joint limits \+- 0.05 rad, got 1e\+06 rad at sample 17 \(f1 joint 1"),
    ("p_k", 0.01, r"expected FK\(q_k\) = p_k within 0.1 mm, got .* mm at sample 17 \(f1\); 3 samples"),
])
def test_a_bad_data_file_is_refused_before_training(small, tmp_path, name, value, message):
    bad = _with(small[0], name, [17, 400, 900], value).save(tmp_path / "bad.npz")  # a valid checksum: the values are bad
    with pytest.raises(DatasetValueError, match=message):
        _run(tmp_path, f"data.path={bad}")
    _nothing_written(tmp_path)


def test_a_changed_file_fails_its_checksum(small, tmp_path):
    path = small[0].save(tmp_path / "d.npz")
    with np.load(path) as npz:
        arrays = {k: npz[k] for k in npz.files}
    arrays["q_k"][:100] = 1e6  # 100 rows changed, the stored checksum kept
    np.savez(tmp_path / "changed.npz", **arrays)
    with pytest.raises(DatasetFormatError, match="the file was changed after it was written"):
        Dataset.load(tmp_path / "changed.npz")


@pytest.mark.parametrize("damage", ["1e6 rows", "1e6 rows, new checksum", "truncated", "no checksum"])
def test_a_corrupt_cache_file_is_made_again_with_a_warning(small, tmp_path, caplog, monkeypatch, damage):
    """Each damage is named and the file made again, valid; the first case generates for real (the
    same data set again, 9 s), the others hand the generator's result over (the cache's path only)."""
    ds, path = small
    calls = []
    if damage != "1e6 rows":
        import anfis_torch.training.datamodule as dm

        monkeypatch.setattr(dm, "generate_dataset", lambda *a, **k: calls.append(1) or ds)
    cache = tmp_path / "cache"
    cache.mkdir()
    target = cache / path.name
    if damage == "truncated":
        raw = path.read_bytes()
        target.write_bytes(raw[: len(raw) // 3])
        why = "truncated or not an npz"
    elif damage == "1e6 rows, new checksum":
        _with(ds, "q_k", slice(0, 100), 1e6).save(target)
        why = "within the URDF joint limits"
    else:
        with np.load(path) as npz:
            arrays = {k: npz[k] for k in npz.files}
        if damage == "no checksum":
            del arrays["__checksum__"]
            why = "expected a checksum"
        else:
            arrays["q_k"][:100] = 1e6
            why = "changed after it was written"
        np.savez(target, **arrays)
    with caplog.at_level(logging.WARNING, logger="anfis_torch.training.datamodule"):
        again, got = cached_dataset(cache, seed=0, sequences_per_axis=1, clean="none")
    assert got == target
    assert any("the cached data set is unusable, making it again" in r.getMessage() and why in r.getMessage()
               for r in caplog.records), [r.getMessage() for r in caplog.records]
    assert Dataset.load(target, require_checksum=True).checksum() == ds.checksum() == again.checksum()
    assert len(calls) == (0 if damage == "1e6 rows" else 1)


def test_a_text_file_is_named_for_what_it_is(tmp_path):
    txt = tmp_path / "notes.csv"
    txt.write_text("object,sequence\nbox,1\n")
    with pytest.raises(DatasetFormatError) as err:
        Dataset.load(txt)
    assert "expected an anfis-torch data set (.npz, a zip archive" in str(err.value) and "b'obje'" in str(err.value)
    assert "pickle" not in str(err.value)
    (tmp_path / "x.npz").write_bytes(b"PK\x03\x04garbage")
    with pytest.raises(DatasetFormatError) as err:
        Dataset.load(tmp_path / "x.npz")
    assert "pickle" not in str(err.value)


@pytest.mark.parametrize("override, message", [
    ("trainer.max_epochs=0", r"expected trainer.max_epochs an integer >= 1, got 0"),
    ("trainer.max_epochs=-1", r"expected trainer.max_epochs an integer >= 1, got -1"),
    ("trainer.max_epochs=ten", r"expected trainer.max_epochs an integer >= 1, got 'ten'"),
    ("model.n_mfs=1", r"expected model.n_mfs an integer >= 2 .* got 1"),
    ("model.n_mfs=2.5", r"expected model.n_mfs an integer >= 2 .* got 2.5"),
    ("model.n_mfs=40", r"expected banks whose least squares fit in memory, got model.n_mfs = 40: 64000 rules"),
    ("model.mf=bell", r"expected model.mf one of \['gauss', 'gbell', 'trap', 'tri'\], got 'bell'"),
])
def test_bad_settings_are_refused_before_the_data_set_is_built(tmp_path, override, message):
    with pytest.raises(ValueError, match=message):
        _run(tmp_path, override)
    assert not (tmp_path / "cache").exists() or not list((tmp_path / "cache").iterdir())
    _nothing_written(tmp_path)


def test_a_planner_that_gives_nan_is_never_written(tmp_path):
    from anfis_torch import ANFIS
    from anfis_torch.planning import ANFISPlanner

    def bank(s):
        b = ANFIS(s, 3, 2, dtype=torch.float64)
        b.init_from_data(torch.rand(50, s, 3, dtype=torch.float64) * 0.1)
        return b

    pp, ik = [bank(9) for _ in range(6)], bank(12)  # random premises, zero consequents
    planner = ANFISPlanner(pp, ik, True, torch.zeros(3, 3), torch.full((3, 3), 0.1))
    probes = {(a, s): torch.rand(20, 3, 3, dtype=torch.float64) * 0.1 for a in range(3) for s in (-1, 1)}
    export_planner(planner, tmp_path / "ok.pt", probes=probes)
    assert (tmp_path / "ok.pt").exists()
    with torch.no_grad():
        planner.ik.consequent.theta[3, 0, 0] = float("nan")  # the planner's own (stacked) copy of the IK bank
    with pytest.raises(PlannerExportError, match="refusing to write the planner: expected finite parameters, got 1 NaN"):
        export_planner(planner, tmp_path / "planner.pt", probes=probes)
    with torch.no_grad():
        planner.ik.consequent.theta[3, 0, 0] = 0.0
        # Y+ (bank 3, which the Y- steps invert too): finite parameters, outputs that overflow
        planner.pp.consequent.theta[27:36].fill_(1e308)
    with pytest.raises(PlannerExportError, match="expected finite outputs, got NaN/inf for 20 of 20 inputs of axis Y sense"):
        export_planner(planner, tmp_path / "planner.pt", probes=probes)
    assert not (tmp_path / "planner.pt").exists() and not list(tmp_path.glob(".planner.pt*"))
