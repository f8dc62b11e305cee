"""OS-level thread names, so that ``bench loop``, ``top -H``, ``perf`` and py-spy can tell an agent's
1 kHz loop from its NMPC hand-off and from Zenoh's own threads (Python does not name its threads for
the OS: each shows as ``python``)."""
from __future__ import annotations

import ctypes
import ctypes.util
import sys

_PR_SET_NAME = 15  # linux/prctl.h
_libc = None


def name_os_thread(name: str) -> bool:
    """Give the calling thread ``name`` as the OS sees it (Linux ``prctl(PR_SET_NAME)``: its first 15
    bytes, what ``/proc/<pid>/task/<tid>/comm`` reads); False where the OS has no such call. Call it
    from a thread other than the process's main one (the main thread's name is the process's)."""
    global _libc
    if not sys.platform.startswith("linux"):
        return False
    try:
        if _libc is None:
            _libc = ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6", use_errno=True)
        return _libc.prctl(_PR_SET_NAME, ctypes.c_char_p(name.encode()[:15]), 0, 0, 0) == 0
    except (OSError, AttributeError):
        return False
