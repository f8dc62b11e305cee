"""The ``quadflock`` command line."""
from __future__ import annotations

import json
import sys
from pathlib import Path
from typing import Optional

import typer
import yaml

from ..common.config import CONFIG_DIR, ConfigError, ScenarioConfig, load_robot, load_scenario, parse, robot_for
from ..common import controllers
from .compose import generated_compose

app = typer.Typer(add_completion=False, no_args_is_help=True, help="quadflock: teams of A1s under HOCBF-DNMPC.")
bench_app = typer.Typer(no_args_is_help=True, help="Benchmarks: figures, not pass/fail.")
_CONTROLLERS = ", ".join(controllers.names())  # the registry (common/controllers.py)
app.add_typer(bench_app, name="bench")

DEFAULT_COMPOSE = CONFIG_DIR / "compose" / "demo.yaml"


def _show_version(value: bool) -> None:
    if value:
        from .. import __version__

        typer.echo(f"quadflock {__version__}")
        raise typer.Exit(0)


@app.callback()
def _root(version: bool = typer.Option(False, "--version", callback=_show_version, is_eager=True,
                                       help="print the version and exit")) -> None:
    """quadflock: teams of A1s under HOCBF-DNMPC."""


def _fail(msg: str, code: int = 2) -> None:
    typer.echo(f"quadflock: {msg.splitlines()[0]}", err=True)
    raise typer.Exit(code)


@app.command()
def up(compose: Optional[Path] = typer.Argument(None, help="compose file (default: the demo, configs/compose/demo.yaml)"),
       runs: Path = typer.Option(Path("runs"), "--runs", help="folder for run folders"),
       quiet: bool = typer.Option(False, "--quiet", "-q"),
       detach: bool = typer.Option(False, "--detach", "-d", help="start the group in the background and return; "
                                                                 "see ps, logs, down"),
       rerun: str = typer.Option("", "--rerun", help="the sim-host's live Rerun view: spawn | connect[:URL] | save:PATH"),
       report: Optional[bool] = typer.Option(None, "--report/--no-report",
                                             help="write RUN/report/ after the run (default: on for the demo)")) -> None:
    """Start the compose file's services (sim-host, agents) as OS processes over Zenoh until the scenario ends."""
    from .launcher import LaunchError, Launcher

    demo = compose is None
    compose = DEFAULT_COMPOSE if demo else compose
    try:
        if rerun:
            from ..viz.dashboard import parse_sink

            try:
                parse_sink(rerun)
            except ValueError as exc:
                raise ConfigError(str(exc)) from None
            if detach:
                raise ConfigError("--rerun: not with --detach (the viewer belongs to a foreground run)")
        if detach:
            from .compose_state import detach as start_detached

            run_dir, pid = start_detached(compose, runs)
            typer.echo(f"run folder {run_dir}")
            if not quiet:
                typer.echo(f"supervisor pid {pid}; quadflock ps / logs / down --runs {runs}")
            raise typer.Exit(0)
        launcher = Launcher.from_file(compose, runs_root=runs, quiet=quiet)
        if rerun:
            launcher.compose = _with_simhost_args(launcher.compose, ["--rerun", rerun])
        code = launcher.up()
    except (ConfigError, LaunchError) as exc:
        _fail(str(exc))
    run_dir = launcher.run_dir
    if run_dir is not None and (run_dir / "log.mcap").exists():
        page = None
        if (demo if report is None else report) and code != 130:  # not after a Ctrl-C
            from .report import write_report

            try:
                page = write_report(run_dir)
            except (ConfigError, ValueError, OSError) as exc:
                typer.echo(f"quadflock: report: {str(exc).splitlines()[0]}", err=True)
        if not quiet:
            again = "quadflock up" + ("" if demo else f" {compose}")
            typer.echo(f"log      {run_dir / 'log.mcap'}")
            typer.echo(f"summary  {run_dir / 'summary.json'}")
            typer.echo(f"report   {page}" if page else f"report   quadflock report {run_dir}")
            typer.echo(f"live     {again} --rerun spawn (as it runs), or quadflock replay {run_dir / 'log.mcap'} --spawn")
    raise typer.Exit(code)


def _with_simhost_args(compose, args: list[str]):
    """The compose with ``args`` added to each sim-host service's command line."""
    services = {n: s.model_copy(update={"args": [*s.args, *args]}) if s.role == "simhost" else s
                for n, s in compose.services.items()}
    return compose.model_copy(update={"services": services})


