"""Grasped objects: simple shapes with a pose, and the tripod-grasp generator.

Each object is a sphere, cylinder, box or ellipsoid with a nominal pose in the
palm frame. :func:`sample_grasps` draws varied tripod grasps (object pose
jittered, contact directions varied): the index (f1) and middle (f3) contacts on
the +z side of the object, the thumb (f2) opposing them on the -z side. Each
contact is the surface point hit by a ray from the object centre; the tip-sphere
centre sits one fingertip radius outside it along the surface normal, and the
initial joints come from the hand's IK (cold start from the rest posture, so
they are the same function of the tips as in every later step).

Shapes: B batch of grasps, F fingers, J joints.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, fields
from typing import Sequence

import torch

from ..geometry import grasp_area, rpy_matrix
from ..hand import TIP_RADIUS, AllegroHand
from ..planning.analytical import AnalyticalPlanner, StopReason
from ..planning.contact import SHAPES as CONTACT_SHAPES
from ..planning.contact import Objects

__all__ = [
    "DEFAULT_EXTRA_OBJECTS",
    "DEFAULT_OBJECTS",
    "EXTRA_PREFIX",
    "GraspSamplerSettings",
    "Grasps",
    "ObjectFamily",
    "ObjectSpec",
    "family_candidates",
    "is_extra_object",
    "sample_grasps",
    "surface_point",
]

SHAPES = ("sphere", "cylinder", "box", "ellipsoid")


@dataclass(frozen=True)
class ObjectSpec:
    """A grasped object.

    Attributes:
        name: label in the data set.
        shape: one of ``sphere`` (size = (r,)), ``cylinder`` (size = (r, half length) along local z),
            ``box`` (size = half extents), ``ellipsoid`` (size = semi-axes).
        size: shape parameters in metres.
        centre: nominal centre in the palm frame (m).
        rpy: nominal orientation, roll-pitch-yaw in degrees (local -> palm).
    """

    name: str
    shape: str
    size: tuple[float, ...]
    centre: tuple[float, float, float]
    rpy: tuple[float, float, float] = (0.0, 0.0, 0.0)

    def __post_init__(self) -> None:
        n = {"sphere": 1, "cylinder": 2, "box": 3, "ellipsoid": 3}.get(self.shape)
        if n is None:
            raise ValueError(f"expected shape in {SHAPES}, got {self.shape!r}")
        if len(self.size) != n or min(self.size) <= 0:
            raise ValueError(f"expected {n} positive size values for a {self.shape}, got {self.size}")

    def to_dict(self) -> dict:
        return asdict(self)

    def objects(self, centre: torch.Tensor, rot: torch.Tensor) -> Objects:
        """B copies of this object at poses ``centre`` (B, 3), ``rot`` (B, 3, 3) (palm frame)."""
        b = centre.shape[0]
        size = torch.zeros(3, dtype=centre.dtype)
        size[: len(self.size)] = torch.tensor(self.size, dtype=centre.dtype)
        code = CONTACT_SHAPES.index(self.shape)
        return Objects(torch.full((b,), code, dtype=torch.int64), size.expand(b, 3).clone(), centre, rot)


#: The four objects of the data set (shape, size and pose differ, so the grasps differ).
DEFAULT_OBJECTS: tuple[ObjectSpec, ...] = (
    ObjectSpec("sphere", "sphere", (0.030,), (0.100, 0.020, 0.020)),
    ObjectSpec("cylinder", "cylinder", (0.024, 0.045), (0.098, 0.020, 0.022), (90.0, 0.0, 0.0)),
    ObjectSpec("box", "box", (0.022, 0.035, 0.026), (0.098, 0.020, 0.018), (0.0, 0.0, 10.0)),
    ObjectSpec("egg", "ellipsoid", (0.020, 0.032, 0.022), (0.095, 0.020, 0.018), (0.0, 0.0, 0.0)),
)


#: Extra training objects of the training's data set by default (``data.extra_objects``, the
#: generator command's ``--extra-objects``; :class:`ObjectFamily` itself defaults to none).
DEFAULT_EXTRA_OBJECTS = 6

#: Names of the procedural training objects start with this (``extra0_ellipsoid``, ...).
EXTRA_PREFIX = "extra"


def is_extra_object(name: str) -> bool:
    """Whether an object name is one of the procedural training objects' (:class:`ObjectFamily`)."""
    return name.startswith(EXTRA_PREFIX)


