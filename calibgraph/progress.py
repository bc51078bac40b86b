"""Progress of long reads and solves, as lines on the ``calibgraph`` logger (stderr in the CLI)."""

from __future__ import annotations

import logging
import time

log = logging.getLogger("calibgraph.progress")


class Progress:
    """Reports ``label: 40% (53 of 132 MB), 3.1 s`` at every ``step`` of ``total``, for work
    large enough to be worth it (``min_total``); cheap to call in a loop (one comparison)."""

    def __init__(self, label: str, total: float, *, unit: str = "MB", scale: float = 1e-6,
                 step: float = 0.1, min_total: float = 50e6):
        self.label, self.total, self.unit, self.scale = label, float(total), unit, scale
        self.step = step
        self.enabled = total >= min_total
        self.next = self.total * step if self.enabled else float("inf")
        self.start = time.perf_counter()

    def update(self, done: float) -> None:
        if done < self.next:
            return
        share = min(1.0, done / self.total)
        log.info("%s: %3.0f%% (%.0f of %.0f %s), %.1f s", self.label, 100 * share, done * self.scale,
                 self.total * self.scale, self.unit, time.perf_counter() - self.start)
        self.next = (int(share / self.step) + 1) * self.step * self.total