@app.command()
def init(folder: Path = typer.Argument(..., help="folder for the copies (robots/, scenarios/, compose/)"),
         force: bool = typer.Option(False, "--force", help="overwrite files that are there")) -> None:
    """Write editable copies of the shipped configs (robots, scenarios, compose files); then e.g.
    ``quadflock up FOLDER/compose/demo.yaml``."""
    import shutil

    files = sorted(p for p in CONFIG_DIR.glob("*/*.yaml") if p.is_file())
    if not files:
        _fail(f"{CONFIG_DIR}: no configs shipped with this install")
    there = [f.relative_to(CONFIG_DIR) for f in files if (folder / f.relative_to(CONFIG_DIR)).exists()]
    if there and not force:
        _fail(f"{folder / there[0]}: exists (and {len(there) - 1} more); --force overwrites")
    if folder.exists() and not folder.is_dir():
        _fail(f"{folder}: not a folder")
    for f in files:
        dst = folder / f.relative_to(CONFIG_DIR)
        dst.parent.mkdir(parents=True, exist_ok=True)
        shutil.copyfile(f, dst)
    typer.echo(f"{len(files)} config files written to {folder} (from {CONFIG_DIR}); "
               f"try quadflock up {folder / 'compose' / 'demo.yaml'}")


_RUNS_OPT = typer.Option(Path("runs"), "--runs", help="folder for run folders (where up -d left its pointer)")
_PROJECT_OPT = typer.Option(None, "--project", "-p", help="the compose file's name (default: the newest up -d)")


@app.command()
def ps(run_dir: Optional[Path] = typer.Argument(None, help="a run folder (default: the newest up -d group)"),
       project: Optional[str] = _PROJECT_OPT, runs: Path = _RUNS_OPT) -> None:
    """The services of a group: state (running, exited(code), restarting), pid, restarts, uptime."""
    from .compose_state import ps as show, resolve_run
    from .launcher import LaunchError

    try:
        show(resolve_run(runs, run_dir, project))
    except LaunchError as exc:
        _fail(str(exc))


@app.command()
def logs(services: Optional[list[str]] = typer.Argument(None, help="services (default: all)"),
         follow: bool = typer.Option(False, "--follow", "-f", help="keep printing until the group is down"),
         tail: Optional[int] = typer.Option(None, "--tail", "-n", help="the last N lines of each service"),
         run_dir: Optional[Path] = typer.Option(None, "--run", help="a run folder (default: the newest up -d group)"),
         project: Optional[str] = _PROJECT_OPT, runs: Path = _RUNS_OPT) -> None:
    """The services' log files, each line behind its service's coloured name."""
    from .compose_state import logs as show, resolve_run
    from .launcher import LaunchError

    if tail is not None and tail < 0:
        _fail(f"--tail: must be >= 0, got {tail}")
    try:
        show(resolve_run(runs, run_dir, project), services, follow=follow, tail=tail)
    except LaunchError as exc:
        _fail(str(exc))


@app.command()
def down(run_dir: Optional[Path] = typer.Argument(None, help="a run folder (default: the newest up -d group)"),
         project: Optional[str] = _PROJECT_OPT, runs: Path = _RUNS_OPT) -> None:
    """Stop a group (SIGINT, SIGTERM, SIGKILL to each process group) and leave no process of it behind."""
    from .compose_state import down as stop, resolve_run
    from .launcher import LaunchError

    try:
        stop(resolve_run(runs, run_dir, project), runs, say=typer.echo)
    except LaunchError as exc:
        _fail(str(exc))


def _with_overrides(scn: ScenarioConfig, controller: Optional[str], seed: Optional[int], source: str) -> ScenarioConfig:
    data = scn.model_dump()
    if controller is not None:
        data["controller"] = controller
    if seed is not None:
        data["seed"] = seed
    return parse(data, ScenarioConfig, source)


def _preset(scn: ScenarioConfig, preset: Optional[str], quiet: bool) -> ScenarioConfig:
    """``run --preset``: the preset's robot overrides merged over the scenario's (they travel to
    every process in the run folder's scenario.yaml); says on stderr what cannot run as written."""
    if preset is None:
        return scn
    from ..common.config import preset_overrides, with_preset

    out = with_preset(scn, preset)
    if not quiet:
        kept = preset_overrides(load_robot(scn.robot), preset)[1]
        for key, why in kept.items():
            typer.echo(f"--preset {preset}: {key} cannot run as written ({why}): ours kept", err=True)
        typer.echo(f"--preset {preset}: deviations in force: {', '.join(robot_for(out).paper_deviations()) or 'none'}",
                   err=True)
    return out


def _sets(overrides: list[str], into: dict | None = None) -> dict[str, dict]:
    """``--set SECTION.FIELD=VALUE`` options folded into ``{section: {field: value}}`` (over a copy
    of ``into``; the last of a field wins)."""
    from ..common.config import merge_overrides, parse_override

    sets: dict[str, dict] = {}
    for section, field, value in (parse_override(o) for o in overrides):
        sets.setdefault(section, {})[field] = value
    return merge_overrides(into, sets)


def _with_sets(scn: ScenarioConfig, overrides: list[str]) -> ScenarioConfig:
    """``run --set``: merged over the scenario's robot_overrides; they travel to every process in
    the run folder's scenario.yaml."""
    return scn.model_copy(update={"robot_overrides": _sets(overrides, scn.robot_overrides)}) if overrides else scn


