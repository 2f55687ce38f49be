"""The analytical planner's physics stop: a run that loses the object in MuJoCo ends before it does."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from anfis_torch.data import PhysicsStopSettings
from anfis_torch.planning import StopReason
from anfis_torch.sim import PhysicsRollout, StartGrasp
from anfis_torch.sim.stop import held_steps, physics_stops

N = 16  # steps of the test runs


@pytest.fixture(scope="module")
def case(dataset):
    """The first sequence's start grasp, settled; a run that holds it (the start joints kept) and one that
    opens every finger by 0.6 rad from step 6 to step 12 (the object falls out)."""
    s = 0
    spec = dataset.object_spec(int(dataset.seq_object[s]))
    sim = PhysicsRollout(spec)
    settled = sim.settle(StartGrasp.from_dataset(dataset, s))
    q0 = dataset.seq_q0[s]
    q_open = q0.copy()
    q_open[:, 1:] -= 0.6  # every finger's flexion joints
    w = np.clip((np.arange(N + 1) - 6) / 6, 0, 1)[:, None, None]
    opening = (1 - w) * q0 + w * q_open  # (T+1, F, J)
    holding = np.repeat(q0[None], N + 1, 0)
    normals = np.repeat(settled.normals[None], N + 1, 0)
    return sim, settled, int(dataset.seq_axis[s]), holding, opening, normals


def _drops(sim, settled, q, normals, axis, k) -> tuple[bool, int]:
    res = sim.rotate(settled, q[: k + 1], 0.5 * np.arange(k + 1), axis, normals=normals[: k + 1])
    return bool(res.dropped), int(res.steps_run)


def test_a_run_that_loses_the_object_ends_margin_before_and_then_holds(case):
    sim, settled, axis, _, opening, normals = case
    dropped, at = _drops(sim, settled, opening, normals, axis, N)
    assert dropped and 6 < at < N  # the test run itself loses the object, after it starts opening
    settings = PhysicsStopSettings(margin_deg=1.0)
    k = held_steps(sim, settled, opening, normals, N, axis, 1, 0.5, settings)
    assert 0 < k <= at - 2  # at least the margin (2 steps) before the loss
    assert not _drops(sim, settled, opening, normals, axis, k)[0]  # the run it keeps holds the object
    # one round only: the first shortening is not executed again, so the run keeps nothing
    assert held_steps(sim, settled, opening, normals, N, axis, 1, 0.5, PhysicsStopSettings(margin_deg=1.0, rounds=1)) == 0


def test_a_run_that_holds_keeps_every_step(case):
    sim, settled, axis, holding, _, normals = case
    assert held_steps(sim, settled, holding, normals, N, axis, -1, 0.5, PhysicsStopSettings()) == N
    with pytest.raises(ValueError, match="sense"):
        held_steps(sim, settled, holding, normals, N, axis, 0, 0.5, PhysicsStopSettings())


def test_physics_stops_matches_one_run_at_a_time(case, dataset):
    """Runs sharing a grasp settle it once; the result is each run's :func:`held_steps` (the naive loop)."""
    sim, settled, axis, holding, opening, normals = case
    settings = PhysicsStopSettings(margin_deg=1.0)
    spec = dataset.object_spec(int(dataset.seq_object[0]))
    grasp = StartGrasp.from_dataset(dataset, 0)
    joints = torch.as_tensor(np.stack([opening, holding, opening]))
    nrm = torch.as_tensor(np.stack([normals] * 3))
    steps = torch.tensor([N, N, 0])
    kept = physics_stops([spec], [grasp], [0, 0, 0], joints, nrm, steps, [axis] * 3, [1, 1, 1], 0.5, settings)
    want = [held_steps(sim, settled, opening, normals, N, axis, 1, 0.5, settings), N, 0]
    assert kept.tolist() == want and kept.dtype == torch.int64
    # without normals (the rigid model's runs): the squeeze along the settled grasp's normals, turned
    plain = physics_stops([spec], [grasp], [0], joints[:1], None, steps[:1], [axis], [1], 0.5, settings)
    assert plain.tolist() == [held_steps(sim, settled, opening, None, N, axis, 1, 0.5, settings)]
    with pytest.raises(ValueError, match="B runs"):
        physics_stops([spec], [grasp], [0, 0], joints, nrm, steps, [axis] * 3, [1, 1, 1], 0.5, settings)
    with pytest.raises(ValueError, match="palm orientation"):
        physics_stops([spec], [grasp], [0], joints[:1], nrm[:1], steps[:1], [axis], [1], 0.5,
                      PhysicsStopSettings(gravity=("palm_sideways",)))


def test_every_palm_orientation_must_hold(case, dataset):
    """With two orientations a run keeps a part that holds in both: at most what palm up alone keeps,
    and executed palm down (gravity pulling the object out of the grasp) it holds as well."""
    from dataclasses import replace

    from anfis_torch.sim import PhysicsSettings

    _, _, axis, holding, opening, normals = case
    spec, grasp = dataset.object_spec(int(dataset.seq_object[0])), StartGrasp.from_dataset(dataset, 0)
    joints = torch.as_tensor(np.stack([opening, holding]))
    nrm = torch.as_tensor(np.stack([normals] * 2))

    def kept(gravity):
        return physics_stops([spec], [grasp], [0, 0], joints, nrm, torch.tensor([N, N]), [axis] * 2, [1, 1], 0.5,
                             PhysicsStopSettings(margin_deg=1.0, gravity=gravity)).tolist()

    up, both = kept(("palm_up",)), kept(("palm_up", "palm_down"))
    assert both[1] == N and 0 < both[0] <= up[0]
    down = PhysicsRollout(spec, replace(PhysicsSettings(), gravity="palm_down").with_contact(sliding=0.7))
    assert not _drops(down, down.settle(grasp), opening, normals, axis, both[0])[0]