@dataclass(frozen=True)
class ObjectFamily:
    """Procedural training objects beside the four of the data set ([P]: our choice).

    A fingertip-only planner learns how far the fingertips must move for the object to turn
    0.5 deg; with rolling contacts that depends on the object's curvature where the tips touch
    it, and three training objects span too little of it: the held-out object's ratio lies
    outside theirs and the learned planner extrapolates (docs/folds.md, "Extra training
    objects").  These objects are drawn once, from a fixed generic family (random semi-axes,
    radii, half extents and poses of ellipsoids, cylinders and boxes; no sphere), never from the
    four named objects, and they only ever train: the held-out object is always one of the
    named ones.

    Attributes:
        count: how many extra objects (0: the four named objects alone, the paper's setting).
        shapes: the shapes drawn in turn.
        semi_axes: range of an ellipsoid's semi-axes and a box's half extents (m).
        radius: range of a cylinder's radius (m); half_length: of its half length (m).
        centre_x, centre_z: ranges of the nominal centre in the palm frame (m); y is ``centre_y``.
        yaw_deg: half-range of the nominal yaw (deg); cylinders lie along the palm's y (roll 90), as
            the named cylinder does.
        attempts: candidates drawn per object wanted; a candidate with no feasible start grasp
            for one of its sequences is passed over.  The generator keeps as many objects of each
            shape as the count allows (6: two of each).  A box lies with its longest half extent
            along the palm's y and its shortest along z, as the named box does: the Z grasps put
            the index and middle 50-65 deg round the object's side, and on a box narrower along y
            than that they meet its side faces, whose normals cannot balance the thumb's push
            (drawn in any orientation, 1 box in 8-10 had a feasible grasp for all 15 sequences; lying so, 5 in 10).
    """

    count: int = 0
    shapes: tuple[str, ...] = ("ellipsoid", "cylinder", "box")
    semi_axes: tuple[float, float] = (0.018, 0.034)
    radius: tuple[float, float] = (0.018, 0.030)
    half_length: tuple[float, float] = (0.035, 0.050)
    centre_x: tuple[float, float] = (0.094, 0.101)
    centre_y: float = 0.020
    centre_z: tuple[float, float] = (0.017, 0.022)
    yaw_deg: float = 12.0
    attempts: int = 8

    def __post_init__(self) -> None:
        object.__setattr__(self, "shapes", tuple(str(x) for x in self.shapes))
        if int(self.count) != self.count or self.count < 0 or int(self.attempts) != self.attempts or self.attempts < 1:
            raise ValueError(f"expected count an integer >= 0 and attempts an integer >= 1, got {self.count!r} and {self.attempts!r}")
        bad = [x for x in self.shapes if x not in SHAPES]
        if not self.shapes or bad:
            raise ValueError(f"expected shapes from {SHAPES}, got {self.shapes}")
        for name in ("semi_axes", "radius", "half_length", "centre_x", "centre_z"):
            lo, hi = getattr(self, name)
            if not 0 < lo <= hi:
                raise ValueError(f"expected 0 < low <= high for {name}, got {(lo, hi)}")


