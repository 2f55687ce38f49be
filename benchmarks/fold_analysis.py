"""What bounds a trained fold's stops and drops: its learned planner with other stop thresholds
and other contact normals (analysis: docs/folds.md, "What bounds the stops and the drops").

    python benchmarks/fold_analysis.py RUN_DIR [--squeeze] [--grid small|none] [--oracle-normals] [--turn OBJECT ...]
                                       [--normal-step]

RUN_DIR is one fold of ``python train.py -m experiment=folds`` (its ``banks.pt``, ``report.json``
and ``.hydra/config.yaml``), loaded back as it was evaluated (:func:`anfis_torch.training.load_run`).
Printed, in one run:

* **stops**: the learned planner's checks over a grid of four thresholds (IK-residual tolerance,
  fingertip cap, joint margin, the friction check's μ), each setting scored by stop agreement
  (within the evaluation's ``stop_tol_deg``) on the fold's validation runs (the training
  objects') and on the held-out object's runs; the run's own choice, the best on validation
  (what a selection may use) and the best on the held-out object (an oracle: no selection may
  use it; it bounds what thresholds can do);
* **normals**: the mean angle between the learned contact normals and the object's on the
  held-out data, per axis and finger, beside the fingertip-only guess (away from the
  fingertips' centroid);
* ``--turn [OBJECT ...]``: how far the learned planner turns the fingertips per step, grasp by
  grasp, about each axis: the PP bank's one-step turn on the data set's own states of the grasp's
  run against the analytical planner's (the bank's bias where it has the right state), and the
  closed loop's turn against the analytical run's after the steps both take (what the rotation
  error of the report adds up), for the held-out object and the training objects named (their
  evaluation grasps: seen in training or validation); then whether any fingertip-only model
  could know the turn: least-squares fits of the per-step turn on the fingertips (their three
  distances; the nine coordinates about their centroid; those and their products), fitted on
  the fold's training objects, each grasp's mean predicted turn over its run's true one, on
  the training grasps and the held-out ones;
* ``--oracle-normals``: the stop agreement with the learned planner's checks judged about the
  analytical run's contact normals at the same step (the object's own: an oracle no fingertip-only
  planner has) beside its learned ones, with the run's thresholds, the analytical planner's cap,
  and that cap without the IK-residual stop; and the stop reasons of the runs that still disagree;
* ``--normal-step``: what the step needs of the object. The analytical rolling step about the
  data set's contact normals alone (:meth:`~anfis_torch.planning.AnalyticalPlanner.step_about_normals`:
  no shape, no pose) against the data set's own next fingertips (median, 99th percentile and
  largest distance, over a sample of every object's steps); on the held-out object, per axis,
  the one-step fingertip turn over the data's (the mean and the range over its runs) of the PP
  bank, of the rolling step about the learned normals and about the object's own; and for the
  sphere's start grasps, balls of other sizes through the same fingertips (centres moved along
  the fingertip triangle's normal): the turn their steps need, over the sphere's;
* ``--squeeze``: MuJoCo physics of the learned plans (the run's physics settings and frictions)
  with the squeeze along the learned normals, away from the centroid, and halfway between
  (about 20 s per direction): grasps dropped, ratios, off-axis.

Nothing here feeds back into training: the pipeline's choices are the run's.
"""

from __future__ import annotations

import anfis_torch  # noqa: F401  (first: sets the OpenMP wait policy before torch loads)

import argparse
import dataclasses
import functools
import itertools
import math
import time
from pathlib import Path

import torch
from omegaconf import OmegaConf

from anfis_torch.geometry import rotation_about_axis, tip_distances
from anfis_torch.hand import AllegroHand
from anfis_torch.planning import AnalyticalPlanner, AnalyticalSettings, Feasibility, frame_origin
from anfis_torch.training import load_run
from anfis_torch.training.physics import physics_check
from anfis_torch.training.pipeline import evaluation_grasps, held_out_runs
from anfis_torch.planning import StopReason
from anfis_torch.training.stops import first_refusal, free_rollout, stop_distances, validation_runs, validation_states

