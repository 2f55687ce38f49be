"""A worker of the physics stop (:func:`anfis_torch.sim.stop.physics_stops` with ``workers`` > 1).

    python -m anfis_torch.sim.stop_worker IN OUT

``IN``: a pickle of ``(physics settings per palm orientation, grasps, step_deg, PhysicsStopSettings)``
as :func:`anfis_torch.sim.stop._in_workers` writes it; prints a line per grasp done and writes the
steps kept, a list per grasp, to ``OUT`` (a pickle; replaced whole, never half written).
"""

from __future__ import annotations

import pickle
import sys
from pathlib import Path

__all__ = ["main"]


def main(argv: list[str] | None = None) -> int:
    args = sys.argv[1:] if argv is None else argv
    if len(args) != 2:
        print("usage: python -m anfis_torch.sim.stop_worker IN OUT", file=sys.stderr)
        return 2
    from anfis_torch.io import write_bytes  # the package before torch: it sets the OpenMP wait policy
    from anfis_torch.sim.stop import _grasp_stops
    import torch

    torch.set_num_threads(1)  # the ops are tiny; a second thread per worker only competes
    physics, items, step_deg, settings = pickle.loads(Path(args[0]).read_bytes())
    out = _grasp_stops(physics, items, step_deg, settings, lambda: print(1, flush=True))  # a line per grasp
    write_bytes(args[1], pickle.dumps(out))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
