"""The mission commands of `qlacs`: `run` (every process on this machine), `launch` (on the
hosts of an inventory, over SSH) and `experiment` (many runs), and the options they share with
`plan`. Both `run` and `launch` build their processes from one `deploy.spec.MissionSpec`."""

from __future__ import annotations

import json
import sys
from pathlib import Path
from typing import Annotated, NoReturn, Optional

import typer
from rich.console import Console

from deploy import consoles, launcher
from deploy.render import summary
from qlacs_kernel import defaults, fault_specs
from qlacs_kernel.errors import QlacsError
from qlacs_kernel.fleet import robot_ids
from qlacs_kernel.io.bus import StopFlag
from qlacs_kernel.io.cli_options import (
    Clock,
    Comms,
    MineSpec,
    Secure,
    SkipUnreachable,
    Verbose,
    fail,
    setup_logging,
)

LogsOpt = Annotated[int, typer.Option(
    "--verbose", "-v", count=True, help="Every process logs to RUN_DIR/logs/NAME.log "
    "(coordinator, sensors, R1...) at INFO; -v: this command logs at INFO too; -vv: every "
    "log at DEBUG.")]
ForceOpt = Annotated[bool, typer.Option(
    "--force", help="Start a fleet even with more robots than rooms, or more than this "
    "machine's memory holds (the estimate: 41 MB per robot process, measured).")]
PlannerOpt = Annotated[str, typer.Option(
    help="minmax: split the rooms so the slowest robot finishes first; paper: every robot a "
    "full-coverage route, the broadcast makes each skip what another inspected.")]
SeedOpt = Annotated[int, typer.Option(help="Seed: the same seed gives the same plan and "
                                      "readings.")]
EntrancesOpt = Annotated[Optional[str], typer.Option(
    help="Comma-separated start room per robot, e.g. F,C,C (default: the exits in turn).")]


def entrance_list(text: str | None) -> tuple[str, ...]:
    return tuple(x.strip() for x in text.split(",") if x.strip()) if text else ()


def run(
    mine: MineSpec = defaults.MINE,
    robots: Annotated[int, typer.Option(help="Number of robots (one process each).")
                      ] = defaults.ROBOTS,
    entrances: EntrancesOpt = None,
    planner: PlannerOpt = defaults.PLANNER,
    time_scale: Annotated[float, typer.Option(
        help="Seconds an edge of cost 1 takes (0: as fast as possible).")] = defaults.TIME_SCALE,
    seed: SeedOpt = defaults.SEED,
    listen: Annotated[Optional[str], typer.Option(
        help="Endpoint of the rendezvous (default: a free loopback port).")] = None,
    mission: Annotated[Optional[str], typer.Option(help="Mission id (default: a new one).")
                       ] = None,
    report: Annotated[Optional[Path], typer.Option(
        help="Where to write the report (default: RUN_DIR/report.json).")] = None,
    run_dir: Annotated[Optional[Path], typer.Option(
        help="Directory for the report and the logs (default: qlacs-runs/MISSION).")] = None,
    as_json: Annotated[bool, typer.Option("--json", help="Print only the report JSON on "
                                          "stdout (progress and logs on stderr).")] = False,
    skip_unreachable: SkipUnreachable = False,
    lease_ms: Annotated[Optional[int], typer.Option(
        "--lease-ms", help="Zenoh lease of every process in ms: how soon a frozen process or "
        "a cut link is noticed (default: 1000, plus 1000 per 8 robots per CPU core beyond "
        "the first 8).", envvar="QLACS_LEASE_MS")] = None,
    timeout: Annotated[float, typer.Option(help="Seconds the mission may last.")
                       ] = defaults.MISSION_TIMEOUT_S,
    quiet: Annotated[bool, typer.Option("--quiet", "-q", help="No progress lines.")] = False,
    verbose: LogsOpt = 0,
    fault: Annotated[Optional[list[str]], typer.Option(
        "--fault", metavar="SPEC", help="Inject a fault, e.g. kill:R2:after=1, "
        "pause:R1:at=1,for=2 or robot-sensor:R2:tg:low:factor=0.1 (repeatable; grammar in the "
        "README).")] = None,
    topology: Annotated[str, typer.Option(
        help="mesh: every robot a Zenoh peer; routed: robots are clients of the rendezvous "
        f"(for large fleets); auto: routed from {launcher.ROUTED_FROM} robots.")] = "auto",
    scenario: Annotated[Optional[Path], typer.Option(
        metavar="FILE", help="TOML file of seeded faults for a scripted experiment, e.g. "
        "kill-one.toml with seed = 7 and [[fault]] tables.")] = None,
    clock: Clock = defaults.CLOCK,
    secure: Secure = None,
    force: ForceOpt = False,
    comms: Comms = defaults.COMMS,
) -> None:
    """Run a whole mission on this machine, every role its own process.

    Starts the rendezvous, the coordinator, the sensors and the robots on loopback, shows the
    progress, prints the summary (the entry decision first) and writes the report. Exits,
    first match wins: 4 do not enter (a room is unsafe), 3 aborted, 1 rooms not inspected,
    5 rooms inconclusive, 0 clear; 2 a bad option or mine, 130 interrupted.

    Logs: each process's in RUN_DIR/logs/ (coordinator.log, sensors.log, R1.log, ...;
    RUN_DIR defaults to qlacs-runs/MISSION), and the report in RUN_DIR/report.json.
    """
    setup_logging(verbose, "qlacs", secure=secure is not None)
    err_console = consoles.console(stderr=True)
    emit = (lambda line: None) if quiet else (lambda line: err_console.print(line, markup=False))
    try:
        settings = launcher.RunSettings(
            mine=mine, robots=robots, entrances=entrance_list(entrances), planner=planner,
            time_scale=time_scale, seed=seed, listen=listen, mission=mission, report=report,
            run_dir=run_dir, skip_unreachable=skip_unreachable, lease_ms=lease_ms,
            timeout_s=timeout, verbose=verbose, topology=topology, clock=clock, secure=secure,
            force=force, comms=comms,
            faults=fault_specs.collect(fault or [], scenario, robot_ids(robots), seed))
        outcome = launcher.run(settings, emit, StopFlag().install())
    except QlacsError as err:
        raise fail(err) from None
    saved = f"; what was gathered is in {outcome.report_path}" if outcome.report else ""
    _end_of_mission(outcome, err_console, as_json, f"stopped{saved}", "processes started")