@app.command()
def run(scenario: Path = typer.Argument(..., help="scenario YAML"),
        controller: Optional[str] = typer.Option(None, "--controller", help=f"one of {_CONTROLLERS}"),
        seed: Optional[int] = typer.Option(None, "--seed"),
        out: Optional[Path] = typer.Option(None, "--out", help="run folder (default runs/<scenario>-<time>/); "
                                                               "a non-empty one is refused unless --force"),
        force: bool = typer.Option(False, "--force", help="with --out: empty a non-empty run folder first"),
        inprocess: bool = typer.Option(False, "--inprocess", help="one process, in-process transport"),
        mode: str = typer.Option("lockstep", "--mode", help="lockstep | realtime (multi-process only)"),
        preset: Optional[str] = typer.Option(None, "--preset", help="paper: every field of the robot config's "
                                             "paper: section at the paper's value (those that cannot run here kept, "
                                             "and named)"),
        overrides: list[str] = typer.Option([], "--set", help="robot config override SECTION.FIELD=VALUE, over the "
                                            "scenario's and the preset's (repeatable; deviations.SECTION.FIELD=REASON "
                                            "declares one)"),
        quiet: bool = typer.Option(False, "--quiet", "-q")) -> None:
    """Run one episode of a scenario; writes log.mcap and summary.json."""
    from .launcher import LaunchError, Launcher, new_run_dir

    try:
        scn = _with_overrides(load_scenario(scenario), controller, seed, str(scenario))
        scn = _preset(scn, preset, quiet)
        scn = _with_sets(scn, overrides)
        robot = robot_for(scn)
        if out is not None:
            _clear_out(out, force)
        scenario_text = scenario.read_text() if controller is None and seed is None and preset is None \
            and not overrides else yaml.safe_dump(scn.model_dump(), sort_keys=False)
        if inprocess:
            from .inprocess import run_inprocess

            if mode != "lockstep":
                raise ConfigError("--mode: the in-process transport runs lockstep only")
            run_dir = out or new_run_dir(Path("runs"), scn.name)
            run_dir.mkdir(parents=True, exist_ok=True)
            (run_dir / "scenario.yaml").write_text(scenario_text)
            summary = run_inprocess(scn, robot, run_dir)
            if not quiet:
                typer.echo(json.dumps(summary, indent=2))
                typer.echo(f"run folder {run_dir}")
            raise typer.Exit(0 if summary["success"] else 1)
        compose = generated_compose(scn, mode)
        launcher = Launcher(compose, scn, compose_text=yaml.safe_dump(compose.model_dump(), sort_keys=False),
                            scenario_text=scenario_text, out_dir=out, quiet=quiet)
        code = launcher.up()
    except (ConfigError, LaunchError) as exc:
        _fail(str(exc))
    raise typer.Exit(code)


def _clear_out(out: Path, force: bool) -> None:
    """``run --out``: a run folder holds one run; a non-empty one is emptied with --force, else refused."""
    if out.exists() and not out.is_dir():
        raise ConfigError(f"--out {out}: exists and is not a folder")
    if out.is_dir() and any(out.iterdir()):
        if not force:
            raise ConfigError(f"--out {out}: not empty (a run folder holds one run); add --force to empty it")
        import shutil

        for child in out.iterdir():
            if child.is_dir() and not child.is_symlink():
                shutil.rmtree(child)
            else:
                child.unlink()


@app.command()
def plan(scenario: Path = typer.Argument(..., help="scenario YAML"),
         output: Path = typer.Option(..., "-o", "--output", help="plan file (JSON)"),
         speed: float = typer.Option(0.5, "--speed", help="commanded speed (m/s)"),
         perceived: bool = typer.Option(True, "--perceived/--true",
                                        help="plan on the perceived obstacles (true + seeded uncertainty)")) -> None:
    """Plan every agent's reference x_ref(t) (A* + potential field) and write the plan file."""
    from ..common.planfile import PlanFileError, PlanningError, save_plan
    from .inprocess import plan_for

    try:
        scn = load_scenario(scenario)
        p = plan_for(scn, robot_for(scn), perceived=perceived, speed=speed)
        save_plan(output, p)
    except (ConfigError, PlanningError, PlanFileError, ValueError) as exc:
        _fail(str(exc))
    typer.echo(f"plan for {len([a for a in scn.agents if a.goal is not None])} agent(s) written to {output}")


