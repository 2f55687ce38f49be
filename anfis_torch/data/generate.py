"""Generate the rotation data set, clean it and write it.

    python -m anfis_torch.data.generate --out data/allegro_rotations.npz [--seed 0] [--extra-objects 6] [--csv]

Runs :func:`anfis_torch.data.generate_dataset` (4 objects x 15 sequences x 2
runs, and as many for each extra training object, ``--extra-objects``, as the training's
``data.extra_objects``; each run ended before MuJoCo would lose the object: the physics stop), optionally replaces box-whisker outliers by interpolation within their run
(``--clean run`` or ``dataset``; the default ``none`` keeps the raw samples, as the
training does), writes the .npz, the .json metadata
beside it and optionally the .csv, and prints counts, stop reasons, timings and
the table of rotation reached.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import torch

from ..planning.analytical import AnalyticalSettings
from .clean import CLEANING, DEFAULT_CLEANING, clean_outliers
from .generator import GeneratorSettings, generate_dataset
from .objects import DEFAULT_EXTRA_OBJECTS, ObjectFamily

__all__ = ["main"]


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m anfis_torch.data.generate", description=__doc__.split("\n\n")[0])
    ap.add_argument("--out", type=Path, default=Path("data/allegro_rotations.npz"), help="output .npz (a .json beside it)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--pivot", choices=("centroid", "thumb"), default="centroid")
    ap.add_argument("--clean", choices=CLEANING, default=DEFAULT_CLEANING, help="outlier replacement: none, or the quartile scope")
    ap.add_argument("--extra-objects", type=int, default=DEFAULT_EXTRA_OBJECTS,
                    help="procedural training objects beside the four (ObjectFamily; 0: the four alone, the paper)")
    ap.add_argument("--csv", action="store_true", help="also write the .csv export")
    ap.add_argument("--threads", type=int, default=None, help="torch threads (default: torch's choice)")
    ap.add_argument("--workers", type=int, default=None,
                    help="processes for the physics stop (default: the cores other processes leave free)")
    args = ap.parse_args(argv)
    if args.threads:
        torch.set_num_threads(args.threads)
    settings = GeneratorSettings(planner=AnalyticalSettings(pivot=args.pivot), family=ObjectFamily(count=args.extra_objects))
    ds = generate_dataset(settings, seed=args.seed, progress=True, workers=args.workers)
    raw_counts = ds.metadata["counts"]
    if args.clean != "none":
        ds, report = clean_outliers(ds, scope=args.clean, k=1.5)
        print(report.summary())
    path = ds.save(args.out)
    print(f"wrote {path} and {path.with_suffix('.json')}")
    if args.csv:
        print(f"wrote {ds.to_csv(path.with_suffix('.csv'))}")
    t = ds.metadata["timing_s"]
    print(f"{raw_counts['total']} samples, {ds.n_sequences} sequences x 2 runs; "
          f"grasps {t['grasps']:.2f} s, rollout {t['rollout']:.2f} s, physics stop {t.get('physics_stop', 0.0):.2f} s, "
          f"total {t['total']:.2f} s")
    print("samples per object:", json.dumps(raw_counts["per_object"]), " per axis:", json.dumps(raw_counts["per_axis"]))
    reasons: dict[str, int] = {}
    for r in raw_counts["runs"]:
        reasons[r["stop_reason"]] = reasons.get(r["stop_reason"], 0) + 1
    print("stop reasons over runs:", json.dumps(reasons))
    print(ds.rotation_table(), end="")
    return 0


if __name__ == "__main__":
    sys.exit(main())
