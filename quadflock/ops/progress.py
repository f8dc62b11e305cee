"""Rich progress bars for the long commands (bench loop, soak, episode; replay): simulated
seconds done out of the run's, read from the sim-host's ``world/clock`` (Zenoh or the
in-process bus) or fed by the caller. On stderr, so a command's table on stdout stays clean."""
from __future__ import annotations

import threading

from rich.console import Console
from rich.progress import BarColumn, Progress, TextColumn, TimeElapsedColumn, TimeRemainingColumn

from ..common import msgs
from ..common.keys import Keys


class SimProgress:
    """``with SimProgress("bench loop", 10.0) as bar: ... bar.update(t_s)``; ``enabled=False``: silent.
    ``bar.on_clock`` is a transport callback for ``Keys(team).clock``."""

    def __init__(self, label: str, total_s: float | None, enabled: bool = True):
        self.label, self.total_s, self.enabled = label, total_s, enabled
        self._p: Progress | None = None
        self._task = None
        self._lock = threading.Lock()

    def __enter__(self) -> "SimProgress":
        if self.enabled:
            self._p = Progress(TextColumn(self.label), BarColumn(),
                               TextColumn("{task.completed:.1f} / {task.fields[total_text]} sim s"),
                               TimeElapsedColumn(), TextColumn("ETA"), TimeRemainingColumn(),
                               console=Console(stderr=True), transient=False)
            self._p.__enter__()
            total_text = "?" if self.total_s is None else f"{self.total_s:.1f}"
            self._task = self._p.add_task(self.label, total=self.total_s, total_text=total_text)
        return self

    def update(self, t_s: float) -> None:
        if self._p is not None:
            with self._lock:
                self._p.update(self._task, completed=float(t_s))

    def on_clock(self, _key: str, payload: bytes) -> None:
        try:
            self.update(msgs.decode(payload, "Clock").sim_time)
        except Exception:  # noqa: BLE001 - a bar must never take a run down
            pass

    def __exit__(self, *exc) -> None:
        if self._p is not None:
            self._p.__exit__(*exc)
            self._p = None


class ZenohClockProgress(SimProgress):
    """A SimProgress fed by a peer Zenoh session subscribed to ``qf/<team>/world/clock``."""

    def __init__(self, label: str, total_s: float | None, team: str, enabled: bool = True, zenoh_cfg=None):
        super().__init__(label, total_s, enabled)
        self.team, self.zenoh_cfg = team, zenoh_cfg
        self._tx = None

    def __enter__(self) -> "ZenohClockProgress":
        super().__enter__()
        if self.enabled:
            from ..common.transport import ZenohTransport

            self._tx = ZenohTransport(self.zenoh_cfg)
            self._tx.subscribe(Keys(self.team).clock, self.on_clock)
        return self

    def __exit__(self, *exc) -> None:
        if self._tx is not None:
            self._tx.close()
            self._tx = None
        super().__exit__(*exc)


__all__ = ["SimProgress", "ZenohClockProgress"]
