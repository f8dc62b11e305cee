"""bench transport's rows: every round trip answered, CPU per trip on both sides reported."""
import numpy as np
from rich.table import Table

from quadflock.common.keys import Keys
from quadflock.common.transport import InprocBus, InprocTransport
from quadflock.ops import bench


def _table() -> Table:
    t = Table()
    for c in ("transport", "samples", "lost", "median ms", "p95 ms", "p99 ms", "max ms", "cpu"):
        t.add_column(c)
    return t


def test_the_socket_row_answers_every_trip_and_reports_both_sides_cpu():
    row = bench._socket_row(_table(), Keys("t"), 300, 1000.0)
    assert row["samples"] == 300 and row["lost"] == 0
    assert row["median_ms"] > 0
    # both sides measured (the kernel counts CPU in 10 ms ticks: a side's share can round to 0)
    assert row["cpu_ms_per_trip"] >= 0 and row["echo_cpu_ms_per_trip"] >= 0
    assert row["cpu_ms_per_trip"] + row["echo_cpu_ms_per_trip"] > 0


def test_an_unanswered_trip_counts_as_lost_with_the_cpu_still_measured():
    keys = Keys("t")
    tx = InprocTransport(InprocBus())  # nobody answers
    lat, cpu = bench._measured((bench.os.getpid(),), bench._round_trips, tx, keys, 3, 1000.0, True)
    row = bench._row(_table(), "nobody", np.r_[lat, 1e-4])
    assert np.isnan(lat).all() and row["lost"] == 3
    assert len(cpu) == 1 and cpu[0] >= 0
