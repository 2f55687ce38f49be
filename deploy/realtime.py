"""Real-time scheduling for the loop and the simulated hand's threads (Linux, optional).

Kept apart from :mod:`deploy.loop` so the simulated hand does not import torch.
"""

from __future__ import annotations

import logging
import os
from typing import Callable

__all__ = ["set_realtime"]

log = logging.getLogger(__name__)


def set_realtime(priority: int | None) -> Callable[[], None]:
    """Put the calling thread under SCHED_FIFO at ``priority`` (Linux); returns the undo.

    Refused (no permission, not Linux): logged, and the loop runs at normal priority.
    """
    if priority is None or not hasattr(os, "sched_setscheduler"):
        return lambda: None
    try:
        old_policy, old_param = os.sched_getscheduler(0), os.sched_getparam(0)
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(int(priority)))
    except (OSError, ValueError) as err:
        log.warning("could not set SCHED_FIFO priority %s: %s (running at normal priority)", priority, err)
        return lambda: None
    log.info("loop thread under SCHED_FIFO priority %d", priority)
    return lambda: os.sched_setscheduler(0, old_policy, old_param)
