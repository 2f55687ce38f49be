"""Data set: generation (counts, determinism, p -> q function), IO, CSV, cleaning, split."""

from __future__ import annotations

import json
from dataclasses import replace
import zipfile

import numpy as np
import pytest
import torch

from anfis_torch.data import (
    DEFAULT_OBJECTS,
    Dataset,
    DatasetFormatError,
    GeneratorSettings,
    clean_outliers,
    generate_dataset,
    load_dataset,
    split_leave_one_object_out,
    variable_names,
)
from anfis_torch.hand import AllegroHand
from anfis_torch.planning import StopReason


@pytest.fixture(scope="module")
def hand() -> AllegroHand:
    return AllegroHand()


@pytest.fixture(scope="module")
def small(hand: AllegroHand) -> Dataset:
    settings = GeneratorSettings(objects=DEFAULT_OBJECTS[:2], sequences_per_axis=1)
    return generate_dataset(settings, seed=3, hand=hand)


@pytest.fixture(scope="module")
def full(default_dataset) -> Dataset:
    return default_dataset


def test_full_dataset_counts_and_stop_reasons(full: Dataset):
    c = full.counts()
    assert full.n_sequences == 60 and len(c["runs"]) == 120
    assert c["total"] == len(full) == sum(r["samples"] for r in c["runs"])
    assert len(full) > 4000  # realistic checks stop many runs before theta_max (the paper: ~9000)
    assert sum(c["per_object"].values()) == len(full)
    for r in c["runs"]:
        assert r["stop_reason"] != "accepted" and r["samples"] == r["steps"]
    # 5 sequences per object and axis
    for o in range(4):
        for a in range(3):
            assert int(((full.seq_object == o) & (full.seq_axis == a)).sum()) == 5
    assert full.metadata["counts"]["total"] == len(full)


def test_z_grasps_draw_their_own_spread(hand: AllegroHand):
    """Grasps for Z sequences map the same random numbers to spread_deg_z; X and Y grasps are unchanged."""
    from anfis_torch.data import GraspSamplerSettings, sample_grasps
    from anfis_torch.planning import AnalyticalPlanner

    planner, spec = AnalyticalPlanner(hand), DEFAULT_OBJECTS[0]
    axes = [0, 1, 2, 2]

    def draw(settings=GraspSamplerSettings(), axes=axes):
        return sample_grasps(hand, planner, spec, 4, torch.Generator().manual_seed(3), settings, axes=axes)

    plain, by_axis = draw(axes=None), draw()
    assert bool(by_axis.found.all())
    torch.testing.assert_close(by_axis.p[:2], plain.p[:2], rtol=0, atol=0)
    assert float((by_axis.p[2:] - plain.p[2:]).abs().max()) > 5e-3
    # the index contact's angle off the object's +z lies in the Z range (object frame)
    local = torch.matmul((by_axis.contact - by_axis.centre[:, None])[:, 0:1], by_axis.rot)[:, 0]  # (B, 3)
    off_z = torch.rad2deg(torch.atan2(local[:, 1], local[:, 2]))
    lo, hi = GraspSamplerSettings().spread_deg_z
    assert bool(((off_z[2:] > lo - 12) & (off_z[2:] < hi + 12)).all()), off_z  # (tilt and surface shape bend it)
    assert bool((off_z[:2] < GraspSamplerSettings().spread_deg[1] + 12).all()), off_z
    same = GraspSamplerSettings(spread_deg_z=GraspSamplerSettings().spread_deg)
    torch.testing.assert_close(draw(same).p, plain.p, rtol=0, atol=0)
    with pytest.raises(ValueError, match=r"expected axes of 4 values in \(0, 1, 2\), got \[0, 1, 3, 2\]"):
        draw(axes=[0, 1, 3, 2])