def family_candidates(family: ObjectFamily, seed: int) -> list[ObjectSpec]:
    """The ``family.count * family.attempts`` candidate objects of a family, in the order they are tried.

    Deterministic for ``seed``; candidate i has shape ``family.shapes[i % len(shapes)]`` and the name
    ``extra<i>_<shape>``.
    """
    gen = torch.Generator().manual_seed(int(seed) * 1_000_003 + 7_919)
    out = []

    def lerp(r: tuple[float, float], t: float) -> float:
        return r[0] + (r[1] - r[0]) * t

    for i in range(int(family.count) * int(family.attempts)):
        shape = family.shapes[i % len(family.shapes)]
        u = torch.rand(6, generator=gen, dtype=torch.float64).tolist()
        if shape == "sphere":
            size = (lerp(family.semi_axes, u[0]),)
        elif shape == "cylinder":
            size = (lerp(family.radius, u[0]), lerp(family.half_length, u[1]))
        elif shape == "box":  # longest along the palm's y, shortest along z, as the named box lies
            small, mid, big = sorted(lerp(family.semi_axes, t) for t in u[:3])
            size = (mid, big, small)
        else:
            size = tuple(lerp(family.semi_axes, t) for t in u[:3])
        centre = (lerp(family.centre_x, u[3]), float(family.centre_y), lerp(family.centre_z, u[4]))
        rpy = (90.0 if shape == "cylinder" else 0.0, 0.0, family.yaw_deg * (2.0 * u[5] - 1.0))
        out.append(ObjectSpec(f"{EXTRA_PREFIX}{i}_{shape}", shape, size, centre, rpy))
    return out