@app.command()
def replay(log: Path = typer.Argument(..., help="a run's log.mcap"),
           rrd: Optional[Path] = typer.Option(None, "--rrd", help="write the dashboard to this .rrd file"),
           spawn: bool = typer.Option(False, "--spawn", help="show the dashboard in a spawned Rerun viewer"),
           connect: Optional[str] = typer.Option(None, "--connect", help="send the dashboard to a running viewer (gRPC URL)"),
           speed: Optional[float] = typer.Option(None, "--speed",
                                                 help="sim seconds per wall second (default: 1 with --zenoh/--spawn, "
                                                      "else as fast as possible)"),
           t_from: Optional[float] = typer.Option(None, "--from", help="start at this sim time (s)"),
           t_to: Optional[float] = typer.Option(None, "--to", help="stop at this sim time (s)"),
           zenoh: bool = typer.Option(False, "--zenoh", help="re-publish the logged topics on Zenoh at the logged timing"),
           team: Optional[str] = typer.Option(None, "--team", help="with --zenoh: publish under qf/<team>/ "
                                                                    "(default: a fresh team; a live one is refused)"),
           scenario: Optional[Path] = typer.Option(None, "--scenario",
                                                   help="the run's scenario (default: scenario.yaml beside the log)"),
           rate: float = typer.Option(25.0, "--rate", help="3D view rate (Hz)"),
           screenshot: Optional[Path] = typer.Option(None, "--screenshot",
                                                     help="also save a PNG of the dashboard (web viewer, headless Chromium)")) -> None:
    """Replay a logged run: the live dashboard from the MCAP (--rrd / --spawn / --connect) and/or back on Zenoh."""
    from .replay import replay as do_replay

    sinks = [s for s in ((f"save:{rrd}" if rrd else None), ("spawn" if spawn else None),
                         (f"connect:{connect}" if connect else None)) if s]
    if len(sinks) > 1:
        _fail("replay: choose one of --rrd, --spawn, --connect")
    if screenshot is not None and not rrd:
        _fail("replay: --screenshot needs --rrd FILE (the viewer opens that file)")
    if not sinks and not zenoh:
        _fail("replay: nothing to do: give --rrd FILE, --spawn, --connect URL or --zenoh")
    if not rate > 0:
        _fail(f"--rate: must be > 0, got {rate}")
    try:
        do_replay(log, sink=sinks[0] if sinks else None, speed=speed, t_from=t_from, t_to=t_to, zenoh=zenoh, team=team,
                  scenario=scenario, rate_3d_hz=rate, echo=typer.echo, progress=True)
    except (ConfigError, ValueError, OSError) as exc:
        _fail(str(exc))
    if screenshot is not None:
        from .screenshot import ScreenshotError, screenshot_rrd

        try:
            screenshot_rrd(rrd, screenshot)
        except ScreenshotError as exc:
            _fail(str(exc), 1)
        typer.echo(f"screenshot written to {screenshot}")


@app.command()
def report(run_dir: Path = typer.Argument(..., help="a run folder (log.mcap, summary.json, scenario.yaml)"),
           out: Optional[Path] = typer.Option(None, "--out", help="folder for the figures and report.md "
                                                                   "(default RUN_DIR/report)")) -> None:
    """PNG figures of a run (the paper's Figs. 5 and 6 from our logs) and a Markdown page with the summary."""
    from .report import write_report

    try:
        page = write_report(run_dir, out)
    except (ConfigError, ValueError, OSError) as exc:
        _fail(str(exc))
    typer.echo(f"report written to {page}")


def _seed_list(text: str) -> tuple[int, ...]:
    """``--seeds``: comma-separated seeds and inclusive ranges (``6,8,11-13``); a bad one fails in one line."""
    out: list[int] = []
    for part in (p.strip() for p in text.split(",")):
        lo, sep, hi = part.partition("-")
        try:
            first, last = (int(lo), int(hi)) if sep else (int(part), int(part))
        except ValueError:
            _fail(f"--seeds: expected seeds and ranges like 6,8,11-13, got {part!r} in {text!r}")
        if last < first:
            _fail(f"--seeds: the range {part!r} in {text!r} runs backwards (write {last}-{first})")
        out += range(first, last + 1)
    return tuple(out)


