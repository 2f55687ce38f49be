"""The learned planner: next fingertips from the current ones (ANFIS-PP), joints from those (ANFIS-IK),
contact normals (ANFIS-N), and where to stop (the analytical planner's checks on its predictions).

``ANFISPlanner(fingertips (B, F, 3), axis, sense) -> (fingertips_next (B, F, 3),
joints_next (B, F, J))`` with F = 3 (f1 index, f2 thumb, f3 middle), J = 4, palm
frame, metres and radians.

The six PP banks (axis X/Y/Z x sense -/+), 9 systems each, are stacked into one
ANFIS of ``6 * 9`` systems and evaluated together; the requested bank's outputs
are then picked by index.  At batch 1 the cost of a planner step is the number
of tensor ops, not arithmetic, so computing 54 tiny systems in one pass is
cheaper than selecting parameters first, and there is no Python loop and no
per-bank module in the forward.

For the same reason every bank runs in its inference form
(:class:`~.flat_bank.FlatBank`, about a dozen ops for any number of systems) on
the flattened fingertips: the PP frame (the fingertips minus their centroid or
the thumb) and the residual (``P_k+1 = P_k + PP``) are linear in the fingertips
and fold into the bank's one matrix product, so the PP bank returns the next
fingertips of all six banks.  The IK and N banks, which both read the next
fingertips, run as one stacked bank of ``12 + 9 + 9`` systems (the second N
copy gives the normals at the step's input, which the exported program returns)
from ``[next, input]``; :meth:`ANFISPlanner.forward` reads its joints from the
same call, so every entry point gives the same joints to the last bit.  The
checks run as few tensor ops (:func:`~.analytical.check_state` compares all
per-finger bounds at once; the friction check takes the meeting point from the
same eigendecomposition as the principal direction).
Backward steps (``backward="inverse"``, the default) invert the forward bank of the axis
instead of reading the backward bank: the step from ``x`` is the ``y`` with
``PP+(y) = x``, by fixed-point steps ``y <- y + (x - PP+(y))`` from ``2 x - PP+(x)`` (each
step shrinks the error by the forward step's Jacobian, ``|d PP+ / d p - I|``, measured about
0.05 on a default run's banks; :data:`INVERSE_ITERATIONS` = 3 of them leave under a
nanometre, 2 left 12 nm).  A forward step
and the backward step after it then return to the same fingertips, so out-and-back cycles
do not walk the grasp away (with the two banks the fingertips drifted 1-5 mm over five
10 deg cycles on the held-out objects, ``docs/folds.md``); the backward bank still gives
``backward="bank"``.
``tests/training/test_planner_step.py`` holds the step to the values it gave
before (golden cases) and the checks to a naive restatement;
``tests/training/test_flat_bank.py`` holds the inference form to the banks.
"""

from __future__ import annotations

from typing import List, Optional, Tuple

import torch
from torch import Tensor, nn

from ..geometry import AXES
from ..hand import AllegroHand, ChainParams, fk_pose
from ..model import ANFIS, stack_banks
from .flat_bank import FlatBank
from .analytical import AnalyticalSettings, PlannerOptions, PlannerTensors, check_state

__all__ = ["ANFISPlanner", "BACKWARD_MODES", "Feasibility", "INVERSE_ITERATIONS", "PP_FRAMES", "PP_KEYS", "frame_origin", "pp_key", "pp_origin"]
#: how a backward step is made: its own PP bank, or the inverse of the forward bank (module docstring)
BACKWARD_MODES = ("inverse", "bank")
#: fixed-point steps of the inverse backward step (from the first-order start ``2 x - PP+(x)``)
INVERSE_ITERATIONS = 3
#: frames the PP inputs can be expressed in (origin subtracted from every fingertip)
PP_FRAMES = ("palm", "centroid", "thumb")
#: PP bank order: key = 2 * axis + (sense > 0)
PP_KEYS = tuple(f"{a}{s}" for a in AXES for s in ("-", "+"))
N_FINGERS = 3
N_JOINTS = 4


def pp_key(axis: int, sense: int) -> int:
    """Index of the PP bank of ``axis`` (0, 1, 2 = X, Y, Z) and ``sense`` (-1, +1)."""
    if axis not in (0, 1, 2) or sense not in (-1, 1):
        raise ValueError(f"expected axis in (0, 1, 2) and sense in (-1, 1), got {axis} and {sense}")
    return 2 * axis + (1 if sense > 0 else 0)


