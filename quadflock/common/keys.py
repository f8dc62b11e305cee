"""Zenoh key expressions, all under ``qf/<team>/`` (DESIGN.md, "Processes, threads, topics")."""
from __future__ import annotations

import re
from dataclasses import dataclass

# Message type of each topic, by the key's suffix pattern (for the recorder and replay).
_TOPIC_TYPES = (
    (re.compile(r"robot/\d+/lowstate$"), "LowState"),
    (re.compile(r"robot/\d+/odom$"), "Odom"),
    (re.compile(r"robot/\d+/lowcmd$"), "LowCmd"),
    (re.compile(r"agent/\d+/plan$"), "Plan"),
    (re.compile(r"agent/\d+/status$"), "AgentStatus"),
    (re.compile(r"world/obstacles$"), "Obstacles"),
    (re.compile(r"world/clock$"), "Clock"),
    (re.compile(r"faults$"), "Fault"),
)


@dataclass(frozen=True)
class Keys:
    team: str = "demo"

    @property
    def root(self) -> str:
        return f"qf/{self.team}"

    @property
    def all(self) -> str:
        return f"{self.root}/**"

    def lowstate(self, i: int) -> str:
        return f"{self.root}/robot/{i}/lowstate"

    def odom(self, i: int) -> str:
        return f"{self.root}/robot/{i}/odom"

    def lowcmd(self, i: int) -> str:
        return f"{self.root}/robot/{i}/lowcmd"

    def plan(self, i: int | str) -> str:
        return f"{self.root}/agent/{i}/plan"

    def status(self, i: int | str) -> str:
        return f"{self.root}/agent/{i}/status"

    @property
    def obstacles(self) -> str:
        return f"{self.root}/world/obstacles"

    @property
    def clock(self) -> str:
        return f"{self.root}/world/clock"

    @property
    def faults(self) -> str:
        """Every injected fault (common/faults.py, ops/chaos.py), logged so a replay shows it."""
        return f"{self.root}/faults"

    def alive(self, role: str, i: int | str = 0) -> str:
        return f"{self.root}/alive/{role}/{i}"

    @property
    def alive_all(self) -> str:
        return f"{self.root}/alive/**"

    def topic_type(self, key: str) -> str | None:
        """The message type of a data key under this team's root, or None."""
        if not key.startswith(self.root + "/"):
            return None
        rest = key[len(self.root) + 1 :]
        for pattern, short in _TOPIC_TYPES:
            if pattern.match(rest):
                return short
        return None


def parse_alive(key: str) -> tuple[str, str] | None:
    """``qf/<team>/alive/<role>/<i>`` -> (role, i)."""
    parts = key.split("/")
    if len(parts) >= 5 and parts[2] == "alive":
        return parts[3], parts[4]
    return None


def key_matches(key_expr: str, key: str) -> bool:
    """Zenoh key-expression matching for concrete ``key`` (``*`` one chunk, ``**`` any)."""
    return _match(key_expr.split("/"), key.split("/"))


def _match(pat: list[str], parts: list[str]) -> bool:
    if not pat:
        return not parts
    head = pat[0]
    if head == "**":
        return any(_match(pat[1:], parts[i:]) for i in range(len(parts) + 1))
    if not parts:
        return False
    if head == "*" or head == parts[0]:
        return _match(pat[1:], parts[1:])
    return False
