"""The compose file's schema (``quadflock up``; ``configs/compose/``), its loading, and the
compose group a one-scenario run generates. It lives with the launcher that reads it
(``ops/launcher.py``); the processes' own configs (robot, scenario, Zenoh) are
``common/config.py``'s."""
from __future__ import annotations

import re
import uuid
from pathlib import Path
from typing import Annotated, Any, Literal

from pydantic import Field, field_validator, model_validator

from ..common.config import Pos, ScenarioConfig, ZenohCfg, _Strict, load_yaml, parse
from ..common.ros2 import Ros2Cfg


# depends_on conditions, as in docker compose; the short spellings are ours
DEPENDS_CONDITIONS = {"started": "service_started", "healthy": "service_healthy",
                      "completed": "service_completed_successfully",
                      "completed_successfully": "service_completed_successfully"}
_DEPENDS_HELP = "Input should be a valid list of service names or a mapping service: {condition: ...}"
_DURATION = re.compile(r"(\d+(?:\.\d*)?|\.\d+)(h|ms|us|m|s)")
_DURATION_UNIT_S = {"h": 3600.0, "m": 60.0, "s": 1.0, "ms": 1e-3, "us": 1e-6}


def parse_duration_s(value: Any) -> float:
    """A docker compose duration (``10s``, ``500ms``, ``1m30s``, ``1.5s``) or a number of seconds."""
    if isinstance(value, (int, float)) and not isinstance(value, bool):
        return float(value)
    if isinstance(value, str):
        text = value.strip()
        parts = _DURATION.findall(text)
        if parts and "".join(n + u for n, u in parts) == text:
            return sum(float(n) * _DURATION_UNIT_S[u] for n, u in parts)
    raise ValueError(f"expected a duration such as 10s, 500ms or 1m30s, got {value!r}")


class DependsOnCfg(_Strict):
    condition: Literal["service_started", "service_healthy", "service_completed_successfully"] = "service_started"

    @field_validator("condition", mode="before")
    @classmethod
    def _short(cls, v: Any) -> Any:
        return DEPENDS_CONDITIONS.get(v, v) if isinstance(v, str) else v


class ServiceCfg(_Strict):
    role: Literal["simhost", "agent", "planner", "recorder"]  # recorder: simhost/recorder_main.py
    id: Annotated[int, Field(ge=1, le=255)] | None = None
    command: list[str] | None = None  # overrides the role's console script
    args: list[str] = []
    environment: dict[str, str] = {}  # added to the launcher's environment; also the list form ["K=V"]
    zenoh: ZenohCfg = ZenohCfg()
    # a list means service_started for each; the mapping form names a condition per dependency
    depends_on: dict[str, DependsOnCfg] = {}
    restart: str = "no"  # no | always | on-failure[:N]
    stop_grace_period_s: Pos = 3.0  # also ``stop_grace_period: 10s`` (docker's spelling)

    @model_validator(mode="before")
    @classmethod
    def _grace_spelling(cls, data: Any) -> Any:
        if isinstance(data, dict) and "stop_grace_period" in data:
            data = dict(data)
            if "stop_grace_period_s" in data:
                raise ValueError("give stop_grace_period or stop_grace_period_s, not both")
            try:
                data["stop_grace_period_s"] = parse_duration_s(data.pop("stop_grace_period"))
            except ValueError as exc:
                raise ValueError(f"stop_grace_period: {exc}") from None
        return data

    @field_validator("depends_on", mode="before")
    @classmethod
    def _depends_forms(cls, v: Any) -> Any:
        if isinstance(v, list):
            if not all(isinstance(n, str) for n in v):
                raise ValueError(_DEPENDS_HELP)
            return {n: {"condition": "service_started"} for n in v}
        if isinstance(v, dict):
            return {k: ({} if body is None else body) for k, body in v.items()}
        raise ValueError(_DEPENDS_HELP)

    @field_validator("environment", mode="before")
    @classmethod
    def _environment_forms(cls, v: Any) -> Any:
        if isinstance(v, list):
            out = {}
            for item in v:
                if not isinstance(item, str) or "=" not in item:
                    raise ValueError(f"expected KEY=VALUE items, got {item!r}")
                k, _, val = item.partition("=")
                out[k] = val
            return out
        if isinstance(v, dict):  # numbers as docker takes them; booleans must be quoted ("true")
            return {k: (str(val) if isinstance(val, (int, float)) and not isinstance(val, bool) else val)
                    for k, val in v.items()}
        return v

    @field_validator("restart", mode="before")
    @classmethod
    def _restart_policy(cls, v: Any) -> Any:
        if v is False:  # YAML 1.1 reads a bare ``no`` as false
            return "no"
        if not isinstance(v, str) or not re.fullmatch(r"no|always|on-failure(:[0-9]+)?", v):
            raise ValueError(f"expected no, always or on-failure[:N], got {v!r}")
        return v

    @property
    def restart_policy(self) -> tuple[str, int | None]:
        """(``no`` | ``always`` | ``on-failure``, the most restarts or None for no limit)."""
        kind, _, n = self.restart.partition(":")
        return kind, (int(n) if n else None)

    @model_validator(mode="after")
    def _agent_has_id(self) -> "ServiceCfg":
        if self.role == "agent" and self.id is None:
            raise ValueError("an agent service needs an id")
        return self