def frame_origin(fingertips: Tensor, code: int) -> Tensor:
    """Origin of PP input frame ``PP_FRAMES[code]``: ``(B, F, 3) -> (B, 1, 3)`` (scriptable)."""
    if code == 1:
        return fingertips.mean(1, keepdim=True)
    if code == 2:
        return fingertips[:, 1:2]
    return torch.zeros_like(fingertips[:, :1])


def pp_origin(fingertips: Tensor, frame: str) -> Tensor:
    """Origin of the PP input frame: ``(B, F, 3) -> (B, 1, 3)``.

    ``palm``: the palm frame itself (zero); ``centroid``: the contact centroid (the
    pivot of the analytical planner's rotation by default); ``thumb``: the thumb
    tip (the paper's reference origin).
    """
    if frame not in PP_FRAMES:
        raise ValueError(f"expected pp_frame in {PP_FRAMES}, got {frame!r}")
    return frame_origin(fingertips, PP_FRAMES.index(frame))


class Feasibility(nn.Module):
    """The analytical planner's feasibility checks on the learned planner's predictions (scriptable).

    The checks are :func:`~.analytical.check_state` itself: joint margins of the predicted
    joints against the URDF limits; the "IK residual" as the distance between the
    predicted fingertip and the fingertip of the predicted joints (FK of the hand model,
    carried in the planner file), which grows where the PP leaves the workspace the IK
    learned; the friction cone and the fingertip cap about the *learned* contact normal;
    fingertip distances and the palm. The degeneration check needs the initial grasp and
    is left to the caller (the planner is stateless).

    Args:
        hand: the hand model (its planner-finger chains and limits); ``None`` disables the checks.
        settings: the analytical planner's settings (thresholds).
        residual_tol: largest accepted predicted-tip / FK-of-predicted-joints distance (m); the
            learned IK's own error (about 0.1-0.3 mm inside the workspace) lies below it.
        dtype: dtype of the buffers.
    """

    def __init__(self, hand: Optional[AllegroHand] = None, settings: Optional[AnalyticalSettings] = None,
                 residual_tol: float = 1e-3, dtype: torch.dtype = torch.float64) -> None:
        super().__init__()
        self.enabled = hand is not None
        s = settings or AnalyticalSettings()
        if hand is None:
            hand = AllegroHand(dtype=dtype)
        kw = dict(dtype=dtype)
        for name, t in zip(ChainParams._fields, hand.chain):
            self.register_buffer("chain_" + name, t.detach().to(**kw).clone())
        pad = torch.tensor(s.pad_axis, **kw)
        self.register_buffer("q_rest", hand.q_rest_f.detach().to(**kw).clone())
        self.register_buffer("lower", hand.lower_f.detach().to(**kw).clone())
        self.register_buffer("upper", hand.upper_f.detach().to(**kw).clone())
        self.register_buffer("pad", (pad / pad.norm())[:, None])
        self.register_buffer("palm_c", torch.tensor(s.palm_box[0], **kw))
        self.register_buffer("palm_h", torch.tensor(s.palm_box[1], **kw))
        o = s.options()
        self.step_rad = o.step_rad
        self.pivot_thumb = o.pivot_thumb
        self.ik_tol = float(residual_tol)
        self.joint_margin = o.joint_margin
        self.cos_cone = o.cos_cone
        self.cos_cap = o.cos_cap
        self.contact_tol = o.contact_tol
        self.force_closure = o.force_closure
        self.min_area_ratio = o.min_area_ratio
        self.min_dist = o.min_dist
        self.tip_radius = o.tip_radius

    def chain(self) -> ChainParams:
        return ChainParams(self.chain_rot, self.chain_rot_k, self.chain_rot_k2, self.chain_trans, self.chain_axis,
                           self.chain_tip, self.chain_mass, self.chain_com, self.chain_inertia, self.chain_suffix)

    def forward(self, p: Tensor, q: Tensor, normal: Tensor) -> Tensor:
        """StopReason codes (0: feasible) of predicted states.

        Args:
            p: (B, F, 3) predicted fingertips; q: (B, F, J) predicted joints;
            normal: (B, F, 3) unit outward contact normals there.

        Returns:
            (B,) int64 codes of :class:`~.analytical.StopReason`.
        """
        if not self.enabled:
            return torch.zeros(p.size(0), dtype=torch.int64, device=p.device)
        p_fk, tip_rot = fk_pose(q, self.chain())
        residual = torch.linalg.vector_norm(p_fk - p, dim=-1)  # (B, F)
        t = PlannerTensors(self.q_rest, self.lower, self.upper, self.pad, self.palm_c, self.palm_h)
        opt = PlannerOptions(self.step_rad, self.pivot_thumb, self.ik_tol, self.joint_margin, self.cos_cone,
                             self.cos_cap, self.contact_tol, self.force_closure, self.min_area_ratio, self.min_dist,
                             self.tip_radius)
        inward = -normal
        # no initial grasp (the planner is stateless) and no contact model: those two checks are skipped
        return check_state(p, q, tip_rot, residual, None, t, opt, inward, inward, None)


