"""Where a result was computed: the revision, the library versions and the CPU.

A lockstep run is reproducible bit for bit on one machine with one install. Across CPUs or
library builds it is not: numpy and OpenBLAS pick their kernels for the CPU at load time, and
MuJoCo, CasADi and Pinocchio round differently between releases. The last bits then differ,
and a long team episode can end differently (docs/notes/reproducibility.md: the same revision's
four-agent rows on two machines). So ``quadflock eval`` records the environment of every row
(``environment_id`` in results.jsonl, the environment itself in eval.json) and ``quadflock up``
records it in run.json.
"""
from __future__ import annotations

import functools
import hashlib
import json
import os
import platform
import subprocess
import sys
from importlib import metadata
from pathlib import Path
from typing import Any

PACKAGES = ("quadflock", "eclipse-zenoh", "mujoco", "pin", "casadi", "proxsuite", "mcap", "mcap-ros2-support",
            "rerun-sdk", "rosbags", "numpy", "example-robot-data")
# the instruction sets that decide which kernels numpy, OpenBLAS and MuJoCo run
SIMD_FLAGS = ("sse4_2", "avx", "avx2", "fma", "avx512f", "avx512vl", "avx512_bf16")


@functools.lru_cache(maxsize=1)
def git_revision() -> str | None:
    """The checkout's commit (with ``-dirty`` when tracked files differ from it); None outside git."""
    try:
        root = Path(__file__).resolve().parents[2]
        out = subprocess.run(["git", "-C", str(root), "rev-parse", "HEAD"], capture_output=True, text=True, timeout=5)
        if out.returncode != 0:
            return None
        dirty = subprocess.run(["git", "-C", str(root), "status", "--porcelain", "--untracked-files=no"],
                               capture_output=True, text=True, timeout=5).stdout.strip()
        return out.stdout.strip() + ("-dirty" if dirty else "")
    except (OSError, subprocess.TimeoutExpired):
        return None


def versions() -> dict[str, str]:
    """The installed versions of the packages a run's numerics depend on, and Python's."""
    out = {}
    for n in PACKAGES:
        try:
            out[n] = metadata.version(n)
        except metadata.PackageNotFoundError:
            pass
    out["python"] = sys.version.split()[0]
    return out


@functools.lru_cache(maxsize=1)
def cpu() -> dict[str, Any]:
    """The CPU: model name, architecture, core count and which of ``SIMD_FLAGS`` it has (Linux's
    /proc/cpuinfo; elsewhere the model from ``platform`` and no flags)."""
    model, flags = "", set()
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            key, _, value = line.partition(":")
            key = key.strip()
            if key == "model name" and not model:
                model = value.strip()
            elif key == "flags" and not flags:
                flags = set(value.split())
    except OSError:
        pass
    model = model or platform.processor()
    return {"model": model, "machine": platform.machine(), "cores": os.cpu_count(),
            "simd": [f for f in SIMD_FLAGS if f in flags]}


def environment() -> dict[str, Any]:
    """What a result depends on besides its inputs: revision, versions, CPU."""
    return {"git_revision": git_revision(), "versions": versions(), "cpu": cpu()}


def environment_id(env: dict[str, Any]) -> str:
    """A short stable name for ``env`` (12 hex digits of its canonical JSON's SHA-256)."""
    return hashlib.sha256(json.dumps(env, sort_keys=True).encode()).hexdigest()[:12]


def differences(a: dict[str, Any], b: dict[str, Any], prefix: str = "") -> list[str]:
    """The dotted keys where two environments differ (sorted)."""
    out = []
    for k in sorted(a.keys() | b.keys()):
        va, vb = a.get(k), b.get(k)
        if isinstance(va, dict) and isinstance(vb, dict):
            out += differences(va, vb, f"{prefix}{k}.")
        elif va != vb:
            out.append(f"{prefix}{k}")
    return out