def test_grasps_without_a_feasible_candidate_draw_again(hand: AllegroHand):
    """A grasp with no feasible candidate draws ``candidates`` more, up to ``rounds``; the grasps
    the first round found stay as they were."""
    from anfis_torch.data import GraspSamplerSettings, sample_grasps
    from anfis_torch.planning import AnalyticalPlanner

    planner, spec = AnalyticalPlanner(hand), DEFAULT_OBJECTS[2]

    def draw(rounds):
        return sample_grasps(hand, planner, spec, 12, torch.Generator().manual_seed(5),
                             GraspSamplerSettings(candidates=1, rounds=rounds), axes=[2] * 12)

    one, many = draw(1), draw(8)
    assert 0 < int(one.found.sum()) < int(many.found.sum()), (one.found, many.found)
    torch.testing.assert_close(many.p[one.found], one.p[one.found], rtol=0, atol=0)


def test_samples_chain_and_match_kinematics(hand: AllegroHand, full: Dataset):
    for rows in full.runs()[:40]:
        assert np.array_equal(full.step[rows], np.arange(len(rows)))
        np.testing.assert_array_equal(full.p_next[rows[:-1]], full.p_k[rows[1:]])
        np.testing.assert_array_equal(full.q_next[rows[:-1]], full.q_k[rows[1:]])
        s = full.sequence[rows[0]]
        np.testing.assert_array_equal(full.p_k[rows[0]], full.seq_p0[s])
    tips = hand.fingertips_f(torch.from_numpy(full.q_k)).numpy()
    np.testing.assert_allclose(tips, full.p_k, atol=1e-12)
    np.testing.assert_allclose(full.angle, full.sense * full.step * 0.5)


def test_joints_are_a_function_of_the_fingertips(hand: AllegroHand, full: Dataset):
    # a cold IK from the rest posture reproduces the planner's warm-started joints
    res = hand.ik(torch.from_numpy(full.p_k))
    same = (res.q.numpy() - full.q_k).__abs__().max(-1) < 1e-4  # (N, F)
    assert same.mean() >= 0.99, f"expected >= 99 % of (sample, finger) equal, got {same.mean():.4f}"


def test_generation_is_deterministic(hand: AllegroHand):
    """One object, one grasp per axis: small enough to generate three times (about 4 s each)."""
    settings = GeneratorSettings(objects=DEFAULT_OBJECTS[:1], sequences_per_axis=1)
    first, again = (generate_dataset(settings, seed=3, hand=hand) for _ in range(2))
    for name in ("object", "sequence", "axis", "sense", "step", "p_k", "q_next", "seq_q0", "seq_reason"):
        np.testing.assert_array_equal(getattr(again, name), getattr(first, name))
    other = generate_dataset(settings, seed=4, hand=hand)
    assert not np.array_equal(other.seq_p0, first.seq_p0)


def test_save_load_roundtrip(tmp_path, small: Dataset):
    path = small.save(tmp_path / "d.npz")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["d.json", "d.npz"]  # no temp files left
    back = load_dataset(path)
    for name in ("object", "p_k", "p_next", "q_k", "q_next", "angle", "seq_p0", "seq_rot", "seq_reason"):
        np.testing.assert_array_equal(getattr(back, name), getattr(small, name))
    assert back.object_names == small.object_names
    assert back.metadata["seed"] == 3 and back.metadata["settings"]["sequences_per_axis"] == 1
    meta = json.loads((tmp_path / "d.json").read_text())
    assert meta["schema"] == "anfis-torch/allegro-rotations" and "versions" in meta and "counts" in meta


