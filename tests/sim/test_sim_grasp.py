"""A grasp that holds: the squeeze gives a grasp force; the start grasps survive 2 s of gravity in every palm
orientation (all but one Z grasp, palm down)."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from anfis_torch.data.objects import DEFAULT_OBJECTS
from anfis_torch.sim import PALM_ORIENTATIONS, HandObjectScene, PhysicsSettings, StartGrasp, settle, squeeze_joints


def test_squeeze_moves_each_tip_into_the_object_along_its_normal(dataset, hand):
    rng = np.random.default_rng(0)
    q = dataset.seq_q0[:8]  # (T, F, J)
    n = rng.normal(size=(8, 3, 3))
    n /= np.linalg.norm(n, axis=-1, keepdims=True)
    depth = 0.002
    out = squeeze_joints(hand, q, n, depth)
    p0 = hand.fingertips_f(torch.from_numpy(q)).numpy()
    p1 = hand.fingertips_f(torch.from_numpy(out)).numpy()
    assert np.abs(p1 - (p0 - depth * n)).max() < 1e-6
    assert np.abs(out - q).max() < 0.5  # a nearby posture, not another branch
    for t in range(3):  # batched equals one grasp at a time
        assert np.allclose(squeeze_joints(hand, q[t], n[t], depth), out[t], atol=1e-12)
    assert np.array_equal(squeeze_joints(hand, q, n, 0.0), q)
    with pytest.raises(ValueError, match="expected q"):
        squeeze_joints(hand, q[:, :2], n[:, :2], depth)


def _held(dataset, hand, orientation: str, per_axis: int, axes=(0, 1, 2)) -> list[str]:
    """Every object, the first ``per_axis`` start grasps of each of ``axes``, 2 s under gravity: what failed."""
    failures = []
    for oid, spec in enumerate(DEFAULT_OBJECTS):
        scene = HandObjectScene(spec, PhysicsSettings(gravity=orientation))
        for axis in axes:
            for seq in np.nonzero((dataset.seq_object == oid) & (dataset.seq_axis == axis))[0][:per_axis]:
                s = settle(scene, hand, StartGrasp.from_dataset(dataset, seq), hold_s=2.0)
                ok = (s.contacts.all() and s.settle_drift_mm < 5.0 and s.object_speed < 1e-3 and s.hand_speed < 0.01)
                if not ok:
                    failures.append(f"{spec.name} seq {seq}: contacts {s.contacts}, drift {s.settle_drift_mm:.2f} mm, "
                                    f"object {s.object_speed:.2e} m/s, joints {s.hand_speed:.2e} rad/s")  # fmt: skip
    return failures


@pytest.mark.parametrize("orientation", sorted(PALM_ORIENTATIONS))
def test_held_grasp_survives_two_seconds_of_gravity(dataset, hand, orientation):
    """Every object, its first X and Y start grasps, every palm orientation the config allows: held, fingers still.

    Held: all three fingertips touch, the object centre within 5 mm of its start (the squeeze
    pushes it about 1 mm, its weight a little more), object and fingers at rest.
    """
    assert _held(dataset, hand, orientation, per_axis=1, axes=(0, 1)) == []


def _known_failures(orientation: str) -> list[str]:
    """The one start grasp that does not hold (docs/physics.md, "Z grasps"): the cylinder's first Z grasp, palm down."""
    return ["cylinder seq 25"] if orientation == "palm_down" else []


@pytest.mark.parametrize("orientation", sorted(PALM_ORIENTATIONS))
def test_first_z_grasps_hold_but_the_cylinder_palm_down(dataset, hand, orientation):
    """The first Z grasp of every object (contacts 50-65 deg round the object's side, docs/physics.md
    "Z grasps") holds in every palm orientation; the one exception of all 60 grasps x 6 orientations
    is the cylinder's first Z grasp palm down, which slides out there (the grasp sampler has no
    check against gravity): it must drop there and nowhere else."""
    failed = _held(dataset, hand, orientation, per_axis=1, axes=(2,))
    assert [f.split(":")[0] for f in failed] == _known_failures(orientation), failed


@pytest.mark.slow
@pytest.mark.parametrize("orientation", sorted(PALM_ORIENTATIONS))
def test_every_start_grasp_survives_two_seconds_of_gravity(dataset, hand, orientation):
    failed = _held(dataset, hand, orientation, per_axis=5)
    assert [f.split(":")[0] for f in failed] == _known_failures(orientation), failed


def test_without_a_squeeze_the_object_falls(dataset, hand):
    """Targets on the surface give no grasp force: palm down, every object drops out of its first grasp."""
    for oid, spec in enumerate(DEFAULT_OBJECTS):
        scene = HandObjectScene(spec, PhysicsSettings(gravity="palm_down"))
        seq = int(np.nonzero(dataset.seq_object == oid)[0][0])
        s = settle(scene, hand, StartGrasp.from_dataset(dataset, seq), squeeze_m=0.0, hold_s=0.5)
        assert s.settle_drift_mm > 50.0 and not s.contacts.any(), (spec.name, s.settle_drift_mm, s.contacts)
