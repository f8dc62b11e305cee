"""ProxSuite's portable (non-SIMD) build, for bit-reproducible runs.

``import proxsuite`` loads the AVX-512 or AVX2 build when the CPU has it. Those builds round
differently with where ProxSuite's own workspace happens to lie on the heap: the same QP,
solved by twelve fresh ``proxqp.dense.QP`` objects in one process, gave two answers 1e-13
apart (measured, proxsuite 0.8.0), so a walking run changed in its last bits with the
environment's size, and two processes (in-process vs over Zenoh) never agreed exactly.
The portable build gave one answer in every case, at the same speed for the WBC's
~30-variable QPs (204 vs 191 µs per warm solve of a 30×18×32 QP here).

The choice is made by answering ProxSuite's own CPU probe (``proxsuite.instructionset``)
before the package loads; if ProxSuite was already imported, whatever build it loaded stays
and ``PORTABLE`` says so.
"""
from __future__ import annotations

import sys
import types

if "proxsuite" not in sys.modules:
    _probe = types.ModuleType("proxsuite.instructionset")
    _probe.has_AVX512F = lambda: False  # type: ignore[attr-defined]
    _probe.has_AVX2 = lambda: False  # type: ignore[attr-defined]
    sys.modules["proxsuite.instructionset"] = _probe
    try:
        import proxsuite
    finally:
        del sys.modules["proxsuite.instructionset"]
else:
    import proxsuite

BUILD: str = proxsuite._submodule.__name__ if hasattr(proxsuite, "_submodule") else "proxsuite"
PORTABLE: bool = BUILD.endswith("proxsuite_pywrap")
proxqp = proxsuite.proxqp

__all__ = ["proxqp", "BUILD", "PORTABLE"]