def test_load_errors(tmp_path, small: Dataset):
    path = small.save(tmp_path / "d.npz")
    raw = path.read_bytes()
    (tmp_path / "cut.npz").write_bytes(raw[: len(raw) // 2])
    with pytest.raises(DatasetFormatError, match="truncated or not an npz"):
        load_dataset(tmp_path / "cut.npz")
    np.savez(tmp_path / "foreign.npz", x=np.zeros(3))
    with pytest.raises(DatasetFormatError, match="expected schema anfis-torch/allegro-rotations@2, got no schema tag"):
        load_dataset(tmp_path / "foreign.npz")
    with np.load(path) as npz:
        arrays = {k: npz[k] for k in npz.files if k != "q_next"}
    np.savez(tmp_path / "missing.npz", **arrays)
    with pytest.raises(DatasetFormatError, match=r"missing \['q_next'\]"):
        load_dataset(tmp_path / "missing.npz")
    with pytest.raises(FileNotFoundError, match="expected a data set file"):
        load_dataset(tmp_path / "none.npz")
    assert zipfile.is_zipfile(path)


def test_csv_export(tmp_path, small: Dataset):
    path = small.to_csv(tmp_path / "d.csv")
    lines = path.read_text().splitlines()
    assert len(lines) == len(small) + 1
    header = lines[0].split(",")
    assert header[:7] == ["object_id", "object", "sequence", "axis", "sense", "step", "angle_deg"]
    assert len(header) == 7 + 42 and "q_next_f2_q4" in header and "p_k_f1_x" in header
    row = lines[1].split(",")
    assert row[1] == small.object_names[small.object[0]]
    np.testing.assert_allclose(float(row[header.index("p_k_f3_z")]), small.p_k[0, 2, 2], rtol=1e-9)


def _toy(values: np.ndarray) -> Dataset:
    """One run of len(values) samples whose p_k.f1.x is ``values``, everything else smooth."""
    n = len(values)
    t = np.linspace(0.0, 1.0, n)
    base = np.broadcast_to(t[:, None, None], (n, 3, 3)).copy()
    p_k = base.copy()
    p_k[:, 0, 0] = values
    qs = np.broadcast_to(t[:, None, None], (n, 3, 4)).copy()
    z = np.zeros(n, dtype=np.int64)
    return Dataset(
        object=z, sequence=z, axis=z, sense=z + 1, step=np.arange(n), angle=np.arange(n) * 0.5,
        p_k=p_k, p_next=base, q_k=qs, q_next=qs, n_k=np.broadcast_to([0.0, 0.0, 1.0], (n, 3, 3)).copy(),
        object_names=("toy",),
        seq_object=np.zeros(1, np.int64), seq_axis=np.zeros(1, np.int64), seq_p0=p_k[:1], seq_q0=qs[:1],
        seq_centre=np.zeros((1, 3)), seq_rot=np.eye(3)[None], seq_steps=np.array([[n, 0]]), seq_reason=np.array([[1, 1]]),
    )  # fmt: skip


def test_clean_outliers_interpolates_within_the_run():
    values = np.linspace(0.0, 1.0, 21)
    values[7] = 50.0  # spike
    values[20] = -40.0  # spike at the end of the run: hold the last good value
    cleaned, report = clean_outliers(_toy(values), scope="dataset", k=1.5)
    fixed = cleaned.p_k[:, 0, 0]
    assert fixed[7] == pytest.approx(0.35)  # midway between steps 6 and 8
    assert fixed[20] == pytest.approx(0.95)
    assert report.replaced["p_k.f1.x"] == 2 and report.total == 2 and report.rows_changed == 2
    assert report.per_object == {"toy": 2}
    np.testing.assert_array_equal(np.delete(fixed, [7, 20]), np.delete(values, [7, 20]))
    assert cleaned.metadata["cleaning"]["total"] == 2
    clean_again, rep2 = clean_outliers(_toy(np.linspace(0.0, 1.0, 21)), scope="dataset")
    assert rep2.total == 0
    assert len(variable_names()) == 42 and variable_names()[0] == "p_k.f1.x"


def test_clean_outliers_on_generated_data(small: Dataset):
    for scope in ("dataset", "run"):
        cleaned, report = clean_outliers(small, scope=scope)
        changed = (cleaned.p_k != small.p_k).sum() + (cleaned.p_next != small.p_next).sum()
        changed += (cleaned.q_k != small.q_k).sum() + (cleaned.q_next != small.q_next).sum()
        assert changed == report.total
        assert report.scope == scope
    with pytest.raises(ValueError, match="expected scope"):
        clean_outliers(small, scope="object")


def test_leave_one_object_out_split(full: Dataset):
    train, test = split_leave_one_object_out(full, "box")
    box = full.object_names.index("box")
    assert len(train) + len(test) == len(full)
    assert set(np.unique(test.object)) == {box} and box not in set(np.unique(train.object))
    assert test.metadata["split"]["test_object"] == "box"
    t2, _ = split_leave_one_object_out(full, box)
    assert len(t2) == len(train)
    with pytest.raises(KeyError, match="expected an object in"):
        split_leave_one_object_out(full, "teapot")


def test_initial_grasps(full: Dataset):
    g = full.initial_grasps("egg")
    assert g.p0.shape == (15, 3, 3) and g.q0.shape == (15, 3, 4)
    assert sorted(np.bincount(g.axis).tolist()) == [5, 5, 5]
    assert set(StopReason(int(r)) for r in g.reason.ravel()) <= set(StopReason) - {StopReason.ACCEPTED}
    egg = full.object_names.index("egg")
    rows = (full.object == egg) & (full.step == 0)
    assert rows.sum() == (g.steps > 0).sum()


def test_figures(tmp_path, small: Dataset):
    from anfis_torch.data.figures import make_figures

    paths = make_figures(small, tmp_path / "fig")
    assert {p.name for p in paths.values()} == {"boxplot_f1.png", "trajectories.png", "rotation_reached.md"}
    for p in paths.values():
        assert p.stat().st_size > 500
    assert paths["boxplot"].read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    text = paths["table"].read_text()
    assert "| sphere |" in text and "Stop reasons" in text
    with pytest.raises(ValueError, match="expected finger"):
        make_figures(small, tmp_path / "x", finger="ring")


def test_physics_stop_keeps_a_prefix_of_every_run(hand: AllegroHand):
    """With the physics stop every run is the start of the planner's own run: the same grasps, at
    most as many steps, the same samples where both have them; runs it shortened say ``physics``.
    At sliding 0.3 (slipperier than the default check's 0.7) it shortens most runs of the small
    data set, some to nothing. Off, no run ends there, and the cache names the two apart."""
    from anfis_torch.data import PhysicsStopSettings
    from anfis_torch.training.datamodule import dataset_cache_path

    def make(stop: PhysicsStopSettings) -> Dataset:
        settings = GeneratorSettings(objects=DEFAULT_OBJECTS[:2], sequences_per_axis=1, physics_stop=stop)
        return generate_dataset(settings, seed=3, hand=hand)

    on, off = make(PhysicsStopSettings(sliding=0.3)), make(PhysicsStopSettings(enabled=False))
    assert not (off.seq_reason == StopReason.PHYSICS).any()
    assert np.array_equal(off.seq_p0, on.seq_p0) and bool((on.seq_steps <= off.seq_steps).all())
    cut = on.seq_steps < off.seq_steps
    assert cut.sum() >= 4 and ((on.seq_steps > 0) & cut).any()  # measured: 10 of 12 runs, 6 of them to 0 steps
    assert bool((on.seq_reason[cut] == StopReason.PHYSICS).all())
    assert bool((on.seq_reason[~cut] == off.seq_reason[~cut]).all())
    key = lambda ds: {(int(s), int(n), int(k)): i for i, (s, n, k) in enumerate(zip(ds.sequence, ds.sense, ds.step))}
    on_rows, off_rows = key(on), key(off)
    assert set(on_rows) <= set(off_rows) and len(on_rows) == int(on.seq_steps.sum())
    i = np.array(list(on_rows.values()))
    j = np.array([off_rows[k] for k in on_rows])
    assert np.array_equal(on.q_next[i], off.q_next[j]) and np.array_equal(on.p_next[i], off.p_next[j])
    assert on.metadata["timing_s"]["physics_stop"] > 0 and off.metadata["timing_s"]["physics_stop"] == 0
    assert dataset_cache_path("c", 0, 1, "none") != dataset_cache_path("c", 0, 1, "none", physics_stop=False)


def test_the_data_cache_key_carries_the_generator_version(monkeypatch):
    """A cached data set made by older code (another GENERATOR_VERSION) is not read as this code's."""
    from anfis_torch.training import datamodule

    now = datamodule.dataset_cache_path("c", 0)
    monkeypatch.setattr(datamodule, "GENERATOR_VERSION", datamodule.GENERATOR_VERSION + 1)
    assert datamodule.dataset_cache_path("c", 0) != now


def test_object_family_candidates_are_seeded_and_in_range():
    """The extra objects' candidates: the family's shapes in turn, sizes and poses in its ranges,
    the same for a seed and other for another seed; bad settings are refused."""
    from anfis_torch.data import ObjectFamily, family_candidates

    fam = ObjectFamily(count=3, attempts=2)
    cands = family_candidates(fam, seed=0)
    assert [c.shape for c in cands] == ["ellipsoid", "cylinder", "box"] * 2
    assert [c.name for c in cands[:2]] == ["extra0_ellipsoid", "extra1_cylinder"]
    for c in cands:
        if c.shape == "cylinder":
            assert fam.radius[0] <= c.size[0] <= fam.radius[1] and fam.half_length[0] <= c.size[1] <= fam.half_length[1]
            assert c.rpy[0] == 90.0
        else:
            assert all(fam.semi_axes[0] <= s <= fam.semi_axes[1] for s in c.size)
        assert fam.centre_x[0] <= c.centre[0] <= fam.centre_x[1] and abs(c.rpy[2]) <= fam.yaw_deg
    assert family_candidates(fam, seed=0) == cands
    assert family_candidates(fam, seed=1) != cands
    assert family_candidates(ObjectFamily(), seed=0) == []
    with pytest.raises(ValueError, match="expected shapes from"):
        ObjectFamily(count=1, shapes=("teapot",))
    with pytest.raises(ValueError, match="expected count an integer"):
        ObjectFamily(count=-1)
    with pytest.raises(ValueError, match="0 < low <= high for radius"):
        ObjectFamily(count=1, radius=(0.03, 0.02))


def test_extra_objects_train_beside_the_named_ones(hand: AllegroHand, small: Dataset):
    """With a family the named objects' data are the same to the bit (their grasps do not depend on
    the extras), the extra object follows them with its own sequences and its spec in the metadata;
    it can never be the held-out object, and the family's names are its own."""
    from anfis_torch.data import ObjectFamily, family_candidates

    settings = GeneratorSettings(objects=DEFAULT_OBJECTS[:2], sequences_per_axis=1, family=ObjectFamily(count=1))
    ds = generate_dataset(settings, seed=3, hand=hand)
    assert ds.object_names[:2] == small.object_names and len(ds.object_names) == 3
    extra = ds.object_names[2]
    assert extra.startswith("extra") and extra in {c.name for c in family_candidates(settings.family, 3)}
    named = ds.object < 2
    assert np.array_equal(ds.q_next[named], small.q_next) and np.array_equal(ds.seq_p0[:6], small.seq_p0)
    assert int((ds.seq_object == 2).sum()) == 3 and (ds.object == 2).any()
    spec = ds.object_spec(extra)
    assert spec.name == extra and tuple(ds.metadata["extra_objects"][0]["size"]) == spec.size
    train, test = split_leave_one_object_out(ds, "sphere")
    assert 2 in set(np.unique(train.object))
    with pytest.raises(ValueError, match="expected a named object to hold out"):
        split_leave_one_object_out(ds, extra)
    with pytest.raises(ValueError, match="none starting with 'extra'"):
        GeneratorSettings(objects=(DEFAULT_OBJECTS[0], replace(DEFAULT_OBJECTS[1], name="extra_box")))
    with pytest.raises(RuntimeError, match="expected 1 extra objects with a feasible grasp"):
        tiny = ObjectFamily(count=1, attempts=1, semi_axes=(0.002, 0.003), shapes=("box",))
        generate_dataset(GeneratorSettings(objects=DEFAULT_OBJECTS[:1], sequences_per_axis=1, family=tiny), seed=3, hand=hand)