@app.command("eval")
def eval_cmd(controllers: str = typer.Option("hocbf_dnmpc", "--controllers", help=f"comma-separated, of {_CONTROLLERS}"),
             episodes: int = typer.Option(200, "--episodes", help="episodes per controller (seeds SEED .. SEED+N-1)"),
             agents: int = typer.Option(2, "--agents"),
             obstacles: int = typer.Option(20, "--obstacles"),
             workers: int = typer.Option(2, "--workers", help="episodes in parallel (local processes / Ray CPUs)"),
             seed: int = typer.Option(0, "--seed", help="base seed: episode k's world is seed + k"),
             distance: float = typer.Option(10.0, "--distance", help="start-to-goal distance (m)"),
             terrain: str = typer.Option("blocks", "--terrain", help="flat | blocks | heightfield"),
             max_height: float = typer.Option(0.05, "--max-height", help="terrain height (m)"),
             out: Path = typer.Option(..., "--out", help="results folder; a rerun continues what is missing"),
             zenoh: bool = typer.Option(False, "--zenoh", help="each episode as the full multi-process stack"),
             backend: str = typer.Option("local", "--backend", help="local | ray"),
             address: Optional[str] = typer.Option(None, "--address", help="with --backend ray: a Ray cluster to join"),
             record: bool = typer.Option(False, "--record", help="keep each episode's logs in OUT/episodes/"),
             overrides: list[str] = typer.Option([], "--set", help="robot config override for every episode, "
                                                 "SECTION.FIELD=VALUE, e.g. deadlock.rule=none (repeatable)"),
             family: str = typer.Option("team", "--family", help="world family: team (the team must pass one gate "
                                        "together) | field (two teams cross on a 16 x 16 m field: --agents 8) | "
                                        "corridor (the first 3 x 200 sweep's worlds)"),
             preset: Optional[str] = typer.Option(None, "--preset", help="paper: every field of a1.yaml's paper: "
                                                  "section at the paper's value, every controller (--set on top)"),
             perception: str = typer.Option("blind", "--perception", help="blind (the paper's robots: footholds "
                                            "and touch-down by contact) | map (the world's exact height map, "
                                            "a1.yaml's for run); --set on top"),
             seeds: Optional[str] = typer.Option(None, "--seeds", help="exactly these worlds instead of SEED .. "
                                                 "SEED+N-1, e.g. 6,8,11-13 (a sweep's failing seeds, before and after a fix)"),
             quiet: bool = typer.Option(False, "--quiet", "-q", help="no progress bar")) -> None:
    """Monte-Carlo comparison on random worlds (the paper's Fig. 7): results.jsonl, summary.json, success_vs_distance.png."""
    from ..common.config import parse_override
    from .evaluate import EvalError, EvalSpec, evaluate

    try:
        sets = tuple(parse_override(o) for o in overrides)
    except ConfigError as exc:
        _fail(str(exc))
    spec = EvalSpec(controllers=tuple(c.strip() for c in controllers.split(",") if c.strip()), episodes=episodes,
                    agents=agents, obstacles=obstacles, seed=seed, distance=distance, terrain=terrain,
                    max_height=max_height, zenoh=zenoh, record=record, robot_overrides=sets, family=family,
                    preset=preset, perception=perception, seeds=None if seeds is None else _seed_list(seeds))
    try:
        summary = evaluate(spec, out, workers=workers, backend=backend, address=address, progress=not quiet)
    except EvalError as exc:
        _fail(str(exc))
    for c, s in summary["controllers"].items():
        lo, hi = s["ci95"]
        rate = "-" if s["success_rate"] is None else f"{100 * s['success_rate']:.1f}%"
        fails = ", ".join(f"{k} {v}" for k, v in s["failures"].items() if v) or "none"
        typer.echo(f"{c}: {s['successes']}/{s['episodes']} {rate} (95% CI {100 * lo:.1f}-{100 * hi:.1f}%); failures: {fails}")
    typer.echo(f"results in {out}")


@bench_app.command("transport")
def bench_transport(samples: int = typer.Option(5000, "--samples", "-n"),
                    rate_hz: float = typer.Option(1000.0, "--rate"),
                    delay: list[str] = typer.Option([], "--delay", help="fault on the answers, e.g. lowcmd:2ms~1ms"),
                    drop: list[str] = typer.Option([], "--drop", help="fault on the answers, e.g. lowcmd:10%"),
                    security: bool = typer.Option(False, "--security", help="plain vs user/password+ACL vs mTLS+ACL "
                                                                            "(a router and a client, loopback)")) -> None:
    """LowState -> LowCmd round trip between two processes over Zenoh (and in-process), paced at 1 kHz;
    with --delay/--drop each is measured clean and faulted; --security: the cost of access control and TLS."""
    from ..common.faults import FaultSpecError
    from .bench import security_bench, transport_bench

    try:
        if security:
            security_bench(samples, rate_hz)
            return
        transport_bench(samples, rate_hz, tuple(delay), tuple(drop))
    except FaultSpecError as exc:
        _fail(str(exc))


