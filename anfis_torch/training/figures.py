"""Figures of a run (matplotlib, Agg canvas; files written atomically).

Each figure is drawn once (:func:`save_figure`): the same pixels go to the
PNG file and, through :func:`figure_image`, to TensorBoard.
"""

from __future__ import annotations

import io
from pathlib import Path
from typing import Dict, Mapping

import numpy as np
import torch
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

from ..model import ANFIS
from ..planning import ANFISPlanner
from .evaluation import IK_NAMES, PP_NAMES
from ..io import write_bytes

__all__ = ["save_figure", "figure_image", "plot_mf_banks", "plot_predicted_vs_expected", "plot_trajectories",
           "plot_joint_trajectories", "plot_physics_rotation", "plot_fold_physics"]

_DPI = 110


def save_figure(fig: Figure, path: Path) -> Figure:
    """Draw ``fig`` once at 110 dpi, write it to ``path`` (PNG, atomically) and keep the pixels on it."""
    from matplotlib.image import imsave

    fig.set_dpi(_DPI)
    canvas = FigureCanvasAgg(fig)
    canvas.draw()
    rgba = np.asarray(canvas.buffer_rgba()).copy()  # (H, W, 4) uint8
    buf = io.BytesIO()
    imsave(buf, rgba, format="png", dpi=_DPI)
    write_bytes(Path(path), buf.getvalue())
    fig._anfis_rgba = rgba  # type: ignore[attr-defined]
    return fig


def figure_image(fig: Figure) -> np.ndarray:
    """The pixels :func:`save_figure` drew, ``(H, W, 3)`` uint8, for ``SummaryWriter.add_image(..., dataformats="HWC")``."""
    rgba = getattr(fig, "_anfis_rgba", None)
    if rgba is None:
        raise ValueError("expected a figure drawn by save_figure, got one never drawn")
    return rgba[..., :3]


def plot_mf_banks(banks: Mapping[str, ANFIS], before: Mapping[str, ANFIS], path: Path,
                  descriptions: Mapping[str, Mapping] | None = None) -> Figure:
    """MFs of the first system of every bank over its input range: before (dashed) and after.

    In the banks' own input units (what their ``.fis`` files hold); ``descriptions``: the bank
    descriptions (input and system names, see :func:`anfis_torch.training.bank_descriptions`).
    """
    names = list(banks)
    fig = Figure(figsize=(11, 2.2 * len(names)), layout="constrained")
    axes = fig.subplots(len(names), 3, squeeze=False)
    for i, name in enumerate(names):
        for d in range(3):
            ax = axes[i][d]
            bank = banks[name]
            lo = float(bank.input_lower[0, d])
            hi = float(bank.input_upper[0, d])
            pad = 0.1 * (hi - lo)
            xs = torch.linspace(lo - pad, hi + pad, 200, dtype=bank.input_lower.dtype)
            x = bank.input_lower[0].repeat(200, 1).clone()
            x[:, d] = xs
            for model, style in ((before[name], "--"), (bank, "-")):
                with torch.no_grad():
                    mu = model.membership_grades(x)[:, 0, d]  # (B, M)
                for m in range(mu.shape[1]):
                    ax.plot(xs.numpy(), mu[:, m].numpy(), style, color=f"C{m}")
            desc = (descriptions or {}).get(name, {})
            system = desc.get("systems", ["system 0"])[0]
            label = desc.get("inputs", ["input1", "input2", "input3"])[d]
            ax.set_title(f"{name}: {system}, input {d + 1}", fontsize=8)
            ax.set_xlabel(label, fontsize=7)
            ax.tick_params(labelsize=7)
    fig.suptitle("membership functions: before (dashed) and after training")
    return save_figure(fig, path)