AXES = "XYZ"
GRIDS = {
    "full": {"residual_tol_mm": [1.0, 1.5, 2.0, 3.0, 5.0, math.inf], "cap_deg": [60, 65, 70, 75, 80, 85, 180],
             "joint_margin": [0.02, 0.05, 0.1, 0.15, 0.2], "object_mu": [0.7, 1.5, math.inf]},
    "small": {"residual_tol_mm": [1.0, 3.0], "cap_deg": [70, 80], "joint_margin": [0.02, 0.1], "object_mu": [0.7, math.inf]},
}


def _held_out_runs(run, max_angle, step):
    """(free-rollout states, analytical stop in steps) of the report's held-out runs, in the shape of
    :func:`~anfis_torch.training.stops.validation_states`."""
    grasps, _ = evaluation_grasps(run.data, int(run.cfg.evaluation.max_grasps))
    out = []
    for a in range(3):
        per_run = run.report["closed_loop"][AXES[a]]["per_run"]
        for sense in (1, -1):
            ref = torch.tensor([round(r["reference_stop_deg"] / step) for r in per_run if r["sense"] == sense])
            states = free_rollout(run.planner, _hand(), grasps[a][0], a, sense, int(round(max_angle[a] / step)))
            out.append((states, ref))
    return out


@functools.lru_cache(maxsize=1)
def _hand() -> AllegroHand:
    return AllegroHand(dtype=torch.float64)