def surface_point(spec: ObjectSpec, direction: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Ray from the object centre to its surface, in the object frame.

    Args:
        spec: the object.
        direction: (B, F, 3) unit directions in the object frame.

    Returns:
        point: (B, F, 3) surface points, normal: (B, F, 3) outward unit normals (object frame).
    """
    d = direction
    size = torch.tensor(spec.size, dtype=d.dtype, device=d.device)
    big = torch.finfo(d.dtype).max
    if spec.shape == "sphere":
        return size[0] * d, d
    if spec.shape == "ellipsoid":
        t = 1.0 / ((d / size) ** 2).sum(-1, keepdim=True).sqrt()  # (B, F, 1)
        x = t * d
        n = x / size**2
        return x, n / n.norm(dim=-1, keepdim=True)
    if spec.shape == "box":
        t_axes = size / d.abs().clamp_min(1e-12)  # (B, F, 3)
        t, k = t_axes.min(-1)  # (B, F)
        n = torch.zeros_like(d).scatter_(-1, k[..., None], 1.0) * torch.sign(d)  # (B, F, 3)
        return t[..., None] * d, n
    # cylinder about local z
    radial = d[..., :2].norm(dim=-1)  # (B, F)
    t_side = torch.where(radial > 1e-12, size[0] / radial.clamp_min(1e-12), torch.full_like(radial, big))
    t_cap = torch.where(d[..., 2].abs() > 1e-12, size[1] / d[..., 2].abs().clamp_min(1e-12), torch.full_like(radial, big))
    side = t_side <= t_cap
    t = torch.minimum(t_side, t_cap)[..., None]
    x = t * d
    n_side = torch.cat([x[..., :2], torch.zeros_like(x[..., 2:])], -1)
    n_side = n_side / n_side.norm(dim=-1, keepdim=True).clamp_min(1e-12)
    n_cap = torch.cat([torch.zeros_like(x[..., :2]), torch.sign(d[..., 2:])], -1)
    return x, torch.where(side[..., None], n_side, n_cap)


@dataclass(frozen=True)
class GraspSamplerSettings:
    """Variation of the initial tripod grasps ([P]: our choice).

    Attributes:
        centre_jitter: half-range of the uniform object-centre offset per palm axis (m).
        rpy_jitter_deg: half-range of the uniform orientation offset per angle (deg).
        spread_deg: range of the angle of the index/middle contacts off the object's +z (deg).
        spread_deg_z: the same for the grasps of Z-axis sequences.  A pinch along Z spins every
            contact about its normal when the object turns about Z, and a contact that spins
            slides in torsion (docs/physics.md, "Why the object lags about Z"); contacts further
            round the object's side roll instead.  The analytical planner's Z plans in MuJoCo
            (5 grasps x 2 senses per object, mu = 1): object / commanded 0.71-0.92 with the
            X/Y spread, 0.93-1.00 with this one (docs/physics.md, "Z grasps").
        thumb_deg: range of the thumb contact's tilt from -z toward +y (deg).
        tilt_deg: half-range of each contact's tilt toward +x (deg).
        candidates: grasps drawn per requested grasp; the first feasible one is kept.
        rounds: how many times a grasp with no feasible candidate draws ``candidates`` more.
    """

    centre_jitter: float = 0.008
    rpy_jitter_deg: float = 8.0
    spread_deg: tuple[float, float] = (20.0, 34.0)
    spread_deg_z: tuple[float, float] = (50.0, 65.0)
    thumb_deg: tuple[float, float] = (0.0, 20.0)
    tilt_deg: float = 10.0
    candidates: int = 24
    rounds: int = 4


@dataclass(frozen=True)
class Grasps:
    """B initial tripod grasps.

    Attributes:
        p: (B, F, 3) tip-sphere centres; q: (B, F, J) joints (IK from the rest posture).
        contact: (B, F, 3) contact points on the object surface (palm frame).
        centre: (B, 3) object centres; rot: (B, 3, 3) object orientations (palm frame).
        found: (B,) bool, a feasible candidate was found (else the entries are the best failed one).
    """

    p: torch.Tensor
    q: torch.Tensor
    contact: torch.Tensor
    centre: torch.Tensor
    rot: torch.Tensor
    found: torch.Tensor


def _uniform(gen: torch.Generator, shape: tuple[int, ...], lo: float, hi: float, dtype) -> torch.Tensor:
    return lo + (hi - lo) * torch.rand(shape, generator=gen, dtype=dtype)


def sample_grasps(
    hand: AllegroHand,
    planner: AnalyticalPlanner,
    spec: ObjectSpec,
    n: int,
    generator: torch.Generator,
    settings: GraspSamplerSettings = GraspSamplerSettings(),
    axes: Sequence[int] | None = None,
) -> Grasps:
    """Draw ``n`` feasible tripod grasps of ``spec`` (deterministic for a generator state).

    A candidate is feasible when the IK reaches all three tip centres and the planner's
    checks pass at the grasp (joint margin, the friction cone of the object about the
    squeeze direction, the contacts on the fingertips' rubber, distances, palm).  Each
    grasp takes the first feasible of its ``settings.candidates``; grasps with none draw
    that many again (the generator continues), up to ``settings.rounds`` times, so the
    grasps found in the first round do not depend on the rest.

    Args:
        hand: hand model; planner: supplies the checks; spec: the object; n: grasps wanted;
        generator: CPU torch generator; settings: the variation.
        axes: ``(n,)`` the axis (0, 1, 2) each grasp is for: grasps for Z draw the index/middle
            spread from ``settings.spread_deg_z`` (the same random numbers, mapped to that range);
            default ``None``: every grasp from ``settings.spread_deg``.

    Returns:
        Grasps with B = n.
    """
    is_z = torch.zeros(n, dtype=torch.bool)
    if axes is not None:
        ax = torch.as_tensor(list(axes), dtype=torch.int64)
        if tuple(ax.shape) != (n,) or bool(((ax < 0) | (ax > 2)).any()):
            raise ValueError(f"expected axes of {n} values in (0, 1, 2), got {list(axes)}")
        is_z = ax == 2
    out = _draw_grasps(hand, planner, spec, is_z, generator, settings)
    for _ in range(settings.rounds - 1):
        missing = (~out.found).nonzero()[:, 0]
        if missing.numel() == 0:
            break
        more = _draw_grasps(hand, planner, spec, is_z[missing], generator, settings)
        take = missing[more.found]
        merged = {f.name: getattr(out, f.name).clone() for f in fields(Grasps)}
        for name, v in merged.items():
            v[take] = getattr(more, name)[more.found]
        out = Grasps(**merged)
    return out


def _draw_grasps(hand: AllegroHand, planner: AnalyticalPlanner, spec: ObjectSpec, is_z: torch.Tensor,
                 generator: torch.Generator, settings: GraspSamplerSettings) -> Grasps:
    """One round of :func:`sample_grasps`: ``settings.candidates`` per grasp, ``is_z (n,)`` the Z grasps."""
    dt = hand.dtype
    n = int(is_z.numel())
    c = settings.candidates
    m = n * c
    deg = math.pi / 180.0
    centre = torch.tensor(spec.centre, dtype=dt) + _uniform(generator, (m, 3), -1, 1, dt) * settings.centre_jitter
    rpy = (torch.tensor(spec.rpy, dtype=dt) + _uniform(generator, (m, 3), -1, 1, dt) * settings.rpy_jitter_deg) * deg
    rot = rpy_matrix(rpy)  # (M, 3, 3)
    u = _uniform(generator, (m,), 0.0, 1.0, dt)
    z = is_z.repeat_interleave(c)  # (M,): grasp i owns candidates i c .. i c + c - 1
    lo, hi = (torch.where(z, torch.tensor(vz, dtype=dt), torch.tensor(v, dtype=dt))
              for vz, v in zip(settings.spread_deg_z, settings.spread_deg))
    spread = (lo + (hi - lo) * u) * deg
    thumb = _uniform(generator, (m,), *settings.thumb_deg, dt) * deg
    tilt = _uniform(generator, (m, 3), -1, 1, dt) * settings.tilt_deg * deg
    # palm-frame contact directions: f1 index (+y, +z), f2 thumb (-z, toward +y), f3 middle (-y, +z)
    dirs = torch.stack(
        [
            torch.stack([torch.sin(tilt[:, 0]), torch.sin(spread), torch.cos(spread)], -1),
            torch.stack([torch.sin(tilt[:, 1]), torch.sin(thumb), -torch.cos(thumb)], -1),
            torch.stack([torch.sin(tilt[:, 2]), -torch.sin(spread), torch.cos(spread)], -1),
        ],
        1,
    )  # (M, F, 3)
    dirs = dirs / dirs.norm(dim=-1, keepdim=True)
    local = torch.matmul(dirs, rot)  # (M, F, 3) = R^T d in the object frame
    x_loc, n_loc = surface_point(spec, local / local.norm(dim=-1, keepdim=True))
    contact = centre[:, None] + torch.matmul(x_loc, rot.transpose(-1, -2))  # (M, F, 3)
    normal = torch.matmul(n_loc, rot.transpose(-1, -2))  # (M, F, 3) outward
    tips = contact + TIP_RADIUS * normal
    sol = hand.ik(tips)
    reason = planner.check(sol.p, sol.q, sol.residual, grasp_area(sol.p), spec.objects(centre, rot))
    u = sol.p.mean(1, keepdim=True) - sol.p
    u = u / u.norm(dim=-1, keepdim=True)
    ok = reason == StopReason.ACCEPTED  # (M,)
    if not planner.rolling:  # the rigid model's friction check is a pad proxy: check the object's cone here
        ok = ok & ((-normal * u).sum(-1) >= math.cos(math.atan(planner.settings.object_mu))).all(-1)
    ok_nc = ok.view(n, c)
    first = torch.argmax(ok_nc.to(torch.int64), dim=1)  # (n,) first feasible candidate
    pick = torch.arange(n) * c + first
    return Grasps(
        p=sol.p[pick], q=sol.q[pick], contact=contact[pick], centre=centre[pick], rot=rot[pick], found=ok_nc.any(1)
    )