def _end_of_mission(outcome, err_console: Console, as_json: bool, stopped: str,
                    started: str) -> NoReturn:
    """The end of `qlacs run` and `qlacs launch`: the interruption, the problem, then the
    report (JSON, or the summary); exits with the mission's code."""
    if outcome.code == launcher.EXIT_INTERRUPTED:
        if as_json and outcome.report is not None:  # what was gathered, marked interrupted
            sys.stdout.write(json.dumps(outcome.report, indent=2) + "\n")
        err_console.print(f"interrupted: every process of mission {outcome.mission} {stopped}"
                          f"; logs in {outcome.run_dir / 'logs'}", markup=False)
        raise typer.Exit(outcome.code)
    if outcome.problem:
        err_console.print(f"qlacs: error: {outcome.problem}", markup=False)
    if outcome.report is None:
        raise typer.Exit(outcome.code or 1)
    if as_json:
        sys.stdout.write(json.dumps(outcome.report, indent=2) + "\n")
    else:
        consoles.console().print(summary(outcome.report, [
            f"Wall time {outcome.wall_time_s:.2f} s in all ({started}, mission run, "
            f"everything stopped).",
            f"Report: {outcome.report_path}   Logs: {outcome.run_dir / 'logs'}"]))
    raise typer.Exit(outcome.code)


def launch(
    inventory: Annotated[Path, typer.Option(
        metavar="FILE", help="hosts.toml: the hosts (ssh target, address, python), which "
        "host runs the rendezvous, the coordinator and the sensors, and the robots.")],
    mission: Annotated[Optional[str], typer.Option(help="Mission id (default: a new one).")
                       ] = None,
    run_dir: Annotated[Optional[Path], typer.Option(
        help="Directory here for the report and every process's log (default: "
        "qlacs-runs/MISSION).")] = None,
    timeout: Annotated[float, typer.Option(help="Seconds the mission may last.")
                       ] = defaults.MISSION_TIMEOUT_S,
    as_json: Annotated[bool, typer.Option("--json", help="Print only the report JSON.")
                       ] = False,
    quiet: Annotated[bool, typer.Option("--quiet", "-q", help="No progress lines.")] = False,
    verbose: LogsOpt = 0,
    force: ForceOpt = False,
) -> None:
    """Run a mission on many hosts over SSH: each process on the host the inventory names.

    Needs OpenSSH on every host, a key that logs in without a prompt, and qlacs-fleet
    installed there. Stops every remote process however it ends (Ctrl-C included), then
    prints the summary and writes the report here. Exits as `qlacs run` does: 4 do not enter,
    3 aborted, 1 rooms not inspected, 5 inconclusive, 0 clear.

    Logs: each process's, copied here, in RUN_DIR/logs/ (RUN_DIR defaults to
    qlacs-runs/MISSION), and the report in RUN_DIR/report.json.
    """
    from deploy import remote

    err_console = consoles.console(stderr=True)
    emit = (lambda line: None) if quiet else (lambda line: err_console.print(line, markup=False))
    try:
        inv = remote.load_inventory(inventory)
        setup_logging(verbose, "qlacs", secure=inv.secure is not None)
        outcome = remote.launch(inv, emit, StopFlag().install(), mission=mission,
                                run_dir=run_dir, timeout_s=timeout, force=force,
                                verbose=verbose)
    except QlacsError as err:
        raise fail(err) from None
    for host, lines in outcome.left_running.items():
        err_console.print(f"warning: processes of mission {outcome.mission} were still running "
                          f"on {host} and were stopped: {'; '.join(lines)}", markup=False)
    _end_of_mission(outcome, err_console, as_json, "stopped on every host",
                    f"processes started on {len(inv.hosts)} host(s)")