def stops(run, grid: dict) -> None:
    settings = AnalyticalSettings()
    step = float(settings.step_deg)
    tol = float(run.cfg.evaluation.stop_tol_deg) / step + 1e-9
    max_angle = [float(run.cfg.evaluation.max_angle_deg[a]) for a in AXES]
    hand = _hand()
    held = _held_out_runs(run, max_angle, step)
    val = validation_states(run.planner, hand, validation_runs(run.data.val, max_angle, step))
    dtype = run.planner.input_lower.dtype

    def score(feas, runs):
        agree = [d <= tol for d in stop_distances(feas, runs)]
        return sum(agree) / max(1, len(agree)), len(agree)

    rows = []
    combos = list(itertools.product(*grid.values()))
    t0 = time.perf_counter()
    for k, (res, cap, margin, mu) in enumerate(combos):
        s = dataclasses.replace(settings, cap_deg=float(cap), joint_margin=float(margin), object_mu=float(mu))
        feas = Feasibility(hand, s, residual_tol=float(res) / 1000.0, dtype=dtype)
        (v, n_val), (h, n_held) = score(feas, val), score(feas, held)
        rows.append(((res, cap, margin, mu), v, h))
        if (k + 1) % max(1, len(combos) // 10) == 0:
            print(f"  stops: {k + 1} of {len(combos)} settings, {time.perf_counter() - t0:.0f} s", flush=True)
    now = score(run.planner.feasibility, held)[0]
    best_v = max(r[1] for r in rows)
    ties = [r for r in rows if r[1] == best_v]
    oracle = max(rows, key=lambda r: r[2])
    name = "residual mm, cap deg, joint margin rad, friction mu"
    print(f"stops ({len(combos)} settings of {name}; {n_val} validation runs, {n_held} held-out runs):")
    print(f"  the run's choice ({run.report['stop_calibration']['residual_tol_mm']} mm, "
          f"{run.report['stop_calibration']['cap_deg']} deg): held-out agreement {now:.0%}")
    print(f"  best on validation ({best_v:.0%}; {len(ties)} settings tie): held-out {min(r[2] for r in ties):.0%}"
          f"-{max(r[2] for r in ties):.0%}")
    print(f"  best on the held-out object itself (oracle, analysis only): {oracle[2]:.0%} at {oracle[0]}")


def _angle(a, b):
    a = a / a.norm(dim=-1, keepdim=True)
    b = b / b.norm(dim=-1, keepdim=True)
    return torch.rad2deg(torch.acos((a * b).sum(-1).clamp(-1.0, 1.0)))


def _away_from_centroid(p):
    """(..., F, 3) unit directions away from the fingertips' centroid (the planner's guess without a normal bank)."""
    d = p - frame_origin(p.reshape(-1, 3, 3), 1).reshape(p.shape[:-2] + (1, 3))
    return d / d.norm(dim=-1, keepdim=True)


def normals(run) -> None:
    t = run.data.test
    p = torch.as_tensor(t.p_k)
    n = torch.as_tensor(t.n_k).double()
    with torch.no_grad():
        learned = run.planner.normals(p.to(run.planner.input_lower.dtype)).double()
    print("normals on the held-out data, mean angle to the object's (f1 / f2 / f3):")
    for a in range(3):
        m = torch.as_tensor(t.axis == a)
        if not bool(m.any()):
            continue
        le, ce = _angle(learned[m], n[m]).mean(0), _angle(_away_from_centroid(p[m].double()), n[m]).mean(0)
        print(f"  {AXES[a]}: learned {' / '.join(f'{x:.1f}' for x in le.tolist())} deg, "
              f"away from the centroid {' / '.join(f'{x:.1f}' for x in ce.tolist())} deg")


def squeeze(run) -> None:
    hand = _hand()
    analytical = AnalyticalPlanner(hand)
    _, runs, sequences = held_out_runs(run.planner, hand, analytical, run.data, run.cfg.evaluation)
    cfg = OmegaConf.to_container(run.cfg.physics, resolve=True)
    print("squeeze direction of the learned plans in physics (dropped / ratio / off-axis deg per axis, each friction):")
    for name, w in (("learned normal", 0.0), ("away from the centroid", 1.0), ("halfway", 0.5)):
        mixed = {}
        for key, pair in runs.items():
            r = pair["anfis"]
            guess = _away_from_centroid(r.fed_back.double())
            nrm = (1.0 - w) * r.normals.double() + w * guess
            nrm = nrm / nrm.norm(dim=-1, keepdim=True)
            mixed[key] = {**pair, "anfis": dataclasses.replace(r, normals=nrm.to(r.normals.dtype))}
        t0 = time.perf_counter()
        phys, *_ = physics_check(cfg, mixed, sequences, hand, run.data.dataset, run.data.test_object)
        blocks = [("1.0", phys)] + list(phys.get("sliding_sweep", {}).items())
        cells = [f"mu {mu}: " + ", ".join(f"{ax} {b[ax]['anfis']['dropped']} / {b[ax]['anfis']['ratio']:.2f} / "
                                          f"{b[ax]['anfis']['off_axis_deg']:.1f}" for ax in AXES if ax in b)
                 for mu, b in blocks]
        print(f"  {name:<24} " + " | ".join(cells) + f"  ({time.perf_counter() - t0:.0f} s)", flush=True)


def _turn_features(p: torch.Tensor, kind: str) -> torch.Tensor:
    """(N, F, 3) fingertips -> (N, C) regressors of the per-step turn (:func:`turns`; cm, so the
    products stay of order one)."""
    r = (p - p.mean(1, keepdim=True)).reshape(len(p), 9) * 100.0
    one = torch.ones_like(r[:, :1])
    if kind == "distances":
        return torch.cat([tip_distances(p) * 100.0, one], 1)
    if kind == "coordinates":
        return torch.cat([r, one], 1)
    i, j = torch.triu_indices(9, 9)
    return torch.cat([r, r[:, i] * r[:, j], one], 1)


TURN_FEATURES = {"distances": "the 3 fingertip distances", "coordinates": "the 9 coordinates about the centroid",
                 "quadratic": "those 9 and their 45 products"}


def turns(run, objects) -> None:
    hand = _hand()
    analytical = AnalyticalPlanner(hand)
    ds = run.data.dataset
    planner = run.planner
    held = run.data.test_object
    print("fingertip turn per step, grasp by grasp (learned / analytical): one step of the PP bank on the data's own "
          "states | the closed loop after the steps both take:")
    for obj in [held, *objects]:
        run.data.test_object = obj
        try:
            _, runs, seqs = held_out_runs(planner, hand, analytical, run.data, run.cfg.evaluation)
        finally:
            run.data.test_object = held
        for a in range(3):
            cells = []
            for sense in (1, -1):
                pair = runs[f"{AXES[a]}{'+' if sense > 0 else '-'}"]
                learned, ref = pair["anfis"], pair["analytical"]
                for b, seq in enumerate(seqs[a]):
                    m = (ds.sequence == seq) & (ds.sense == sense)
                    n = int(min(learned.n_steps[b], ref.n_steps[b]))
                    if not m.any() or n == 0:
                        continue
                    pk, pn = torch.as_tensor(ds.p_k[m]), torch.as_tensor(ds.p_next[m])
                    nxt, *_ = planner.plan(pk.to(planner.input_lower.dtype), a, sense)
                    one = float(rotation_about_axis(pk, nxt.double(), a).sum() / rotation_about_axis(pk, pn, a).sum())
                    p0 = learned.tips[b, 0]
                    loop = float(rotation_about_axis(p0, learned.fed_back[b, n].double(), a)
                                 / rotation_about_axis(p0, ref.tips[b, n], a))
                    cells.append(f"{one:.2f}|{loop:.2f}")
            tag = "held out" if obj == held else "trained"
            print(f"  {obj} ({tag}) {AXES[a]}: " + " ".join(cells))
    print("could the fingertips tell the turn? least squares of the per-step turn, fitted on the training objects; "
          "range of each grasp's mean predicted turn over its true one:")
    test_id = ds.object_names.index(held)
    for a in range(3):
        for kind, words in TURN_FEATURES.items():
            ranges = {}
            for sense in (1, -1):
                m = (ds.axis == a) & (ds.sense == sense)
                p = torch.as_tensor(ds.p_k[m])
                t = rotation_about_axis(p, torch.as_tensor(ds.p_next[m]), a)
                x = _turn_features(p, kind)
                train = torch.as_tensor(ds.object[m] != test_id)
                xt = x[train]
                w = torch.linalg.solve(xt.T @ xt + 1e-6 * torch.eye(x.shape[1], dtype=x.dtype), xt.T @ t[train])
                pred = x @ w
                seq = torch.as_tensor(ds.sequence[m])
                for part, sel in (("training", train), ("held out", ~train)):
                    for s in seq[sel].unique().tolist():
                        g = sel & (seq == s)
                        ranges.setdefault(part, []).append(float(pred[g].sum() / t[g].sum()))
            print(f"  {AXES[a]}, {words}: training grasps {min(ranges['training']):.2f}-{max(ranges['training']):.2f}, "
                  f"held-out grasps {min(ranges['held out']):.2f}-{max(ranges['held out']):.2f}")


def _turn_ratios(turn, data_turn, run_of) -> str:
    """``mean (lo-hi)`` of ``turn`` over ``data_turn`` ((N,) each, in the step's sense), overall and per run
    (``run_of`` (N,) ids)."""
    per = [float(turn[run_of == r].sum() / data_turn[run_of == r].sum()) for r in run_of.unique().tolist()]
    return f"{float(turn.sum() / data_turn.sum()):.3f} ({min(per):.3f}-{max(per):.3f})"


def normal_step(run, samples: int = 3000, shifts_mm=(-20, -10, 10, 20)) -> None:
    hand = _hand()
    analytical = AnalyticalPlanner(hand)
    ds = run.data.dataset
    planner = run.planner
    dtype = planner.input_lower.dtype
    gen = torch.Generator().manual_seed(0)
    pick = torch.randperm(len(ds.p_k), generator=gen)[:samples].numpy()
    p, q, n = (torch.as_tensor(x[pick]) for x in (ds.p_k, ds.q_k, ds.n_k))
    nxt, _ = analytical.step_about_normals(p, q, n, torch.as_tensor(ds.axis[pick]), torch.as_tensor(ds.sense[pick]))
    err = (nxt - torch.as_tensor(ds.p_next[pick])).norm(dim=-1).amax(-1) * 1e6  # (N,) um
    step = (torch.as_tensor(ds.p_next[pick]) - p).norm(dim=-1).amax(-1) * 1e6
    # a contact on a fingertip's side has its normal square to the fingertip (the sphere end's points back from it)
    tip_rot = hand.tip_pose_f(q)[1]
    axis_dir = torch.matmul(tip_rot, hand.chain.tip)[..., 0]
    side = ((n * axis_dir).sum(-1) / axis_dir.norm(dim=-1)).amax(-1) > -1e-6  # (N,)
    print(f"the rolling step about the data's normals alone against the data's next fingertips ({len(pick)} steps of "
          f"every object; a step moves a fingertip {float(step.median()):.0f} um):")
    for words, m in (("the sphere ends touching", ~side), ("a fingertip's side touching (the step also needs where along "
                                                            "it, which the data set does not keep)", side)):
        if bool(m.any()):
            e = err[m]
            print(f"  {words}, {float(m.double().mean()):.0%} of the steps: median {float(e.median()):.2g} um, "
                  f"99th percentile {float(e.quantile(0.99)):.3g} um, largest {float(e.max()):.3g} um")
    test_id = ds.object_names.index(run.data.test_object)
    print(f"one-step fingertip turn over the data's on the held-out {run.data.test_object}, mean (range over its runs):")
    for a in range(3):
        m = (ds.object == test_id) & (ds.axis == a)
        if not m.any():
            continue
        p, q, n, pn = (torch.as_tensor(x[m]) for x in (ds.p_k, ds.q_k, ds.n_k, ds.p_next))
        sense = torch.as_tensor(ds.sense[m])
        run_of = torch.as_tensor(ds.sequence[m]) * 2 + (sense > 0)
        data_turn = rotation_about_axis(p, pn, a) * sense  # in the step's sense
        pp = torch.empty_like(pn)
        for s in (-1, 1):
            ms = sense == s
            pp[ms] = planner(p[ms].to(dtype), a, s)[0].double()
        learned_n = planner.normals(p.to(dtype)).double()
        about_learned, _ = analytical.step_about_normals(p, q, learned_n, a, sense)
        about_object, _ = analytical.step_about_normals(p, q, n, a, sense)
        print(f"  {AXES[a]} (data {float(data_turn.mean()):.3f} deg a step; learned normals "
              f"{float(_angle(learned_n, n).mean()):.1f} deg off): PP bank {_turn_ratios(rotation_about_axis(p, pp, a) * sense, data_turn, run_of)}, "
              f"rolling step about the learned normals {_turn_ratios(rotation_about_axis(p, about_learned, a) * sense, data_turn, run_of)}, "
              f"about the object's {_turn_ratios(rotation_about_axis(p, about_object, a) * sense, data_turn, run_of)}")
    if "sphere" not in ds.object_names:
        return
    sphere = ds.object_names.index("sphere")
    print("balls through the sphere's start grasps (the same fingertips and joints; centres moved along the fingertip "
          "triangle's normal): the turn of their step over the sphere's, mean (range over the grasps):")
    r = analytical.options.tip_radius
    for a in range(3):
        m = (ds.object == sphere) & (ds.axis == a) & (ds.step == 0) & (ds.sense == 1)
        if not m.any():
            continue
        p, q, n = (torch.as_tensor(x[m]) for x in (ds.p_k, ds.q_k, ds.n_k))
        # the sphere's centre c and the tips' distance rho from it, least squares of p_f = c + rho n_f
        a_mat = torch.cat([torch.eye(3, dtype=p.dtype).expand(p.shape[0], 3, 3, 3), n[..., None]], -1)  # (B, F, 3, 4)
        sol = torch.linalg.lstsq(a_mat.reshape(-1, 9, 4), p.reshape(-1, 9, 1)).solution[..., 0]  # (B, 4)
        centre = sol[:, :3]
        up = torch.linalg.cross(p[:, 1] - p[:, 0], p[:, 2] - p[:, 0], dim=-1)
        up = up / up.norm(dim=-1, keepdim=True)
        base = rotation_about_axis(p, analytical.step_about_normals(p, q, n, a, 1)[0], a)
        cells = []
        for shift in shifts_mm:
            o = centre + up * shift * 1e-3
            ball_n = p - o[:, None]
            radius = float(ball_n.norm(dim=-1).mean()) - r
            ball_n = ball_n / ball_n.norm(dim=-1, keepdim=True)
            t = rotation_about_axis(p, analytical.step_about_normals(p, q, ball_n, a, 1)[0], a) / base
            cells.append(f"{shift:+d} mm (radius {radius * 1e3:.0f} mm, normals {float(_angle(ball_n, n).mean()):.0f} deg "
                         f"apart) {float(t.mean()):.3f} ({float(t.min()):.3f}-{float(t.max()):.3f})")
        print(f"  {AXES[a]} (the sphere's radius {float((p - centre[:, None]).norm(dim=-1).mean() - r) * 1e3:.0f} mm): "
              + ", ".join(cells))


def oracle_normals(run) -> None:
    hand = _hand()
    analytical = AnalyticalPlanner(hand)
    settings = analytical.settings
    step = float(settings.step_deg)
    tol = float(run.cfg.evaluation.stop_tol_deg) / step + 1e-9
    planner = run.planner
    dtype = planner.input_lower.dtype
    _, runs, _ = held_out_runs(planner, hand, analytical, run.data, run.cfg.evaluation)
    grasps, _ = evaluation_grasps(run.data, int(run.cfg.evaluation.max_grasps))
    res_tol = float(run.report["stop_calibration"]["residual_tol_mm"]) / 1000.0
    variants = {
        "the run's thresholds": planner.feasibility,
        f"the analytical cap ({settings.cap_deg:g} deg)": Feasibility(hand, settings, residual_tol=res_tol, dtype=dtype),
        "that cap, no IK-residual stop": Feasibility(hand, settings, residual_tol=math.inf, dtype=dtype),
    }
    agree = {name: [0, 0] for name in variants}
    learned_agree = 0
    pairs: dict = {}
    total = 0
    for a in range(3):
        n = int(round(float(run.cfg.evaluation.max_angle_deg[AXES[a]]) / step))
        for sense in (1, -1):
            ref = runs[f"{AXES[a]}{'+' if sense > 0 else '-'}"]["analytical"]
            tips, joints, normals = free_rollout(planner, hand, grasps[a][0], a, sense, n)
            row = torch.arange(1, n + 1).clamp(max=ref.normals.shape[1] - 1)
            ref_n = ref.normals[:, row].to(dtype)  # the object's normal at the same step (the last past its stop)
            total += len(ref.n_steps)
            learned_agree += int(((first_refusal(planner.feasibility, tips, joints, normals) - ref.n_steps).abs()
                                  <= tol).sum())
            for name, feas in variants.items():
                steps = first_refusal(feas, tips, joints, ref_n)
                ok = (steps - ref.n_steps).abs() <= tol
                agree[name][0] += int(ok.sum())
                if name.startswith("the analytical cap"):
                    for i in torch.nonzero(~ok)[:, 0].tolist():
                        k = int(steps[i])
                        code = 0 if k >= n else int(feas(tips[i, k:k + 1], joints[i, k:k + 1], ref_n[i, k:k + 1])[0])
                        key = (StopReason(code).label if code else "max_angle", StopReason(int(ref.reason[i])).label)
                        pairs[key] = pairs.get(key, 0) + 1
    print(f"stops about the object's own normals (oracle, analysis only; {total} held-out runs): learned normals, "
          f"the run's thresholds {learned_agree / total:.0%}; object's normals: "
          + ", ".join(f"{name} {v[0] / total:.0%}" for name, v in agree.items()))
    print("  still disagreeing with the analytical cap (learned stop / analytical stop: runs): "
          + ", ".join(f"{k[0]} / {k[1]}: {v}" for k, v in sorted(pairs.items(), key=lambda x: -x[1])))


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("run_dir", type=Path)
    ap.add_argument("--grid", choices=sorted(GRIDS) + ["none"], default="full", help="the stop thresholds' grid (none: no stops section)")
    ap.add_argument("--squeeze", action="store_true", help="also the physics with three squeeze directions")
    ap.add_argument("--oracle-normals", action="store_true",
                    help="also the stops judged about the object's own contact normals (an oracle)")
    ap.add_argument("--turn", nargs="*", metavar="OBJECT", default=None,
                    help="also the fingertip turn per step, grasp by grasp, of the held-out object and of these training objects")
    ap.add_argument("--normal-step", action="store_true",
                    help="also the rolling step about contact normals alone: the data's, the learned, other balls'")
    args = ap.parse_args()
    torch.set_num_threads(1)
    run = load_run(args.run_dir)
    print(f"run {args.run_dir}: held out {run.report['split']['test_object']}")
    with torch.no_grad():
        normals(run)
        if args.grid != "none":
            stops(run, GRIDS[args.grid])
        if args.oracle_normals:
            oracle_normals(run)
        if args.turn is not None:
            turns(run, args.turn)
        if args.normal_step:
            normal_step(run)
        if args.squeeze:
            squeeze(run)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