class SecurityCfg(_Strict):
    """Zenoh access control for a compose group (ops/zenoh_acl.py): ``none`` (default: peers, no
    checks) or the identity each service proves to the sim-host, which becomes the team's router
    holding a deny-by-default ACL: ``usrpwd`` (user/password), ``tls`` (mutual TLS, certificates
    made with openssl at launch) or ``both``. Needs the simhost's ``zenoh.listen`` (``tcp/`` for
    usrpwd, ``tls/`` otherwise; port 0: the launcher picks a free one); clients connect there."""
    identity: Literal["none", "usrpwd", "tls", "both"] = "none"


class ComposeConfig(_Strict):
    name: Annotated[str, Field(min_length=1, pattern=r"^[A-Za-z0-9_.-]+$")]
    team: Annotated[str, Field(min_length=1, pattern=r"^[A-Za-z0-9_-]+$")] = "demo"
    scenario: str  # path, relative to the compose file
    mode: Literal["lockstep", "realtime"] = "lockstep"
    lockstep_timeout_ms: Pos = 200.0
    startup_timeout_s: Pos = 60.0
    restart_backoff_s: Pos = 0.5  # the first restart's delay; doubled on each restart of a service
    restart_backoff_max_s: Pos = 8.0
    services: Annotated[dict[str, ServiceCfg], Field(min_length=1)]
    security: SecurityCfg = SecurityCfg()
    ros2: Ros2Cfg = Ros2Cfg()  # the --ros2 naming mode of the sim-host and every agent (common/ros2.py)

    @model_validator(mode="after")
    def _security_endpoints(self) -> "ComposeConfig":
        ident = self.security.identity
        sim = [s for s in self.services.values() if s.role == "simhost"]
        if ident == "none" or len(sim) != 1:
            return self
        scheme = "tcp/" if ident == "usrpwd" else "tls/"
        listen = sim[0].zenoh.listen
        if not listen:
            raise ValueError(f"security.identity {ident}: the simhost needs zenoh.listen (it is the team's router), "
                             f"e.g. [\"{scheme}127.0.0.1:0\"]")
        wrong = [e for e in listen if not e.startswith(scheme)]
        if wrong:
            raise ValueError(f"security.identity {ident}: simhost zenoh.listen {wrong[0]!r} must be a {scheme} endpoint")
        name = next(n for n, s in self.services.items() if s.role == "simhost")
        waits = [d for d in sim[0].depends_on if self.services.get(d) is not None and self.services[d].role != "planner"]
        if waits:
            raise ValueError(f"security.identity {ident}: services.{name}.depends_on {waits[0]!r}: the sim-host is the "
                             f"router every other service connects to, so it starts first and cannot wait for them")
        return self

    @model_validator(mode="after")
    def _deps_exist(self) -> "ComposeConfig":
        for name, svc in self.services.items():
            for dep, cond in svc.depends_on.items():
                if dep not in self.services:
                    raise ValueError(f"service {name!r} depends on unknown service {dep!r}")
                if dep == name:
                    raise ValueError(f"service {name!r} depends on itself")
                if cond.condition == "service_healthy" and self.services[dep].role == "planner":
                    raise ValueError(f"service {name!r}: depends_on.{dep}: service_healthy needs a liveliness "
                                     f"token, and the planner (a one-shot) has none; use service_completed_successfully")
        roles = [s.role for s in self.services.values()]
        if roles.count("simhost") != 1:
            raise ValueError(f"exactly one simhost service is needed, found {roles.count('simhost')}")
        return self


def load_compose(path: str | Path) -> ComposeConfig:
    return load_yaml(path, ComposeConfig)


def resolve_scenario_path(compose_path: str | Path, compose: ComposeConfig) -> Path:
    p = Path(compose.scenario)
    return p if p.is_absolute() else (Path(compose_path).resolve().parent / p).resolve()


def generated_compose(scn: ScenarioConfig, mode: str) -> ComposeConfig:
    """The compose group of a one-scenario run (``quadflock run``, eval, chaos, soak, bench):
    the sim-host, a planner when an agent has a goal and no velocity reference, one agent each."""
    services: dict = {"simhost": {"role": "simhost"}}
    if any(a.goal is not None and a.velocity_reference is None for a in scn.agents):
        services["planner"] = {"role": "planner"}
    for a in scn.agents:
        services[f"agent{a.id}"] = {"role": "agent", "id": a.id, "depends_on": ["simhost"]}
    # A team of its own per run: two runs on one machine never hear each other.
    team = f"{scn.name.replace('.', '-')}-{uuid.uuid4().hex[:6]}"
    return parse({"name": scn.name, "team": team, "scenario": "scenario.yaml", "mode": mode,
                  "services": services}, ComposeConfig, "<generated compose>")