class ANFISPlanner(nn.Module):
    """PP -> IK in one TorchScript-able module.

    Args:
        pp_banks: six banks of 9 systems in :data:`PP_KEYS` order; system ``3 f + c``
            predicts coordinate ``c`` of finger ``f`` from finger ``f``'s fingertip.
        ik_bank: 12 systems; system ``4 f + j`` predicts joint ``j`` of finger ``f``.
        pp_residual: the PP systems predict the displacement ``P_k+1 - P_k`` (added
            back here) rather than ``P_k+1`` itself.
        pp_frame: frame of the PP inputs (:data:`PP_FRAMES`): fingertips relative to
            the palm origin, the contact centroid or the thumb tip.  A rigid rotation
            about an axis through the pivot moves each fingertip by ``(R - I)(p - o)``,
            linear in ``p - o``: in the pivot's frame one first-order Sugeno system
            per coordinate can represent it, independently of where the grasp is.
        input_lower, input_upper: ``(F, 3)`` fingertip range of the training data.
        normal_bank: 9 systems; system ``3 f + c`` predicts coordinate ``c`` of the object's
            outward contact normal at fingertip ``f`` from the fingertip in the PP frame.
            ``None``: the normals are estimated as pointing away from the fingertip centroid.
        feasibility: the checks of :meth:`plan` (default: none, every step feasible).
        backward: ``"inverse"``: a backward step inverts the axis's forward bank (exactly
            reversible; the module docstring); ``"bank"``: the backward bank's own prediction.

    Attributes ``input_lower`` / ``input_upper`` travel with the scripted file so a
    caller can tell when an input lies outside what the planner has seen
    (:meth:`in_range`).
    """

    def __init__(self, pp_banks: List[ANFIS], ik_bank: ANFIS, pp_residual: bool,
                 input_lower: Tensor, input_upper: Tensor, pp_frame: str = "palm",
                 normal_bank: Optional[ANFIS] = None, feasibility: Optional[Feasibility] = None,
                 backward: str = "inverse") -> None:
        super().__init__()
        if backward not in BACKWARD_MODES:
            raise ValueError(f"expected backward in {BACKWARD_MODES}, got {backward!r}")
        self.backward_inverse = backward == "inverse"
        self.inverse_iterations = INVERSE_ITERATIONS
        self.n_banks = len(PP_KEYS)
        if len(pp_banks) != len(PP_KEYS):
            raise ValueError(f"expected {len(PP_KEYS)} PP banks ({', '.join(PP_KEYS)}), got {len(pp_banks)}")
        for b in pp_banks:
            if b.n_systems != 9 or b.n_inputs != 3:
                raise ValueError(f"expected PP banks of 9 systems with 3 inputs, got S={b.n_systems}, D={b.n_inputs}")
        if ik_bank.n_systems != N_FINGERS * N_JOINTS or ik_bank.n_inputs != 3:
            raise ValueError(f"expected an IK bank of 12 systems with 3 inputs, got "
                             f"S={ik_bank.n_systems}, D={ik_bank.n_inputs}")
        for name, t in (("input_lower", input_lower), ("input_upper", input_upper)):
            if tuple(t.shape) != (N_FINGERS, 3):
                raise ValueError(f"expected {name} of shape (3, 3), got {tuple(t.shape)}")
        self.pp = stack_banks(pp_banks)
        self.ik = stack_banks([ik_bank])
        self.has_normals = normal_bank is not None
        if normal_bank is not None and (normal_bank.n_systems != 9 or normal_bank.n_inputs != 3):
            raise ValueError(f"expected a normal bank of 9 systems with 3 inputs, got "
                             f"S={normal_bank.n_systems}, D={normal_bank.n_inputs}")
        dt = self.pp.consequent.theta.dtype
        self.normal = stack_banks([normal_bank]) if normal_bank is not None else ANFIS(9, 3, 2, dtype=dt)
        # IK and N read the same next fingertips: one bank of 12 + 9 (+ 9) systems evaluates the joints
        # and the normals there (and the normals of a second set of fingertips: the export's input
        # normals) in one call; banks of two structures cannot be stacked and are called one by one
        self.ikn_stacked = self.has_normals and self.ik.structure() == self.normal.structure()
        self.feasibility = feasibility if feasibility is not None else Feasibility(None, dtype=dt)
        if pp_frame not in PP_FRAMES:
            raise ValueError(f"expected pp_frame in {PP_FRAMES}, got {pp_frame!r}")
        self.pp_residual = pp_residual
        self.pp_frame_code = PP_FRAMES.index(pp_frame)
        self.n_pp = 9
        dtype = self.pp.consequent.theta.dtype
        # finger of each PP and IK system (the ANFIS banks' own input rows, for callers of ``pp``/``ik``)
        self.register_buffer("pp_finger", torch.arange(len(PP_KEYS) * 9) % 9 // 3)  # (6 * 9,)
        self.register_buffer("ik_finger", torch.arange(N_FINGERS * N_JOINTS) // N_JOINTS)  # (12,)
        self.register_buffer("bank_index", torch.arange(len(PP_KEYS)))  # (6,) the PP banks, as index rows
        self.register_buffer("input_lower", input_lower.detach().to(dtype).clone())
        self.register_buffer("input_upper", input_upper.detach().to(dtype).clone())
        self.rebuild_inference_()

    @torch.jit.unused
    def rebuild_inference_(self) -> None:
        """(Re)build the banks' inference forms (:class:`~.flat_bank.FlatBank`) from their current
        parameters.  The constructor builds them; :func:`~anfis_torch.training.export.export_planner`
        and ``export_planner_pt2`` rebuild them before they check and write the planner, so a bank
        changed after construction reaches the file.

        Rows: the fingertips flattened ``x (B, F * 3)``, finger-major.  The PP bank reads them in the
        PP frame (``x - origin(x)``, linear in ``x``: folded into its product) and adds its residual
        (or the origin) the same way, so that its outputs are the next fingertips of all six banks;
        the IK and N banks read ``[next (B, 9), x (B, 9)]``: the joints and the normals at the next
        fingertips and the normals at the input, in one call where they stack.
        """
        dt = self.pp.consequent.theta.dtype
        dev = self.pp.consequent.theta.device
        coord = torch.arange(3)
        pp_finger, ik_finger = self.pp_finger.cpu(), self.ik_finger.cpu()
        n_finger = pp_finger[:9]
        width = 3 * N_FINGERS

        def cols(rows: Tensor) -> Tensor:  # (S,) feature block of each system -> (S, D) columns
            return 3 * rows[:, None] + coord

        eye = torch.eye(width, dtype=dt, device=dev)
        # x @ origin: each coordinate's frame origin (frame_origin is linear: its image of the basis rows)
        basis = eye.view(width, N_FINGERS, 3)  # row i: the fingertips of basis vector e_i
        origin = frame_origin(basis, self.pp_frame_code).expand(-1, N_FINGERS, -1).reshape(width, width)
        rel = eye - origin  # x @ rel: the fingertips in the PP frame
        # system 9 k + j gives coordinate j of the next fingertips: plus x_j (residual) or the origin
        through = (eye if self.pp_residual else origin).repeat(1, len(PP_KEYS))  # (9, 6 * 9)
        self.pp_flat = FlatBank(self.pp, cols(pp_finger), width, projection=rel, passthrough=through)
        self.ik_flat = FlatBank(self.ik, cols(ik_finger), width)
        self.normal_flat = FlatBank(self.normal, cols(n_finger), width, projection=rel)
        # [next, x] -> [next, next in the PP frame, x in the PP frame]: IK, N at next, N at x
        zero = torch.zeros_like(eye)
        ikn_rows = torch.cat([torch.cat([eye, rel, zero], 1), torch.cat([zero, zero, rel], 1)], 0)  # (18, 27)
        self.ikn_flat = FlatBank(stack_banks([self.ik, self.normal, self.normal]),
                                 cols(torch.cat([ik_finger, N_FINGERS + n_finger, 2 * N_FINGERS + n_finger])),
                                 3 * width, projection=ikn_rows) if self.ikn_stacked else self.ik_flat

    def forward(self, fingertips: Tensor, axis: int, sense: int) -> Tuple[Tensor, Tensor]:
        """``fingertips (B, F, 3), axis, sense -> (fingertips_next (B, F, 3), joints (B, F, J))``."""
        self._check_fingertips(fingertips)
        key = self._key(axis, sense)
        b = fingertips.size(0)
        x = fingertips.reshape(b, 9)
        nxt = self._next(x, key)  # (B, 9)
        return nxt.view(b, 3, 3), self._joints(nxt, x)

    def forward_bank(self, fingertips: Tensor, bank: Tensor) -> Tuple[Tensor, Tensor]:
        """:meth:`forward` with the PP bank as a tensor: ``bank`` () or (1,) int64,
        ``2 * axis + (sense > 0)`` (:func:`pp_key`).  The same ops as :meth:`forward`,
        with a gather for the bank, so that ``torch.export`` keeps it an input."""
        self._check_fingertips(fingertips)
        b = fingertips.size(0)
        x = fingertips.reshape(b, 9)
        nxt = self._next_bank(x, bank)
        return nxt.view(b, 3, 3), self._joints(nxt, x)

    def _key(self, axis: int, sense: int) -> int:
        if axis < 0 or axis > 2 or (sense != 1 and sense != -1):
            raise ValueError("expected axis in (0, 1, 2) and sense in (-1, 1), got "
                             + str(axis) + " and " + str(sense))
        return 2 * axis + (1 if sense > 0 else 0)

    def _check_fingertips(self, fingertips: Tensor) -> None:
        if fingertips.dim() != 3 or fingertips.size(1) != 3 or fingertips.size(2) != 3:
            raise ValueError("expected fingertips of shape (B, 3, 3), got " + str(list(fingertips.shape)))

    def _next(self, x: Tensor, key: int) -> Tensor:
        """The next fingertips of step ``key`` (:func:`pp_key`): ``x (B, 9) -> (B, 9)``."""
        out = self.pp_flat(x)  # (B, 6 * 9): every bank's next fingertips
        if key % 2 == 1 or not self.backward_inverse:
            return out.narrow(1, key * self.n_pp, self.n_pp)
        return self._inverse(x, out, self.bank_index.narrow(0, key + 1, 1))

    def _inverse(self, x: Tensor, out: Tensor, forward_bank: Tensor) -> Tensor:
        """The ``y`` with ``PP_forward_bank(y) = x``, from every bank's step of ``x`` ``out (B, 6 * 9)``
        (``forward_bank`` (1,) int64, a forward bank): ``x (B, 9) -> (B, 9)`` (module docstring)."""
        n, k = self.n_pp, self.n_banks
        y = 2.0 * x - out.view(-1, k, n).index_select(1, forward_bank).view(-1, n)
        for _ in range(self.inverse_iterations):
            y = y + (x - self.pp_flat(y).view(-1, k, n).index_select(1, forward_bank).view(-1, n))
        return y

    def _next_bank(self, x: Tensor, bank: Tensor) -> Tensor:
        """The next fingertips of PP bank ``bank`` (() or (1,) int64): ``x (B, 9) -> (B, 9)``; with the
        inverse backward step, the bank's sense picks the branch (``torch.cond``: the bank is a tensor)."""
        b, n, k = x.size(0), self.n_pp, self.n_banks
        out = self.pp_flat(x)
        if not self.backward_inverse:
            return out.view(b, k, n).index_select(1, bank.reshape(1)).view(b, n)
        # a forward step skips the inverse (torch.cond: one branch runs, in the exported program too);
        # the operands go in flat: with (B, ...) operands export kept its "B >= 2" tracing assumption
        # as a runtime assert, and the deploy loop calls batch 1
        return torch.cond((bank.reshape(()) % 2) == 1,
                          lambda xf, of, bk: of.view(-1, k, n).index_select(1, bk).reshape(-1),
                          lambda xf, of, bk: self._inverse(xf.view(-1, n), of.view(-1, k * n), bk | 1).reshape(-1),
                          (x.reshape(-1), out.reshape(-1), bank.reshape(1))).view(b, n)

    def _joints(self, nxt: Tensor, x: Tensor) -> Tensor:
        """The IK bank's joints: ``nxt (B, 9)``, the step's input ``x (B, 9)`` -> ``(B, F, J)``
        (from the stacked IK + N + N call where the banks stack: the joints of :meth:`plan`)."""
        b = nxt.size(0)
        if self.ikn_stacked:
            return self.ikn_flat(torch.cat([nxt, x], 1)).narrow(1, 0, 12).reshape(b, 3, 4)
        return self.ik_flat(nxt).reshape(b, 3, 4)

    def _unit(self, n: Tensor) -> Tensor:
        return n / torch.linalg.vector_norm(n, dim=-1, keepdim=True).clamp_min(1e-12)

    def _raw_normals(self, x: Tensor) -> Tensor:
        """``x (B, 9) -> (B, F, 3)`` outward normals, not yet unit."""
        b = x.size(0)
        if self.has_normals:
            return self.normal_flat(x).view(b, 3, 3)
        p = x.view(b, 3, 3)
        return p - frame_origin(p, 1)  # away from the fingertip centroid

    def _ik_normals(self, nxt: Tensor, x: Tensor) -> Tuple[Tensor, Tensor, Tensor]:
        """``nxt (B, 9), x (B, 9) -> (joints (B, F, J), unit normals (B, F, 3), unit normals at x
        (B, F, 3))``: the joints and :meth:`normals` of the next fingertips and the normals of the
        step's input, in one call of the stacked IK + N + N bank where they stack."""
        b = nxt.size(0)
        if self.ikn_stacked:
            out = self.ikn_flat(torch.cat([nxt, x], 1))  # (B, 12 + 9 + 9)
            n_next, n_in = self._unit(out.narrow(1, 12, 18).view(b, 2, 3, 3)).unbind(1)
            return out.narrow(1, 0, 12).reshape(b, 3, 4), n_next, n_in
        joints = self.ik_flat(nxt).reshape(b, 3, 4)
        return joints, self._unit(self._raw_normals(nxt)), self._unit(self._raw_normals(x))

    @torch.jit.export
    def normals(self, fingertips: Tensor) -> Tensor:
        """``(B, F, 3) -> (B, F, 3)`` unit outward contact normals of the held object, as learned
        (or pointing away from the fingertip centroid, without a normal bank)."""
        self._check_fingertips(fingertips)
        return self._unit(self._raw_normals(fingertips.reshape(fingertips.size(0), 9)))

    @torch.jit.export
    def plan(self, fingertips: Tensor, axis: int, sense: int) -> Tuple[Tensor, Tensor, Tensor, Tensor]:
        """One step and whether to take it.

        ``fingertips (B, F, 3), axis, sense -> (fingertips_next (B, F, 3), joints (B, F, J),
        normals_next (B, F, 3), reason (B,) int64)``: ``reason`` 0 where the step is feasible,
        else the :class:`~.analytical.StopReason` the analytical planner would stop with.
        The same values as :meth:`forward`, :meth:`normals` of its fingertips and
        :class:`Feasibility` on them, with the IK and N banks in one call.
        """
        self._check_fingertips(fingertips)
        key = self._key(axis, sense)
        b = fingertips.size(0)
        x = fingertips.reshape(b, 9)
        nxt = self._next(x, key)  # (B, 9)
        joints, normal, _ = self._ik_normals(nxt, x)
        p = nxt.view(b, 3, 3)
        return p, joints, normal, self.feasibility(p, joints, normal)

    def plan_bank(self, fingertips: Tensor, bank: Tensor) -> Tuple[Tensor, Tensor, Tensor, Tensor, Tensor]:
        """:meth:`plan` with the PP bank as a tensor (see :meth:`forward_bank`), and the normals of the
        input fingertips (:meth:`normals`; the same bank call): ``(fingertips_next, joints, normals_next,
        reason, normals (B, F, 3))``."""
        self._check_fingertips(fingertips)
        b = fingertips.size(0)
        x = fingertips.reshape(b, 9)
        nxt = self._next_bank(x, bank)
        joints, normal, normal_in = self._ik_normals(nxt, x)
        p = nxt.view(b, 3, 3)
        return p, joints, normal, self.feasibility(p, joints, normal), normal_in

    @torch.jit.export
    def in_range(self, fingertips: Tensor) -> Tensor:
        """``(B, F, 3) -> (B,)`` True where every coordinate lies inside the training range."""
        inside = (fingertips >= self.input_lower) & (fingertips <= self.input_upper)
        return inside.flatten(1).all(1)