def experiment(
    out: Annotated[Path, typer.Option(
        "--out", metavar="DIR", help="Directory for runs.csv, runs.json, report.md, plots/ and "
        "every run's directory (must not hold an experiment already).")],
    robots: Annotated[str, typer.Option(
        help="Team sizes, comma-separated, e.g. 2,3,4 (the paper's Tables 5-7).")] = "2,3,4",
    runs: Annotated[int, typer.Option(help="Runs per planner and team size; run k has seed "
                                      "SEED + k - 1.")] = 10,
    mine: MineSpec = defaults.MINE,
    planner: Annotated[str, typer.Option(
        help="Planners to compare, comma-separated: paper, minmax.")] = "paper,minmax",
    fault: Annotated[Optional[list[str]], typer.Option(
        "--fault", metavar="SPEC", help="A fault injected in every run, e.g. kill:R2:after=1 "
        "(repeatable; grammar as `qlacs run`).")] = None,
    scenario: Annotated[Optional[Path], typer.Option(
        metavar="FILE", help="TOML file of seeded faults, as `qlacs run --scenario`.")] = None,
    clock: Annotated[str, typer.Option(
        help="sim: on a shared discrete-event clock, as fast as the processes go (the same "
        "seed gives the same report.md); wall: robots travel in real time.")] = "sim",
    time_scale: Annotated[float, typer.Option(
        help="Seconds an edge of cost 1 takes (1: times read like the paper's Tables 5-7; on "
        "the wall clock a run then lasts its makespan in seconds).")] = 1.0,
    seed: SeedOpt = defaults.SEED,
    skip_unreachable: SkipUnreachable = False,
    timeout: Annotated[float, typer.Option(help="Seconds each mission may last.")
                       ] = defaults.MISSION_TIMEOUT_S,
    comms: Annotated[str, typer.Option(
        metavar="MODELS", help="Radio models to compare, comma-separated, e.g. full,"
        "visibility:max=20,visibility:max=10 (each as `qlacs sim --comms`; docs/comms.md); "
        "visibility needs --engine sim.")] = defaults.COMMS,
    policy: Annotated[Optional[str], typer.Option(
        metavar="POLICIES", help="carry,recall: run each visibility model that names no "
        "policy under each (recall: today's policy before issue 15, the comparator).")] = None,
    engine: Annotated[str, typer.Option(
        help="processes: every mission as `qlacs run` starts it; sim: `qlacs sim`'s cores in "
        "this process (simulated seconds; the only one that runs visibility yet).")
                      ] = "processes",
    as_json: Annotated[bool, typer.Option("--json", help="Print runs.json on stdout.")
                       ] = False,
    quiet: Annotated[bool, typer.Option("--quiet", "-q", help="No progress bar.")] = False,
    verbose: Verbose = 0,
) -> None:
    """Compare planners and team sizes over many missions, like the paper's Tables 5-7.

    Runs every (planner, robots, run) mission in turn and writes OUT/runs.csv, runs.json,
    report.md (the paper's tables, statistics, the planners side by side) and plots/. Exits
    0 if every run completed, 1 if one did not, 130 on Ctrl-C (the finished runs are written).
    """
    from deploy import experiment as exp  # only this command needs it

    setup_logging(verbose, "qlacs")
    err_console = consoles.console(stderr=True)
    try:
        prepared = exp.prepare(exp.Settings(
            out=out, robots=exp.parse_robots(robots), runs=runs,
            planners=exp.parse_planners(planner), mine=mine, faults=tuple(fault or ()),
            scenario=scenario, clock=clock, time_scale=time_scale, seed=seed,
            skip_unreachable=skip_unreachable, timeout_s=timeout,
            command=("qlacs", *sys.argv[1:]), comms=exp.comms_axis(comms, policy),
            engine=engine))
        stop = StopFlag().install()
        with exp.progress_bar(err_console, prepared.total, not quiet) as (step, note):
            result = exp.run(prepared, stop, step, note)
    except QlacsError as err:
        raise fail(err) from None
    rows = result.data["runs"]
    failed = [r for r in rows if r["problem"]]
    if as_json:
        sys.stdout.write(json.dumps(result.data, indent=2) + "\n")
    else:
        typer.echo(f"{len(rows) - len(failed)} of {prepared.total} runs completed; wrote "
                   f"{out / 'report.md'}, {out / 'runs.csv'}, {out / 'runs.json'} and "
                   f"{len(result.data['plots'])} plot file(s) in {out / 'plots'}")
    for r in failed if quiet else []:  # without --quiet, each was shown as it happened
        err_console.print(f"run {Path(r['run_dir']).name} failed: {r['problem']}",
                          markup=False)
    if result.interrupted:
        err_console.print(f"interrupted after {len(rows)} of {prepared.total} runs: every "
                          f"process stopped; what the finished runs gathered is in {out}",
                          markup=False)
        raise typer.Exit(launcher.EXIT_INTERRUPTED)
    raise typer.Exit(1 if failed or len(rows) < prepared.total else 0)