@app.command()
def chaos(scenario: Path = typer.Argument(..., help="scenario YAML"),
          delay: list[str] = typer.Option([], "--delay", help="e.g. plan:50ms, plan:50ms~10ms (repeatable)"),
          drop: list[str] = typer.Option([], "--drop", help="e.g. plan:30%"),
          partition: list[str] = typer.Option([], "--partition", help="e.g. agent:1@5.0..7.0"),
          kill: list[str] = typer.Option([], "--kill", help="SIGKILL a service at a sim time, e.g. agent:2@8.0"),
          stall: list[str] = typer.Option([], "--stall", help="SIGSTOP..SIGCONT a service, e.g. agent:1@6.0..6.5"),
          seed: Optional[int] = typer.Option(None, "--seed", help="the faults' seed (default: the scenario's)"),
          out: Optional[Path] = typer.Option(None, "--out", help="run folder (default runs/<scenario>-chaos-<time>/)"),
          quiet: bool = typer.Option(False, "--quiet", "-q")) -> None:
    """Run a scenario with faults: network faults in the agents' transports (seeded, lockstep, in-process);
    process faults by signals to the multi-process stack. Faults are logged on qf/<team>/faults."""
    from .chaos import check_process_faults, run_chaos, with_faults
    from .launcher import LaunchError, new_run_dir

    try:
        scn = with_faults(load_scenario(scenario), delay, drop, partition, seed=seed)
        check_process_faults(scn, kill, stall)
        run_dir = out or new_run_dir(Path("runs"), f"{scn.name}-chaos")
        summary, code = run_chaos(scn, robot_for(scn), run_dir, kill=kill, stall=stall, quiet=quiet)
    except (ConfigError, LaunchError) as exc:
        _fail(str(exc))
    if summary is not None and not quiet:
        keep = ("success", "collisions", "min_robot_robot_distance_m", "worst_neighbour_plan_age_steps",
                "worst_neighbour_plan_age_s", "rejected_messages", "faults")
        typer.echo(json.dumps({k: summary.get(k) for k in keep}, indent=2))
        typer.echo(f"run folder {run_dir}")
    raise typer.Exit(code)


@bench_app.command("nmpc")
def bench_nmpc(seconds: float = typer.Option(10.0, "--seconds", help="simulated seconds of trot"),
               solvers: str = typer.Option("ipopt,sqp_hpipm", "--solvers",
                                           help="comma-separated: ipopt, sqp_hpipm, or sqp_hpipm:casadi / "
                                                "sqp_hpipm:direct (that nmpc.hpipm_interface)"),
               vx: float = typer.Option(0.5, "--vx", help="forward command (m/s)"),
               agents: str = typer.Option("", "--agents", help="HOCBF-DNMPC grid: agent counts, e.g. 2,4"),
               obstacles: str = typer.Option("5,20,80", "--obstacles", help="with --agents: obstacle counts"),
               robot: str = typer.Option("a1", "--robot"),
               overrides: list[str] = typer.Option([], "--set", help="robot config override SECTION.FIELD=VALUE "
                                                   "(repeatable), e.g. nmpc.accel_lat_max_mps2=null"),
               out: Optional[Path] = typer.Option(None, "--out", help="write the report as JSON")) -> None:
    """NMPC solve time per step over SRB closed loops, each solver side by side in one run: one walking
    agent, or with --agents the HOCBF-DNMPC team grid (min and per-pair formulations)."""
    from ..bench import nmpc as nmpc_bench
    from ..common.config import apply_robot_overrides
    from .bench import print_report

    def ints(text: str) -> tuple[int, ...]:
        return tuple(int(v) for v in text.split(",") if v.strip())

    try:
        rob = apply_robot_overrides(load_robot(robot), _sets(overrides), "--set")
        names = tuple(s.strip() for s in solvers.split(",") if s.strip())
        if agents:
            report = nmpc_bench.run_dnmpc(rob, ints(agents), ints(obstacles), solvers=names, seconds=min(seconds, 2.0))
        else:
            report = nmpc_bench.run(rob, seconds, names, cmd=(vx, 0.0, 0.0))
    except (ConfigError, ValueError) as exc:
        _fail(str(exc))
    print_report("NMPC solve time, SRB closed loop", report, out)


@bench_app.command("wbc")
def bench_wbc(seconds: float = typer.Option(5.0, "--seconds", help="simulated seconds (trot, or recorded with --replay)"),
              robot: str = typer.Option("a1", "--robot"),
              replay: bool = typer.Option(False, "--replay", help="an eval world's closed-loop ticks, recorded and "
                                          "replayed: CPU ms per tick and a bit-for-bit check of the torques"),
              seed: int = typer.Option(0, "--seed", help="with --replay: the eval's world of this seed"),
              controller: str = typer.Option("hocbf_dnmpc", "--controller", help="with --replay"),
              agents: int = typer.Option(2, "--agents", min=1, help="with --replay"),
              obstacles: int = typer.Option(20, "--obstacles", min=0, help="with --replay"),
              family: str = typer.Option("corridor", "--family", help="with --replay: ops/worlds family"),
              perception: str = typer.Option("map", "--perception", help="with --replay: blind | map"),
              repeats: int = typer.Option(3, "--repeats", min=1, help="with --replay: replays of the one recording"),
              overrides: list[str] = typer.Option([], "--set", help="with --replay: robot config override "
                                                  "SECTION.FIELD=VALUE (repeatable)"),
              out: Optional[Path] = typer.Option(None, "--out", help="write the report as JSON")) -> None:
    """WBC tick time (model update + QP build + solve) during a MuJoCo trot in place; with --replay, the
    locomotion controller's whole tick on one eval world's recorded inputs (agent 1), each replayed tick's
    torques checked bit for bit against the episode's."""
    from .bench import print_report

    try:
        if replay:
            from ..bench import wbc_replay
            from ..common.config import robot_for
            from .evaluate import EvalSpec, episode_scenario

            spec = EvalSpec(controllers=(controller,), agents=agents, obstacles=obstacles, family=family,
                            perception=perception, robot_overrides=tuple(
                                (sec, fld, val) for sec, d in _sets(overrides).items() for fld, val in d.items()))
            scn = episode_scenario(seed, controller, spec)
            report = wbc_replay.run(scn, robot_for(scn), seconds, repeats)
            print_report("WBC tick, replayed", report, out)
            if report["mismatched_ticks"]:
                raise typer.Exit(1)
            return
        from ..bench import wbc as wbc_bench

        report = wbc_bench.run(load_robot(robot), seconds)
    except (ConfigError, ValueError) as exc:
        _fail(str(exc))
    print_report("WBC tick", report, out)


