"""OS thread names (common/threads.py) and the CPU sampler's thread groups (ops/procs.py)."""
from __future__ import annotations

import os
import sys
import threading
import time

import pytest

from quadflock.common.threads import name_os_thread
from quadflock.ops.procs import thread_cpu, thread_group

linux = pytest.mark.skipif(not sys.platform.startswith("linux"), reason="prctl and /proc are Linux's")


def test_thread_groups_by_os_name():
    assert thread_group("qf-wbc-1", False) == "WBC loop"
    assert thread_group("qf-nmpc-12", False) == "NMPC hand-off"
    assert thread_group("qf-recorder", False) == "recorder"
    assert [thread_group(n, False) for n in ("tx-0", "rx-1", "net-0", "acc-0", "app-3")] == ["Zenoh runtime"] * 5
    assert thread_group("python", True) == "main" and thread_group("python", False) == "other Python"
    assert thread_group("txt-0", False) == "other Python"  # a prefix, not a substring


@linux
def test_a_named_busy_thread_is_seen_in_its_group_with_its_cpu():
    """A thread named qf-wbc-7 that spins ~0.3 s of CPU: /proc has its name, thread_cpu puts it in the
    WBC loop group with about that CPU, and this process's main thread in "main"."""
    seen: dict = {}

    def work():
        seen["named"] = name_os_thread("qf-wbc-7-and-a-long-tail")  # truncated to 15 bytes by the OS
        seen["tid"] = threading.get_native_id()
        t_end = time.thread_time() + 0.3
        while time.thread_time() < t_end:
            pass
        seen["cpu"] = thread_cpu(os.getpid())
        seen["comm"] = open(f"/proc/self/task/{seen['tid']}/comm").read().strip()

    th = threading.Thread(target=work)
    th.start()
    th.join()
    assert seen["named"] and seen["comm"] == "qf-wbc-7-and-a-"
    group, cpu = seen["cpu"][seen["tid"]]
    assert group == "WBC loop" and 0.2 <= cpu <= 2.0, (group, cpu)
    assert seen["cpu"][os.getpid()][0] == "main"
    assert thread_cpu(2 ** 22 + 12345) == {}  # no such process: nothing, no error
