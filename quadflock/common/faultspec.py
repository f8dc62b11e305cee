"""The fault spec grammar (``--delay/--drop/--partition``, a scenario's ``faults:``; the
grammar is in ``common/faults.py``'s docstring): parsing and matching only, no transport, so
the config schema validates specs without importing the transport."""
from __future__ import annotations

import re
from collections.abc import Iterable
from dataclasses import dataclass

from .keys import key_matches

KINDS = ("delay", "drop", "partition")
# topic name -> key expression under the team root ({i}: one robot/agent, or *)
TOPICS = {
    "lowstate": "robot/{i}/lowstate", "odom": "robot/{i}/odom", "lowcmd": "robot/{i}/lowcmd",
    "plan": "agent/{i}/plan", "status": "agent/{i}/status",
    "obstacles": "world/obstacles", "clock": "world/clock", "all": "**",
}
_UNITS_S = {"s": 1.0, "ms": 1e-3, "us": 1e-6}
_DURATION = re.compile(r"^(\d+(?:\.\d*)?|\.\d+)(s|ms|us)$")
_WINDOW = re.compile(r"^(\d+(?:\.\d*)?|\.\d+)\.\.(\d+(?:\.\d*)?|\.\d+)$")


class FaultSpecError(ValueError):
    """A fault spec that cannot be parsed; the message is one line naming the spec."""


@dataclass(frozen=True)
class FaultSpec:
    kind: str  # delay | drop | partition
    text: str  # as written, e.g. plan:30%
    target: str  # plan, plan:2, agent:1, agent/2/plan
    delay_s: float = 0.0
    jitter_s: float = 0.0
    p: float = 0.0
    window: tuple[float, float] | None = None

    def __str__(self) -> str:
        return f"{self.kind} {self.text}"

    def active(self, t: float) -> bool:
        return self.window is None or self.window[0] <= t < self.window[1]

    def matches(self, rel_key: str, owner_id: int | None) -> bool:
        """Whether this rule applies to a sample on ``rel_key`` (the key under the team root)
        arriving at the process of agent ``owner_id`` (None: not an agent)."""
        m = re.fullmatch(r"agent:(\d+)", self.target)
        if m:  # agent I <-> the rest of the team
            parts = rel_key.split("/")
            if len(parts) < 3 or parts[0] != "agent":
                return False
            i, j = m.group(1), parts[1]
            me = str(owner_id) if owner_id is not None else None
            return (me == i and j != i) or (me != i and j == i)
        return key_matches(_target_expr(self.target), rel_key)


def _target_expr(target: str) -> str:
    if "/" in target or target in ("**", "*"):
        return target
    name, _, idx = target.partition(":")
    return TOPICS[name].format(i=idx or "*")


def _bad(kind: str, text: str, why: str) -> FaultSpecError:
    return FaultSpecError(f"{kind} {text!r}: {why}")


def _target_ok(kind: str, text: str, target: str) -> None:
    if "/" in target:
        if not re.fullmatch(r"[A-Za-z0-9_*.-]+(/[A-Za-z0-9_*.-]+)*", target):
            raise _bad(kind, text, f"target {target!r} is not a key expression")
        return
    if re.fullmatch(r"agent:\d+", target):
        return
    name, sep, idx = target.partition(":")
    if name not in TOPICS:
        raise _bad(kind, text, f"unknown target {name!r} (expected one of {', '.join(TOPICS)}, agent:I or a key "
                               f"expression such as agent/2/plan)")
    if sep and not idx.isdigit():
        raise _bad(kind, text, f"{name}:{idx}: the index must be a robot/agent id")
    if sep and "{i}" not in TOPICS[name]:
        raise _bad(kind, text, f"{name} has no per-robot keys")


def parse_fault(kind: str, text: str) -> FaultSpec:
    """One spec (``kind`` delay | drop | partition); FaultSpecError in one line if it is bad."""
    if kind not in KINDS:
        raise FaultSpecError(f"fault kind {kind!r} ({text!r}): expected one of {', '.join(KINDS)}")
    if not isinstance(text, str) or not text.strip():
        raise _bad(kind, str(text), "empty spec")
    body, _, win = text.strip().partition("@")
    window = None
    if win or "@" in text:
        m = _WINDOW.match(win)
        if not m:
            raise _bad(kind, text, f"window {win!r}: expected T0..T1 in seconds, e.g. 5.0..7.0")
        window = (float(m.group(1)), float(m.group(2)))
        if not window[1] > window[0]:
            raise _bad(kind, text, f"window {win!r}: T1 must be after T0")
    if kind == "partition":
        if window is None:
            raise _bad(kind, text, "a partition needs a window, e.g. agent:1@5.0..7.0")
        _target_ok(kind, text, body)
        return FaultSpec(kind, text, body, window=window)
    target, sep, value = body.rpartition(":")
    if not sep or not target:
        example = "plan:50ms" if kind == "delay" else "plan:30%"
        raise _bad(kind, text, f"expected TARGET:{'DURATION' if kind == 'delay' else 'PERCENT%'}, e.g. {example}")
    _target_ok(kind, text, target)
    if kind == "drop":
        m = re.fullmatch(r"(\d+(?:\.\d*)?|\.\d+)%", value)
        if not m or not 0 <= float(m.group(1)) <= 100:
            raise _bad(kind, text, f"{value!r}: expected a percentage 0..100, e.g. 30%")
        return FaultSpec(kind, text, target, p=float(m.group(1)) / 100.0, window=window)
    fixed, _, jit = value.partition("~")
    d = _duration(kind, text, fixed)
    j = _duration(kind, text, jit) if jit else 0.0
    return FaultSpec(kind, text, target, delay_s=d, jitter_s=j, window=window)


def _duration(kind: str, text: str, value: str) -> float:
    m = _DURATION.match(value)
    if not m:
        raise _bad(kind, text, f"{value!r}: expected a duration such as 50ms, 0.05s or 500us")
    return float(m.group(1)) * _UNITS_S[m.group(2)]


def parse_faults(delay: Iterable[str] = (), drop: Iterable[str] = (), partition: Iterable[str] = ()) -> list[FaultSpec]:
    return ([parse_fault("delay", s) for s in delay] + [parse_fault("drop", s) for s in drop]
            + [parse_fault("partition", s) for s in partition])