@bench_app.command("simhost")
def bench_simhost(steps: int = typer.Option(2000, "--steps", help="steps per timed run"),
                  repeats: int = typer.Option(3, "--repeats", help="timed runs; the best is reported"),
                  out: Optional[Path] = typer.Option(None, "--out", help="write the report as JSON")) -> None:
    """The sim-host's per-step cost with no agent attached (2 robots, 20 obstacles): step_once, mj_step
    alone, the difference (its own Python), the metrics update and one robot's publish, us per step."""
    from ..bench import simhost as simhost_bench
    from .bench import print_report

    print_report("Sim-host step", simhost_bench.run(steps, repeats), out)


@bench_app.command("lateral")
def bench_lateral(speeds: str = typer.Option("0.3,0.6,0.9", "--speeds", help="sideways commands (m/s), comma-separated"),
                  terrains: str = typer.Option("flat,blocks", "--terrains", help="flat and/or blocks (5 cm)"),
                  seconds: float = typer.Option(3.0, "--seconds", help="commanded seconds per run"),
                  overrides: list[str] = typer.Option([], "--set", help="robot config override SECTION.FIELD=VALUE "
                                                      "(repeatable)"),
                  out: Optional[Path] = typer.Option(None, "--out", help="write the report as JSON")) -> None:
    """The A1's sideways trot in MuJoCo: one robot commanded (0, vy) as a step, per speed and terrain
    whether it stays up (one in-process episode each)."""
    from ..bench import lateral as lateral_bench
    from .bench import print_report

    try:
        vs = tuple(float(v) for v in speeds.split(",") if v.strip())
        ts = tuple(t.strip() for t in terrains.split(",") if t.strip())
        ov = _sets(overrides)
        report = lateral_bench.run(vs, ts, seconds, ov or None)
    except (ConfigError, ValueError) as exc:
        _fail(str(exc))
    print_report("Sideways trot", report, out)


@bench_app.command("stress")
def bench_stress(scenarios: str = typer.Option("swap_circle,cross_square,squeeze_wall", "--scenarios",
                                               help="shipped scenarios (configs/scenarios), comma-separated"),
                 overrides: list[str] = typer.Option([], "--set", help="robot config override SECTION.FIELD=VALUE "
                                                     "(repeatable)"),
                 out: Optional[Path] = typer.Option(None, "--out", help="write the report as JSON")) -> None:
    """Teams pressed sideways (issue 19): each stress scenario in-process, whether every robot
    reached without a fall or a contact and kept d_th - 0.05 m."""
    from ..bench import stress as stress_bench
    from .bench import print_report

    try:
        names = tuple(n.strip() for n in scenarios.split(",") if n.strip())
        ov = _sets(overrides)
        report = stress_bench.run(names, ov or None)
    except (ConfigError, ValueError) as exc:
        _fail(str(exc))
    print_report("Stress scenarios", report, out)


