"""Figures and tables of a data set file.

    python -m anfis_torch.data.figures --data data/allegro_rotations.npz --out data/figures [--finger f1]

Writes ``boxplot_<finger>.png`` (box-whisker plot per variable of one finger,
whiskers at 1.5 IQR as in the paper's Figure 9), ``trajectories.png`` (fingertip
paths of one sequence per axis, both runs), ``rotation_reached.md`` (rotation
reached per object, axis and sense, and the stop reasons).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from ..geometry import AXES  # noqa: E402
from ..hand import FINGER_NAMES, FINGERS  # noqa: E402
from .dataset import Dataset  # noqa: E402

__all__ = ["boxplot_finger", "main", "make_figures", "stop_reason_table", "trajectories"]


def boxplot_finger(ds: Dataset, finger: str, path: Path) -> Path:
    """Box-whisker plot of x, y, z (mm) and q1..q4 (rad) of one finger over the samples P_k / Q_k."""
    f = FINGERS.index(finger)
    fig, (ax_p, ax_q) = plt.subplots(1, 2, figsize=(10, 4), gridspec_kw={"width_ratios": [3, 4]})
    ax_p.boxplot([ds.p_k[:, f, c] * 1e3 for c in range(3)], whis=1.5)
    ax_p.set_xticks([1, 2, 3], ["x", "y", "z"])
    ax_p.set_ylabel("fingertip position (mm, palm frame)")
    ax_q.boxplot([ds.q_k[:, f, j] for j in range(4)], whis=1.5)
    ax_q.set_xticks([1, 2, 3, 4], [f"q{f + 1}{j + 1}" for j in range(4)])
    ax_q.set_ylabel("joint angle (rad)")
    fig.suptitle(f"{finger} ({FINGER_NAMES[finger]}): {len(ds)} samples, whiskers 1.5 IQR")
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path


def trajectories(ds: Dataset, path: Path, obj: int = 0) -> Path:
    """Fingertip paths of the first sequence of ``obj`` about each axis, forward and backward runs."""
    fig = plt.figure(figsize=(13, 4.5))
    colors = {"f1": "tab:blue", "f2": "tab:red", "f3": "tab:green"}
    for a in range(3):
        ax = fig.add_subplot(1, 3, a + 1, projection="3d")
        seqs = np.flatnonzero((ds.seq_object == obj) & (ds.seq_axis == a))
        if len(seqs) == 0:
            continue
        s = seqs[0]
        for sense, style in ((1, "-"), (-1, "--")):
            rows = np.flatnonzero((ds.sequence == s) & (ds.sense == sense))
            rows = rows[np.argsort(ds.step[rows])]
            for i, f in enumerate(FINGERS):
                pts = np.concatenate([ds.seq_p0[s, i][None], ds.p_next[rows, i]]) * 1e3
                ax.plot(pts[:, 0], pts[:, 1], pts[:, 2], style, color=colors[f], label=f"{f} {'+' if sense > 0 else '-'}")
        ax.scatter(*(ds.seq_p0[s] * 1e3).T, color="k", s=12)
        steps = ds.seq_steps[s] * 0.5
        ax.set_title(f"{ds.object_names[obj]}, about {AXES[a]}: +{steps[0]:.1f} / -{steps[1]:.1f} deg", fontsize=9)
        ax.set_xlabel("x (mm)")
        ax.set_ylabel("y (mm)")
        ax.set_zlabel("z (mm)")
        if a == 0:
            ax.legend(fontsize=7, loc="upper left")
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path


def stop_reason_table(ds: Dataset) -> str:
    """Markdown table: runs per stop reason for each object."""
    from ..planning.analytical import StopReason

    reasons = [r for r in StopReason if r != StopReason.ACCEPTED]
    lines = ["| object | " + " | ".join(r.label for r in reasons) + " |", "|---" * (len(reasons) + 1) + "|"]
    for oid, name in enumerate(ds.object_names):
        got = ds.seq_reason[ds.seq_object == oid].ravel()
        lines.append(f"| {name} | " + " | ".join(str(int((got == r).sum())) for r in reasons) + " |")
    return "\n".join(lines) + "\n"


def make_figures(ds: Dataset, out: Path, finger: str = "f1") -> dict[str, Path]:
    """All figures and tables into ``out``; returns name -> path."""
    if finger not in FINGERS:
        raise ValueError(f"expected finger in {FINGERS}, got {finger!r}")
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    paths = {
        "boxplot": boxplot_finger(ds, finger, out / f"boxplot_{finger}.png"),
        "trajectories": trajectories(ds, out / "trajectories.png"),
    }
    counts = ds.counts()
    per_obj = ", ".join(f"{k} {v}" for k, v in counts["per_object"].items())
    text = (
        f"# Rotation reached (deg, max / mean over the 5 sequences)\n\n{ds.rotation_table()}\n"
        f"Paper: up to 35, 18, 60 deg about X, Y, Z. Samples: {counts['total']} ({per_obj}).\n\n"
        f"# Stop reasons (runs)\n\n{stop_reason_table(ds)}"
    )
    table = out / "rotation_reached.md"
    table.write_text(text)
    paths["table"] = table
    return paths


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m anfis_torch.data.figures", description=__doc__.split("\n\n")[0])
    ap.add_argument("--data", type=Path, default=Path("data/allegro_rotations.npz"))
    ap.add_argument("--out", type=Path, default=Path("data/figures"))
    ap.add_argument("--finger", choices=FINGERS, default="f1")
    args = ap.parse_args(argv)
    paths = make_figures(Dataset.load(args.data), args.out, args.finger)
    for name, path in paths.items():
        print(f"{name}: {path}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
