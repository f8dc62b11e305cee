"""Loop timing: every loop reports its own figures (median, p95, p99, max in ms)."""
from __future__ import annotations

from array import array

import numpy as np


class LoopTimer:
    """Collects durations (ms) of one loop; cheap to add to at 1 kHz."""

    def __init__(self) -> None:
        self._ms = array("d")

    def add(self, ms: float) -> None:
        self._ms.append(ms)

    def __len__(self) -> int:
        return len(self._ms)

    def stats(self) -> dict[str, float] | None:
        if not self._ms:
            return None
        # a copy (one C call under the GIL): a numpy view of the live array would export its
        # buffer, and the loop's next append in another thread would raise BufferError (seen
        # at an agent's shutdown in the soak: the final status read the WBC's timer mid-append)
        a = np.frombuffer(self._ms[:], dtype=np.float64)
        p50, p95, p99 = np.percentile(a, [50, 95, 99])
        return {"count": len(a), "median": float(p50), "p95": float(p95), "p99": float(p99), "max": float(a.max())}

    def to_msg(self):
        from . import msgs

        s = self.stats() or {"count": 0, "median": 0.0, "p95": 0.0, "p99": 0.0, "max": 0.0}
        return msgs.cls("TimingStats")(count=int(s["count"]), median=s["median"], p95=s["p95"], p99=s["p99"], max=s["max"])