@bench_app.command("loop")
def bench_loop(duration: float = typer.Option(10.0, "--duration", help="simulated seconds"),
               record: bool = typer.Option(True, "--record/--no-record"),
               rerun: str = typer.Option("", "--rerun", help="with the live dashboard: save:PATH | spawn | connect[:URL]"),
               scenario: Optional[Path] = typer.Option(None, "--scenario",
                                                       help="default: two PD agents standing; e.g. walk_flat.yaml"),
               security: list[str] = typer.Option(["none"], "--security",
                                                  help="none | usrpwd | tls: Zenoh access control (and TLS) on the "
                                                       "stack; repeat to run each in turn, e.g. none tls none tls"),
               std_topics: bool = typer.Option(True, "--std-topics/--no-std-topics",
                                               help="the sim-host's ROS 2 standard messages (JointState, /tf, ...)"),
               overrides: list[str] = typer.Option([], "--set", help="robot config override SECTION.FIELD=VALUE over "
                                                   "the scenario's (repeatable; deviations.SECTION.FIELD=REASON "
                                                   "declares one)")) -> None:
    """The whole stack in lockstep over Zenoh (default: sim-host and two PD agents): sim seconds per wall second,
    share of missed ticks, the CPU budget per process kind (sim-host, agents, NMPC children, recorder, launcher)
    beside the agents' WBC tick and NMPC solve times; with several --security, each in turn and its ratio to the none runs."""
    from .bench import LOOP_SECURITY, loop_bench, loop_security_bench

    bad = [s for s in security if s not in LOOP_SECURITY]
    if bad:
        _fail(f"--security: expected one of {', '.join(LOOP_SECURITY)}, got {bad[0]!r}")
    if len(security) > 1 and rerun:
        _fail("--rerun: one --security at a time")
    try:
        sets = _sets(overrides)
        if len(security) > 1:
            loop_security_bench(duration, record, security, scenario, robot_overrides=sets)
            return
    except ConfigError as exc:
        _fail(str(exc))

    if rerun:
        from ..viz.dashboard import parse_sink

        try:
            parse_sink(rerun)
        except ValueError as exc:
            _fail(str(exc))
    try:
        loop_bench(duration, record, rerun, scenario, security=security[0], std_topics=std_topics, robot_overrides=sets)
    except ConfigError as exc:
        _fail(str(exc))


@bench_app.command("episode")
def bench_episode(seed: int = typer.Option(0, "--seed", help="the eval's world of this seed"),
                  controller: str = typer.Option("hocbf_dnmpc", "--controller", help=f"one of {_CONTROLLERS}"),
                  agents: int = typer.Option(2, "--agents", min=1),
                  obstacles: int = typer.Option(20, "--obstacles", min=0),
                  distance: float = typer.Option(10.0, "--distance", help="start-to-goal distance (m)"),
                  out: Optional[Path] = typer.Option(None, "--out", help="write the report as JSON")) -> None:
    """Where an eval episode's time goes: one in-process episode under cProfile, its functions' own time by
    component (physics, WBC, NMPC, transport, recorder, planner, other)."""
    from .profile_episode import COMPONENTS, profile_episode
    from .scenario_gen import GenerationError

    try:
        rep = profile_episode(seed, controller, agents, obstacles, distance, progress=True)
    except (ConfigError, ValueError, GenerationError) as exc:
        _fail(str(exc))
    from rich.table import Table

    from .bench import console

    table = Table(title=f"eval episode seed {seed}, {controller}, {agents} agents, {obstacles} obstacles: "
                        f"{rep['sim_time_s']} sim s in {rep['wall_s_profiled']:.1f} s profiled")
    for c in ("component", "s", "share", "largest (own time)"):
        table.add_column(c, justify="left" if c.startswith("largest") else "right")
    for c in COMPONENTS:
        r = rep["components"][c]
        table.add_row(c, f"{r['s']:.1f}", f"{r['share']:.1%}", "; ".join(r["top"]))
    console.print(table)
    if out is not None:
        out.write_text(json.dumps(rep, indent=2) + "\n")


@bench_app.command("soak")
def bench_soak(agents: int = typer.Option(8, "--agents", min=1, max=64),
               duration: float = typer.Option(600.0, "--duration", help="simulated seconds"),
               controller: str = typer.Option("hocbf_dnmpc", "--controller", help=f"one of {_CONTROLLERS}"),
               out: Path = typer.Option(Path("runs/soak"), "--out", help="folder: soak.json and the run"),
               sample_s: float = typer.Option(5.0, "--sample-s", help="wall seconds between resource samples"),
               warmup_s: float = typer.Option(60.0, "--warmup-s", help="wall seconds before the first counted sample"),
               fault_every_s: float = typer.Option(60.0, "--fault-every-s", help="one agent partitioned for 1 s this often"),
               drop_plan: float = typer.Option(0.05, "--drop-plan", help="share of plans dropped throughout"),
               delay_ms: float = typer.Option(20.0, "--delay-ms", help="delay added to every plan"),
               record: bool = typer.Option(True, "--record/--no-record"),
               spacing_m: float = typer.Option(None, "--spacing-m",
                                               help="row spacing (default: the LJ equilibrium, 2^(1/6) sigma)")) -> None:
    """Many standing agents in lockstep over Zenoh with periodic network faults: RSS, threads and fds of every
    process at the start and the end, missed ticks, exit codes (soak.json)."""
    from .soak import soak

    try:
        res = soak(agents, duration, out, controller=controller, sample_s=sample_s, warmup_s=warmup_s,
                   fault_every_s=fault_every_s, drop_plan=drop_plan, delay_ms=delay_ms, record=record,
                   spacing_m=spacing_m)
    except (ConfigError, ValueError) as exc:
        _fail(str(exc))
    raise typer.Exit(0 if res["exit_code"] == 0 else 1)


def main() -> None:
    try:
        app()
    except KeyboardInterrupt:
        sys.exit(130)
