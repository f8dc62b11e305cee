"""The controller registry: what a scenario's ``controller`` may name, and what each one needs.

A controller is one module (the built-ins: ``quadflock/agent/controllers/<name>.py``) that
calls ``register(ControllerSpec(...))``: its name, the NMPC of its plan half (``planner``, a
factory; None for a controller without one, the joint-PD stand), its team slots (``Slots``)
and its WBC extras. The agent reads the spec to size the slots and build the halves; the
scenario schema (``common/config.py``) and the CLI's help read the names.

Common owns the declarations and imports nothing above it: the controller modules are found
lazily, the first time a name is looked up, by importing every module of the plug-in packages
(``PLUGIN_PACKAGES``) and loading the ``quadflock.controllers`` entry points, so a scenario
validates wherever it is loaded (planner, sim-host, ops) and a controller's name is written
in its own file only. A controller module must import nothing heavy at module level (its
``planner`` factory imports the solver when called).
"""
from __future__ import annotations

import importlib
import importlib.metadata
import pkgutil
import threading
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, Literal

PLUGIN_PACKAGES: tuple[str, ...] = ("quadflock.agent.controllers",)
ENTRY_POINT_GROUP = "quadflock.controllers"
WBC_EXTRAS = ("com_distance_cbf",)  # what the command half knows how to add to the WBC QP


class ControllerError(ValueError):
    """A controller name or declaration is wrong (one line)."""


@dataclass(frozen=True)
class Slots:
    """The team inputs a controller's plan half takes, in fixed slots (the nearest fill them).

    ``neighbours``: slots for the neighbours' predictions (OSDCP), at most
    ``hocbf.max_neighbours`` and never more than the scenario's other agents. ``obstacles``:
    ``"none"``; ``"nmpc"``: the NMPC's obstacle slots, the map's plus one per neighbour (a
    vanished one is held as an obstacle), at most ``hocbf.max_obstacles``; ``"wbc"``: the WBC's
    CBF rows over the map's obstacles, at most ``baselines.wbc_cbf.max_obstacles``.
    ``nmpc_team``: what the NMPC is handed, ``"constraints"`` (neighbours, margins and
    obstacles: its HOCBF or distance constraints) or ``"consensus"`` (the live neighbours'
    predictions only, for the LJ cost)."""

    neighbours: bool = False
    obstacles: Literal["none", "nmpc", "wbc"] = "none"
    nmpc_team: Literal["constraints", "consensus"] = "constraints"

    def sizes(self, robot: Any, n_agents: int, n_obstacles: int) -> tuple[int, int]:
        """(neighbour slots, obstacle slots) for a scenario of ``n_agents`` and ``n_obstacles``
        under ``robot`` (a RobotConfig; this module imports no config, which imports it)."""
        n_nb = min(n_agents - 1, robot.hocbf.max_neighbours) if self.neighbours else 0
        if self.obstacles == "wbc":
            return n_nb, min(n_obstacles, robot.baselines.wbc_cbf.max_obstacles)
        if self.obstacles == "nmpc":
            return n_nb, min(n_obstacles + n_nb, robot.hocbf.max_obstacles)
        return n_nb, 0


@dataclass(frozen=True)
class ControllerSpec:
    """One controller's declaration. ``planner(robot, srb, n_neighbours, n_obstacles)`` builds
    the plan half's NMPC (an object with ``N`` and ``solve``); None: no plan half (the agent runs
    the joint-PD stand). ``wbc_extras``: rows the command half adds to the WBC QP, from
    ``WBC_EXTRAS`` (``com_distance_cbf``: a first-order CBF per neighbour and obstacle slot)."""

    name: str
    help: str
    planner: Callable[..., Any] | None = None
    slots: Slots = Slots()
    wbc_extras: tuple[str, ...] = ()

    def __post_init__(self) -> None:
        if not self.name.isidentifier():
            raise ControllerError(f"controller {self.name!r}: the name must be an identifier")
        bad = [e for e in self.wbc_extras if e not in WBC_EXTRAS]
        if bad:
            raise ControllerError(f"controller {self.name!r}: unknown WBC extra {bad[0]!r} (known: {', '.join(WBC_EXTRAS)})")
        if self.planner is None and (self.slots != Slots() or self.wbc_extras):
            raise ControllerError(f"controller {self.name!r}: slots and WBC extras need a planner")


_REGISTRY: dict[str, ControllerSpec] = {}
_LOCK = threading.RLock()
_discovered = False


def register(spec: ControllerSpec) -> ControllerSpec:
    """Add ``spec`` to the registry (a name registered twice is an error); returns it."""
    with _LOCK:
        old = _REGISTRY.get(spec.name)
        if old is not None and old != spec:
            raise ControllerError(f"controller {spec.name!r} is already registered")
        _REGISTRY[spec.name] = spec
    return spec


def unregister(name: str) -> None:
    """Remove ``name`` (a test's or a reloaded plug-in's controller); an unknown one is an error."""
    with _LOCK:
        if _REGISTRY.pop(name, None) is None:
            raise ControllerError(f"unknown controller {name!r}")


def _discover() -> None:
    global _discovered
    with _LOCK:
        if _discovered:
            return
        _discovered = True
        for pkg_name in PLUGIN_PACKAGES:
            pkg = importlib.import_module(pkg_name)
            for info in sorted(pkgutil.iter_modules(pkg.__path__), key=lambda i: i.name):
                importlib.import_module(f"{pkg_name}.{info.name}")
        for ep in importlib.metadata.entry_points(group=ENTRY_POINT_GROUP):
            ep.load()


def names() -> tuple[str, ...]:
    """Every registered controller's name, sorted."""
    _discover()
    return tuple(sorted(_REGISTRY))


def get(name: str) -> ControllerSpec:
    """The spec of ``name``; an unknown one is a ControllerError listing the known names."""
    _discover()
    spec = _REGISTRY.get(name)
    if spec is None:
        raise ControllerError(f"unknown controller {name!r} (known: {', '.join(sorted(_REGISTRY))})")
    return spec


def help_text() -> str:
    """``name: help`` for every controller, for CLI help."""
    return "; ".join(f"{s.name}: {s.help}" for s in (get(n) for n in names()))