def test_the_default_data_set_records_its_physics_stops(dataset):
    """The default data set's runs that the physics check shortened say so, with their samples cut
    where the run now ends; the settings are recorded."""
    reason = dataset.seq_reason
    hit = reason == int(StopReason.PHYSICS)
    assert hit.any(), "expected the default data set to have runs the physics check ended (measured: 3)"
    meta = dataset.metadata["settings"]["physics_stop"]
    assert meta["enabled"] and meta["sliding"] == PhysicsStopSettings().sliding
    assert dataset.metadata["timing_s"]["physics_stop"] > 0
    for s, c in zip(*np.nonzero(hit)):
        rows = (dataset.sequence == s) & (dataset.sense == (1, -1)[c])
        assert int(rows.sum()) == int(dataset.seq_steps[s, c])
        assert set(dataset.step[rows].tolist()) == set(range(int(dataset.seq_steps[s, c])))


@pytest.mark.parametrize("bad", [{"sliding": 0.0}, {"margin_deg": -1.0}, {"rounds": 0}, {"gravity": ()}])
def test_settings_refuse_nonsense(bad):
    with pytest.raises(ValueError, match="expected sliding > 0|expected at least one palm orientation"):
        PhysicsStopSettings(**bad)


def test_worker_processes_give_the_same_stops(case, dataset):
    """The grasps shared among two processes: the same steps kept, run for run, as in this one (every
    grasp is settled and simulated from its own state); bad worker counts are refused."""
    _, _, _, holding, opening, normals = case
    seqs = [int(np.flatnonzero(dataset.seq_object == o)[0]) for o in range(3)]  # a grasp of three objects
    specs = [dataset.object_spec(int(dataset.seq_object[s])) for s in seqs]
    grasps = [StartGrasp.from_dataset(dataset, s) for s in seqs]
    axes = [int(dataset.seq_axis[s]) for s in seqs]
    # each grasp: its own start joints held, and the same joints opening (the object falls out)
    joints, nrm, run_grasp, axis = [], [], [], []
    for g, s in enumerate(seqs):
        q0 = dataset.seq_q0[s]
        shift = opening - opening[:1]
        for q in (np.repeat(q0[None], N + 1, 0), q0[None] + shift):
            joints.append(q)
            nrm.append(normals)
            run_grasp.append(g)
            axis.append(axes[g])
    joints, nrm = torch.as_tensor(np.stack(joints)), torch.as_tensor(np.stack(nrm))
    steps = torch.full((len(run_grasp),), N)
    settings = PhysicsStopSettings(margin_deg=1.0)
    args = (specs, grasps, run_grasp, joints, nrm, steps, axis, [1, -1] * 3, 0.5, settings)
    one = physics_stops(*args, workers=1)
    assert one[1::2].lt(N).all() and one[0::2].eq(N).all()  # the opening runs are cut, the held ones not
    assert physics_stops(*args, workers=2).tolist() == one.tolist()
    for bad in (0, 1.5, True):
        with pytest.raises(ValueError, match="workers"):
            physics_stops(*args, workers=bad)


def test_a_failing_worker_raises_with_its_status(case, dataset, monkeypatch):
    import sys

    _, _, axis, holding, _, normals = case
    spec, grasp = dataset.object_spec(int(dataset.seq_object[0])), StartGrasp.from_dataset(dataset, 0)
    joints = torch.as_tensor(np.stack([holding] * 2))
    nrm = torch.as_tensor(np.stack([normals] * 2))
    monkeypatch.setattr(sys, "executable", "/bin/false")  # every worker exits 1 at once
    with pytest.raises(RuntimeError, match="worker to finish, got exit status 1"):
        physics_stops([spec, spec], [grasp, grasp], [0, 1], joints, nrm, torch.tensor([N, N]), [axis] * 2, [1, -1], 0.5,
                      PhysicsStopSettings(), workers=2)


def test_default_workers_take_the_free_cores_for_a_large_data_set(monkeypatch):
    import sys

    import anfis_torch.threads as threads
    from anfis_torch.sim.stop import PARALLEL_MIN_GRASPS, default_workers

    monkeypatch.setattr(threads, "free_cores", lambda: 2)
    assert default_workers(PARALLEL_MIN_GRASPS) == 2
    assert default_workers(PARALLEL_MIN_GRASPS - 1) == 1  # a worker's start costs more than a few grasps
    monkeypatch.setattr(threads, "free_cores", lambda: 1)  # a busy machine
    assert default_workers(1000) == 1
    monkeypatch.setattr(threads, "free_cores", lambda: 2)
    monkeypatch.setattr(sys, "executable", "")
    assert default_workers(1000) == 1
