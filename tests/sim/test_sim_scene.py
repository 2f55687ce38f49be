"""The MuJoCo scene: the project URDF in MuJoCo, its fingertips equal the project's FK; objects and contact settings."""

from __future__ import annotations

import math

import mujoco
import numpy as np
import pytest
import torch

from anfis_torch.data.objects import DEFAULT_OBJECTS
from anfis_torch.hand import TIP_RADIUS
from anfis_torch.sim import ContactSettings, HandObjectScene, PhysicsSettings, StartGrasp, contact_normals, hand_q16
from anfis_torch.sim.settings import PALM_ORIENTATIONS, gravity_vector


def test_fingertips_equal_project_fk(hand):
    """MuJoCo's tip bodies are the project's tip-sphere centres (FK), all four fingers, to 1e-6 m."""
    scene = HandObjectScene(None)
    rng = np.random.default_rng(0)
    lo, hi = hand.lower.numpy(), hand.upper.numpy()
    qs = np.concatenate([lo[None], hi[None], np.asarray(hand.home)[None], lo + (hi - lo) * rng.random((40, 16))])
    worst = 0.0
    for q in qs:
        scene.reset(q)
        ref = hand.fingertips_all(torch.from_numpy(q)).numpy()[0]  # (4, 3)
        worst = max(worst, float(np.abs(scene.fingertips_all() - ref).max()))
        assert np.allclose(scene.fingertips(), hand.fingertips(torch.from_numpy(q)).numpy()[0], atol=1e-6, rtol=0)
    assert worst < 1e-6, worst


def test_urdf_dynamics_replaced_and_fingertip_is_a_capsule_of_the_tip_radius():
    s = PhysicsSettings()
    scene = HandObjectScene(DEFAULT_OBJECTS[0], s)
    m = scene.model
    dof = scene.index.dof
    assert np.allclose(m.dof_damping[dof], s.joints.damping) and np.allclose(m.dof_frictionloss[dof], s.joints.frictionloss)
    assert np.allclose(m.dof_armature[dof], s.joints.armature)
    assert np.allclose(m.jnt_actfrcrange[np.arange(16)], np.stack([-np.array(s.actuators.torque_limit), s.actuators.torque_limit], 1))
    scene.reset(np.zeros(16), np.array(DEFAULT_OBJECTS[0].centre), np.eye(3))
    for k, g in enumerate(scene.index.tip_geom):
        assert m.geom_type[g] == mujoco.mjtGeom.mjGEOM_CAPSULE and m.geom_size[g, 0] == pytest.approx(TIP_RADIUS)
        # one end of the capsule's segment is the tip frame: its cap is the tip sphere of the FK
        axis = scene.data.geom_xmat[g].reshape(3, 3)[:, 2]
        ends = scene.data.geom_xpos[g] + np.array([[1.0], [-1.0]]) * m.geom_size[g, 1] * axis  # (2, 3)
        assert np.linalg.norm(ends - scene.data.xpos[scene.index.tip_body[k]], axis=1).min() < 1e-9
    # no box collision geom left on a distal link, and the hand never collides with itself
    hand_geoms = [i for i in range(m.ngeom) if i != scene.object_geom]
    assert all((m.geom_contype[i] & m.geom_conaffinity[j]) == 0 for i in hand_geoms for j in hand_geoms)
    for k, body in enumerate(m.geom_bodyid[scene.index.tip_geom]):
        kinds = {int(m.geom_type[i]) for i in range(m.ngeom) if m.geom_bodyid[i] == body and m.geom_contype[i] | m.geom_conaffinity[i]}
        assert kinds == {int(mujoco.mjtGeom.mjGEOM_CAPSULE)}


@pytest.mark.parametrize("spec", DEFAULT_OBJECTS, ids=lambda s: s.name)
def test_objects_have_their_geometry_and_mass(spec):
    scene = HandObjectScene(spec, PhysicsSettings(object_mass_kg=0.05))
    m = scene.model
    g = scene.object_geom
    assert m.body_mass[scene.object_body] == pytest.approx(0.05)
    size = {"sphere": spec.size[:1], "cylinder": spec.size[:2], "box": spec.size, "ellipsoid": spec.size}[spec.shape]
    assert np.allclose(m.geom_size[g, : len(size)], size)
    # the object's principal inertia is that of a uniform solid of the shape
    r = np.array(spec.size)
    if spec.shape == "sphere":
        expect = [0.4 * r[0] ** 2] * 3
    elif spec.shape == "cylinder":
        expect = [r[0] ** 2 / 4 + (2 * r[1]) ** 2 / 12] * 2 + [r[0] ** 2 / 2]
    else:  # box (half extents): (b^2 + c^2) / 3; ellipsoid (semi-axes): (b^2 + c^2) / 5
        sq = r**2
        expect = (sq.sum() - sq) / (3 if spec.shape == "box" else 5)
    assert np.allclose(np.sort(m.body_inertia[scene.object_body]), np.sort(np.array(expect) * 0.05), rtol=1e-6)


@pytest.mark.parametrize("oid", range(4), ids=[s.name for s in DEFAULT_OBJECTS])
def test_data_set_start_grasps_touch_the_object(dataset, hand, oid):
    """Placed where the data set puts it, each object touches all three tip spheres (no gap, no overlap)."""
    scene = HandObjectScene(DEFAULT_OBJECTS[oid])
    for seq in np.nonzero(dataset.seq_object == oid)[0]:
        g = StartGrasp.from_dataset(dataset, seq)
        scene.reset(hand_q16(hand, g.q), g.centre, g.rot)
        normals, gaps = contact_normals(scene)
        assert np.abs(gaps).max() < 1e-5, (seq, gaps)
        assert np.allclose(np.linalg.norm(normals, axis=1), 1.0)
        # the normal at a contact points from the object's surface to the tip centre
        tips = scene.fingertips()
        assert (np.einsum("fi,fi->f", normals, tips - g.centre) > 0).all()


def test_contact_and_gravity_settings_reach_the_model():
    scene = HandObjectScene(DEFAULT_OBJECTS[2])
    c = ContactSettings(condim=6, sliding=0.7, torsional=0.003, rolling=2e-4, cone="pyramidal", impratio=3.0)
    scene.set_contact(c)
    m = scene.model
    assert (m.geom_condim == 6).all() and np.allclose(m.geom_friction, [0.7, 0.003, 2e-4])
    assert m.opt.cone == mujoco.mjtCone.mjCONE_PYRAMIDAL and m.opt.impratio == 3.0
    for name, direction in PALM_ORIENTATIONS.items():
        g = gravity_vector(name)
        assert math.isclose(np.linalg.norm(g), 9.81) and np.allclose(np.asarray(g) / 9.81, direction)
    assert np.allclose(HandObjectScene(None, PhysicsSettings(gravity="fingers_up")).model.opt.gravity, [0, 0, -9.81])
    with pytest.raises(ValueError, match="palm orientation"):
        PhysicsSettings(gravity="upside")
    with pytest.raises(ValueError, match="condim"):
        ContactSettings(condim=1)
    with pytest.raises(ValueError, match="unknown"):
        PhysicsSettings.from_mapping({"contact": {"slidng": 1.0}})