def plot_predicted_vs_expected(planner: ANFISPlanner, test, path_pp: Path, path_ik: Path):
    """Held-out object: PP next-fingertip and IK joint predictions against the data."""
    dtype = planner.input_lower.dtype
    p_k = torch.as_tensor(test.p_k).to(dtype)
    pred = torch.zeros(len(test), 3, 3, dtype=torch.float64)
    with torch.no_grad():
        for a in range(3):
            for s in (-1, 1):
                m = torch.as_tensor((test.axis == a) & (test.sense == s))
                if bool(m.any()):
                    pred[m] = planner(p_k[m], a, s)[0].double()
        ik = planner.ik(p_k.index_select(1, planner.ik_finger)).double().numpy()
    figs = []
    for path, y_pred, y_true, names, unit in (
        (path_pp, pred.reshape(-1, 9).numpy() * 1000, test.p_next.reshape(-1, 9) * 1000, PP_NAMES, "mm"),
        (path_ik, ik, test.q_k.reshape(-1, 12), IK_NAMES, "rad"),
    ):
        n = len(names)
        cols = 3 if n == 9 else 4
        fig = Figure(figsize=(3 * cols, 2.6 * (n // cols)), layout="constrained")
        axes = fig.subplots(n // cols, cols, squeeze=False).ravel()
        for j, ax in enumerate(axes):
            ax.scatter(y_true[:, j], y_pred[:, j], s=3, alpha=0.5)
            lims = [min(y_true[:, j].min(), y_pred[:, j].min()), max(y_true[:, j].max(), y_pred[:, j].max())]
            ax.plot(lims, lims, "k--", lw=0.8)
            ax.set_title(names[j], fontsize=8)
            ax.set_xlabel(f"expected ({unit})", fontsize=7)
            ax.set_ylabel(f"predicted ({unit})", fontsize=7)
            ax.tick_params(labelsize=7)
        fig.suptitle(f"{'ANFIS-PP next fingertip' if n == 9 else 'ANFIS-IK joints'}: held-out object")
        figs.append(save_figure(fig, path))
    return tuple(figs)


def _plot_rollouts(runs: Dict[str, dict], path: Path, series, what: str, labels: str) -> Figure:
    """One row per axis, one column per finger: ``series(run, f) -> (T+1, K)`` over the forward
    run of the first grasp (to where each planner stopped), ANFIS solid and analytical dashed."""
    trajs = {k[:-1]: v for k, v in runs.items() if k.endswith("+")}
    fig = Figure(figsize=(12, 3 * len(trajs)), layout="constrained")
    axes = fig.subplots(len(trajs), 3, squeeze=False)
    for i, (axis_name, pair) in enumerate(trajs.items()):
        for f in range(3):
            ax = axes[i][f]
            for label, style in (("anfis", "-"), ("analytical", "--")):
                run = pair[label]
                y = series(run, f)[: int(run.n_steps[0]) + 1]
                for k in range(y.shape[1]):
                    ax.plot(y[:, k], style, color=f"C{k}",
                            label=f"{labels.format(f=f + 1, k=k + 1, c='xyz'[k % 3])} {label}" if f == 0 else None)
            ax.set_title(f"rotation about {axis_name}: f{f + 1} {what}", fontsize=8)
            ax.set_xlabel("step", fontsize=7)
            ax.tick_params(labelsize=7)
        axes[i][0].legend(fontsize=6, ncol=2)
    return save_figure(fig, path)


def plot_trajectories(trajs: Dict[str, dict], path: Path) -> Figure:
    """Fingertip coordinates over the closed-loop rollout (like the paper's Figures 11-12)."""
    return _plot_rollouts(trajs, path, lambda tr, f: tr.tips[0, :, f].numpy() * 1000,
                          "fingertip (mm)", "{c}")


def plot_joint_trajectories(trajs: Dict[str, dict], path: Path) -> Figure:
    """Joints over the closed-loop rollout (like the paper's Figure 17)."""
    return _plot_rollouts(trajs, path, lambda tr, f: tr.joints[0, :, f].numpy(), "joints (rad)", "q{f}{k}")


_PLANNER_STYLE = {"anfis": ("C0", "-"), "analytical": ("C1", "--")}


def plot_fold_physics(rows, path: Path, bands: Mapping[str, tuple], top: float = 1.6) -> Figure:
    """The held-out object's rotation over the commanded one in every fold (MuJoCo), per friction.

    ``rows``: :func:`~.folds.summarize_folds`'s rows (one per held-out object and axis, with
    ``<planner>_ratio`` / ``_dropped`` and ``<planner>_ratio_mu<mu>`` / ``_dropped_mu<mu>``); ``bands``:
    the goal's band at the default contact and at the other frictions (:data:`~.folds.RATIO_BANDS`).
    One panel per friction (the default contact, then each ``physics.sliding_sweep`` value); per
    object and axis a marker per planner (analytical circle, ANFIS square) with the goal's band
    shaded; the number of dropped grasps in red above the pair (analytical / ANFIS); ratios
    outside ``[0, top]`` drawn at the edge as triangles.
    """
    from .folds import frictions

    mus = frictions(rows)
    panels = [("", "default contact", bands["default"])] + [
        (f"_mu{mu}", f"sliding friction {mu}", bands["other"]) for mu in mus]
    fig = Figure(figsize=(13, 2.9 * len(panels)), layout="constrained")
    axes = fig.subplots(len(panels), 1, squeeze=False)[:, 0]
    x = np.arange(len(rows))
    for ax, (suffix, title, (lo, hi)) in zip(axes, panels):
        ax.axhspan(lo, hi, color="0.9", label=f"goal {lo:g}-{hi:g}")
        ax.axhline(1.0, color="0.5", ls=":", lw=0.8)
        for planner, marker, color, dx in (("analytical", "o", "C1", -0.12), ("anfis", "s", "C0", 0.12)):
            ratio = np.array([r.get(f"{planner}_ratio{suffix}") for r in rows], dtype=float)  # None: nan
            inside = (ratio >= 0) & (ratio <= top)
            ax.plot(x[inside] + dx, ratio[inside], marker, color=color, ls="none", label=planner)
            for v, mk, edge in ((ratio > top, "^", top), (ratio < 0, "v", 0.0)):
                ax.plot(x[v] + dx, np.full(int(v.sum()), edge), mk, color=color, ls="none")
        for i, r in enumerate(rows):
            d = [r.get(f"{p}_dropped{suffix}") or 0 for p in ("analytical", "anfis")]
            if any(d):
                ax.text(i, top * 0.97, f"{d[0]} / {d[1]}", color="C3", ha="center", va="top", fontsize=7)
        ax.set_xticks(x, [f"{r['object']} {r['axis']}" for r in rows], fontsize=7)
        ax.set_ylim(-0.05, top * 1.02)
        ax.set_ylabel("object / commanded", fontsize=8)
        ax.tick_params(labelsize=7)
        ax.set_title(f"{title}: ratio per held-out object and axis (red: grasps dropped, analytical / ANFIS)",
                     fontsize=9)
        ax.legend(fontsize=7, loc="lower right", ncol=3)
    return save_figure(fig, path)


def plot_physics_rotation(plans, results, path: Path) -> Figure:
    """The held object's rotation about the commanded axis against the commanded angle (MuJoCo).

    One panel per axis; every start grasp one line per planner (ANFIS solid, analytical dashed);
    a cross where the object dropped; the dotted diagonal is a perfect rotation.
    """
    fig = Figure(figsize=(13, 4), layout="constrained")
    axes = fig.subplots(1, 3, squeeze=False)[0]
    seen: set = set()
    for plan, res in zip(plans, results):
        ax = axes[plan.axis]
        color, style = _PLANNER_STYLE.get(plan.planner, ("C2", ":"))
        n = res.steps_run + 1
        label = plan.planner if (plan.axis, plan.planner) not in seen else None
        seen.add((plan.axis, plan.planner))
        ax.plot(res.commanded_deg[:n], res.object_deg[:n], style, color=color, lw=1.2, label=label)
        if res.dropped:
            ax.plot(res.commanded_deg[n - 1], res.object_deg[n - 1], "x", color=color, ms=8)
    for a, ax in enumerate(axes):
        lim = max([1.0] + [float(p.commanded_deg[-1]) for p in plans if p.axis == a])
        ax.plot([0, lim], [0, lim], "k:", lw=0.8)
        ax.set_title(f"rotation about {'XYZ'[a]}", fontsize=9)
        ax.set_xlabel("commanded (deg)", fontsize=8)
        ax.set_ylabel("object, about the axis (deg)", fontsize=8)
        ax.tick_params(labelsize=7)
        ax.legend(fontsize=7)
    fig.suptitle("held-out object in MuJoCo: object rotation against commanded (x: dropped)")
    return save_figure(fig, path)


def plot_stop_agreement(loop: Dict[str, dict], path: Path) -> Figure:
    """Where the learned planner stopped against where the analytical planner stopped, every run.

    One panel per axis; a point per (grasp, sense); the band is the agreement tolerance around
    the diagonal; points at the axis's largest rotation are runs that reached it.
    """
    fig = Figure(figsize=(12, 4), layout="constrained")
    axes = fig.subplots(1, len(loop), squeeze=False)[0]
    for ax, (name, m) in zip(axes, loop.items()):
        top = m["max_angle_deg"]
        ref = [r["reference_stop_deg"] for r in m["per_run"]]
        got = [r["stop_deg"] for r in m["per_run"]]
        ok = [r["stop_agree"] for r in m["per_run"]]
        ax.fill_between([0, top], [-1, top - 1], [1, top + 1], color="0.9", label="within 1 deg")
        ax.plot([0, top], [0, top], ":", color="0.5")
        ax.scatter([r for r, k in zip(ref, ok) if k], [g for g, k in zip(got, ok) if k], color="C2", label="agrees")
        ax.scatter([r for r, k in zip(ref, ok) if not k], [g for g, k in zip(got, ok) if not k], color="C3", marker="x",
                   label="disagrees")
        ax.set_xlim(0, top * 1.05)
        ax.set_ylim(0, top * 1.05)
        ax.set_title(f"about {name}: stop agreement {m['anfis']['stop_agreement'] * 100:.0f} %", fontsize=9)
        ax.set_xlabel("analytical planner stops at (deg)", fontsize=8)
        ax.set_ylabel("learned planner stops at (deg)", fontsize=8)
        ax.legend(fontsize=7, loc="upper left")
    return save_figure(fig, path)
