"""The `qlacs` command."""

from __future__ import annotations

import json
import sys
from pathlib import Path
from typing import Annotated, NoReturn, Optional

import typer
from rich.console import Console

from coordinator import cli as coordinator_cli
from deploy import bench, injector, launcher, router, status
from deploy.render import summary
from qlacs_kernel import fault_specs
from qlacs_kernel.bus import DEFAULT_LEASE_MS, BusSettings, StopFlag, close_session, open_session
from qlacs_kernel.cli_options import (
    Clock,
    Connect,
    LeaseMs,
    Listen,
    MineSpec,
    Mission,
    Secure,
    SkipUnreachable,
    Verbose,
    ZenohConfig,
    bus_settings,
    exit_with,
    fail,
    setup_logging,
)
from qlacs_kernel.errors import ConfigError, QlacsError
from qlacs_kernel.files import write_json
from qlacs_kernel.fleet import PLANNERS, resolve_entrances, robot_ids
from qlacs_kernel.keys import Keys, check_id
from qlacs_kernel.mine_gen import KINDS, MAX_ROOMS, farthest_room, generate, write_mine
from qlacs_kernel.mine_io import load_mine
from robot_agent import cli as agent_cli
from sensor_sim import cli as sensors_cli

app = typer.Typer(
    name="qlacs", no_args_is_help=True, add_completion=False, pretty_exceptions_enable=False,
    rich_markup_mode="markdown",
    help="QLACS fleet: robots that inspect an underground mine for roof cracks and toxic gas "
    "before miners go in, cooperating over Zenoh.")

PlannerOpt = Annotated[str, typer.Option(
    help="minmax: split the rooms so the slowest robot finishes first; paper: every robot a "
    "full-coverage route, the broadcast makes each skip what another inspected.")]
SeedOpt = Annotated[int, typer.Option(help="Seed: the same seed gives the same plan and "
                                      "readings.")]
EntrancesOpt = Annotated[Optional[str], typer.Option(
    help="Comma-separated start room per robot, e.g. F,C,C (default: the exits in turn).")]


def _entrances(text: str | None) -> tuple[str, ...]:
    return tuple(x.strip() for x in text.split(",") if x.strip()) if text else ()


@app.command()
def run(
    mine: MineSpec = "2ee",
    robots: Annotated[int, typer.Option(help="Number of robots (one process each).")] = 2,
    entrances: EntrancesOpt = None,
    planner: PlannerOpt = "minmax",
    time_scale: Annotated[float, typer.Option(
        help="Seconds an edge of cost 1 takes (0: as fast as possible).")] = 0.1,
    seed: SeedOpt = 1,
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
    timeout: Annotated[float, typer.Option(help="Seconds the mission may last.")] = 3600.0,
    quiet: Annotated[bool, typer.Option("--quiet", "-q", help="No progress lines.")] = False,
    verbose: Verbose = 0,
    fault: Annotated[Optional[list[str]], typer.Option(
        "--fault", metavar="SPEC", help="Inject a fault, e.g. kill:R2:after=1 or "
        "pause:R1:at=1,for=2 (repeatable; grammar in the README).")] = None,
    topology: Annotated[str, typer.Option(
        help="mesh: every robot a Zenoh peer; routed: robots are clients of the rendezvous "
        f"(for large fleets); auto: routed from {launcher.ROUTED_FROM} robots.")] = "auto",
    scenario: Annotated[Optional[Path], typer.Option(
        metavar="FILE", help="TOML file of seeded faults for a scripted experiment, e.g. "
        "kill-one.toml with seed = 7 and [[fault]] tables.")] = None,
    clock: Clock = "wall",
    secure: Secure = None,
) -> None:
    """Run a whole mission on this machine, every role its own process.

    Starts the rendezvous, the coordinator, the sensors and the robots on loopback, shows the
    progress, prints the summary and writes the report. Exits 0 only if every room was
    inspected.
    """
    setup_logging(verbose, "qlacs", secure=secure is not None)
    err_console = Console(stderr=True, highlight=False)
    emit = (lambda line: None) if quiet else (lambda line: err_console.print(line, markup=False))
    try:
        if planner not in PLANNERS:
            raise ConfigError(f"--planner {planner!r}: use one of {', '.join(PLANNERS)}")
        settings = launcher.RunSettings(
            mine=mine, robots=robots, entrances=_entrances(entrances), planner=planner,
            time_scale=time_scale, seed=seed, listen=listen, mission=mission, report=report,
            run_dir=run_dir, skip_unreachable=skip_unreachable, lease_ms=lease_ms,
            timeout_s=timeout, verbose=verbose, topology=topology, clock=clock, secure=secure,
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
        Console(highlight=False).print(summary(outcome.report, [
            f"Wall time {outcome.wall_time_s:.2f} s in all ({started}, mission run, "
            f"everything stopped).",
            f"Report: {outcome.report_path}   Logs: {outcome.run_dir / 'logs'}"]))
    raise typer.Exit(outcome.code)


@app.command()
def plan(
    mine: MineSpec = "2ee",
    robots: Annotated[int, typer.Option(help="Number of robots.")] = 2,
    entrances: EntrancesOpt = None,
    planner: PlannerOpt = "minmax",
    seed: SeedOpt = 1,
    time_budget: Annotated[Optional[float], typer.Option(
        help="Seconds the planner may search (default: until it converges).")] = None,
    skip_unreachable: SkipUnreachable = False,
    as_json: Annotated[bool, typer.Option("--json", help="Print the plan as JSON.")] = False,
) -> None:
    """Plan the routes only, no process started.

    Prints each robot's walk and cost, the makespan and a lower bound.
    """
    from coordinator.routes import make_plan, plan_json  # numpy and the planner: only here

    try:
        m = load_mine(mine, skip_unreachable=skip_unreachable)
        ids = robot_ids(robots)
        result = make_plan(m, resolve_entrances(m, ids, _entrances(entrances)), planner, seed,
                           time_budget_s=time_budget)
    except QlacsError as err:
        raise fail(err) from None
    data = plan_json(m, result)
    if as_json:
        sys.stdout.write(json.dumps(data, indent=2) + "\n")
        return
    out = Console(highlight=False)
    out.print(f"{m.name}: {len(m.rooms)} rooms, exits {', '.join(m.exits)}; planner "
              f"{planner}, seed {seed}")
    for rid in ids:
        out.print(f"  {rid} from {data['entrances'][rid]}: {'-'.join(data['routes'][rid])}  "
                  f"(cost {data['costs'][rid]:g})", soft_wrap=True)
    gap = data["makespan"] / data["lower_bound"] - 1 if data["lower_bound"] else 0
    out.print(f"makespan {data['makespan']:g}, lower bound {data['lower_bound']:g}"
              f"{' (optimal)' if gap < 1e-9 else f' ({gap * 100:.1f}% above)'}; planned in "
              f"{data['planning_time_s']:.3f} s")
    if m.unreachable:
        out.print(f"unreachable, left out: {', '.join(m.unreachable)}")


@app.command("status")
def status_cmd(
    connect: Annotated[list[str], typer.Option(
        "--connect", "-c", metavar="ENDPOINT", help="Endpoint of the "
                                               "mission's rendezvous, e.g. tcp/127.0.0.1:7447.")],
    mission: Annotated[str, typer.Option("--mission", "-m", help="Mission id.")],
    once: Annotated[bool, typer.Option("--once", help="Print one snapshot and exit.")] = False,
    as_json: Annotated[bool, typer.Option("--json", help="With --once: the snapshot as JSON.")
                       ] = False,
    listen: Listen = None,
    lease_ms: LeaseMs = DEFAULT_LEASE_MS,
    zenoh_config: ZenohConfig = None,
    secure: Secure = None,
) -> None:
    """Watch a running mission (read-only): robots and rooms, live or --once.

    Live: header, progress, robots, rooms and the last events, redrawn as they change; it
    ends when the mission does (exit 0), or on Ctrl-C (exit 0)."""
    # Live: Ctrl-C is a clean stop from the start (no traceback while the session opens).
    stop = None if once else StopFlag().install()
    setup_logging(0, "qlacs", secure=secure is not None)
    try:
        keys = Keys(check_id(mission, "mission id"))
        session = open_session(bus_settings(connect, listen, lease_ms, zenoh_config,
                                            secure=secure))
    except QlacsError as err:
        raise fail(err) from None
    console = Console(highlight=False)
    try:
        if once:
            snap = status.fetch_snapshot(session, keys, timeout=3.0)
            if snap is None:
                raise fail(ConfigError(f"no coordinator of mission {mission} answered at "
                                       f"{', '.join(connect)}: {_running_hint(secure)}"), 1)
            if as_json:
                sys.stdout.write(json.dumps(snap, indent=2) + "\n")
            else:
                console.print(status.view(snap))
            return
        code = status.live(session, keys, console, stop or StopFlag().install())
        if code:
            raise fail(ConfigError(f"no coordinator of mission {mission} answered at "
                                   f"{', '.join(connect)}: {_running_hint(secure)}"), 1)
    finally:
        close_session(session)


def _running_hint(secure: Path | None) -> str:
    return "is the mission running?" + ("" if secure else " (a mission run with --secure "
                                        "needs --secure DIR and its tls/ endpoint)")


@app.command("fault")
def fault_cmd(
    spec: Annotated[str, typer.Argument(metavar="SPEC", help="The fault, e.g. kill:R2, "
                                        "pause:R3:for=2, drop:R2:for=2 or sensor:E:tg:nan.")],
    mission: Mission,
    connect: Connect = None,
    listen: Listen = None,
    lease_ms: LeaseMs = DEFAULT_LEASE_MS,
    zenoh_config: ZenohConfig = None,
    secure: Secure = None,
) -> None:
    """Inject one fault into a running mission (grammar as `qlacs run --fault`).

    kill and pause signal a robot running on this host; drop, delay and sensor faults, and a
    kill of the coordinator or the sensors, are sent over the bus. at=S waits S seconds first.
    """
    console = Console(highlight=False)
    try:
        if not connect:
            raise ConfigError("give --connect ENDPOINT: the mission's rendezvous, e.g. "
                              "tcp/127.0.0.1:7447")
        keys = Keys(check_id(mission, "mission id"))
        setup_logging(0, "qlacs", secure=secure is not None)
        session = open_session(bus_settings(connect, listen, lease_ms, zenoh_config,
                                            secure=secure))
    except QlacsError as err:
        raise fail(err) from None
    try:
        code = injector.inject_live(spec, session, keys, ", ".join(connect),
                                    lambda line: console.print(line, markup=False),
                                    StopFlag().install())
    except QlacsError as err:
        raise fail(err) from None
    finally:
        close_session(session)
    raise typer.Exit(code)


@app.command("router")
def router_cmd(
    listen: Annotated[Optional[list[str]], typer.Option(
        "--listen", "-l", metavar="ENDPOINT",
        help="Endpoint(s) to listen on (default: tcp/127.0.0.1:7447, or tls/127.0.0.1:7447 "
        "with --secure).")
    ] = None,
    connect: Connect = None,
    lease_ms: LeaseMs = DEFAULT_LEASE_MS,
    zenoh_config: ZenohConfig = None,
    secure: Secure = None,
    verbose: Verbose = 1,
) -> None:
    """Run a rendezvous (a Zenoh router; no daemon to install) until stopped."""
    setup_logging(verbose, "router", zenoh=secure is not None, secure=secure is not None)
    default = "tls/127.0.0.1:7447" if secure else "tcp/127.0.0.1:7447"
    exit_with(lambda: router.run(BusSettings(
        mode="router", listen=tuple(listen or [default]), connect=tuple(connect or ()),
        lease_ms=lease_ms, config_file=zenoh_config,
        identity=bus_settings(None, None, lease_ms, None, secure=secure,
                              name="rendezvous").identity)))


@app.command()
def launch(
    inventory: Annotated[Path, typer.Option(
        metavar="FILE", help="hosts.toml: the hosts (ssh target, address, python), which "
        "host runs the rendezvous, the coordinator and the sensors, and the robots.")],
    mission: Annotated[Optional[str], typer.Option(help="Mission id (default: a new one).")
                       ] = None,
    run_dir: Annotated[Optional[Path], typer.Option(
        help="Directory here for the report and every process's log (default: "
        "qlacs-runs/MISSION).")] = None,
    timeout: Annotated[float, typer.Option(help="Seconds the mission may last.")] = 3600.0,
    as_json: Annotated[bool, typer.Option("--json", help="Print only the report JSON.")
                       ] = False,
    quiet: Annotated[bool, typer.Option("--quiet", "-q", help="No progress lines.")] = False,
    verbose: Verbose = 0,
) -> None:
    """Run a mission on many hosts over SSH: each process on the host the inventory names.

    Needs OpenSSH on every host, a key that logs in without a prompt, and qlacs-fleet
    installed there. Stops every remote process however it ends (Ctrl-C included), then
    prints the summary and writes the report here. Exits 0 only if every room was inspected.
    """
    from deploy import remote

    err_console = Console(stderr=True, highlight=False)
    emit = (lambda line: None) if quiet else (lambda line: err_console.print(line, markup=False))
    try:
        inv = remote.load_inventory(inventory)
        setup_logging(verbose, "qlacs", secure=inv.secure is not None)
        outcome = remote.launch(inv, emit, StopFlag().install(), mission=mission,
                                run_dir=run_dir, timeout_s=timeout)
    except QlacsError as err:
        raise fail(err) from None
    for host, lines in outcome.left_running.items():
        err_console.print(f"warning: processes of mission {outcome.mission} were still running "
                          f"on {host} and were stopped: {'; '.join(lines)}", markup=False)
    _end_of_mission(outcome, err_console, as_json, "stopped on every host",
                    f"processes started on {len(inv.hosts)} host(s)")


certs_app = typer.Typer(no_args_is_help=True, help="Certificates for the secure profile "
                        "(--secure DIR).")
app.add_typer(certs_app, name="certs")


@certs_app.command("init")
def certs_init(
    directory: Annotated[Path, typer.Argument(metavar="DIR", help="Directory to write "
                                              "(created if missing).")],
    robots: Annotated[int, typer.Option(help="Certificates for robots R1..RN.")] = 2,
    name: Annotated[Optional[list[str]], typer.Option(
        "--name", metavar="NAME", help="A certificate for one more process name, e.g. a "
        "robot id of your own (repeatable).")] = None,
) -> None:
    """Make a development CA and a certificate per process: rendezvous, coordinator,
    sensors, operator (status and fault) and each robot.

    Run it again with more robots or names to add certificates signed by the same CA.
    Copy DIR, without ca.key, to every host of the mission (each process needs ca.pem, its
    own NAME.pem and NAME.key, users.txt and fleet.json; ca.key stays where certificates are
    made)."""
    from deploy import certs  # the cryptography package: only this command needs it

    try:
        if robots < 0:
            raise ConfigError(f"--robots {robots}: must be 0 or more")
        issued, kept = certs.init(directory, robots, list(name or []))
    except QlacsError as err:
        raise fail(err) from None
    except OSError as err:
        raise fail(ConfigError(f"{err.filename or directory}: {err.strerror or err}")) from None
    console = Console(highlight=False)
    if issued:
        console.print(f"issued {len(issued)} certificate(s) in {directory}: "
                      f"{', '.join(issued)}", markup=False)
    if kept:
        console.print(f"kept {len(kept)} already there: {', '.join(kept)}", markup=False)
    console.print(f"CA: {directory / 'ca.pem'} (its key {directory / 'ca.key'} signs new "
                  "certificates: keep it off the robots)", markup=False)
    console.print(f"use: qlacs run --secure {directory}", markup=False)


mine_app = typer.Typer(no_args_is_help=True, help="Look at mine files.")
app.add_typer(mine_app, name="mine")


@mine_app.command("check")
def mine_check(
    mine: Annotated[str, typer.Argument(help="2ee, or a .json, .toml or Graphviz .dot file.")],
    skip_unreachable: SkipUnreachable = False,
    as_json: Annotated[bool, typer.Option("--json", help="Print the mine as JSON.")] = False,
) -> None:
    """Load a mine, say what is wrong with it or summarise it (rooms, exits, doors)."""
    try:
        m = load_mine(mine, skip_unreachable=skip_unreachable)
    except QlacsError as err:
        raise fail(err) from None
    closure = m.closure()
    if as_json:
        sys.stdout.write(json.dumps({
            "name": m.name, "source": m.source, "outside": m.outside, "rooms": list(m.rooms),
            "exits": list(m.exits), "edges": [list(e) for e in m.edges],
            "unreachable": list(m.unreachable), "truth": {r: dict(t) for r, t in m.truth.items()},
        }, indent=2) + "\n")
        return
    far = max(m.rooms, key=lambda r: closure.cost(r, m.outside))
    out = Console(highlight=False)
    out.print(f"{m.name} ({m.source}): {len(m.rooms)} rooms, {len(m.edges)} doors, "
              f"exits {', '.join(m.exits)}, outside {m.outside}")
    out.print(f"farthest room from the outside: {far} (cost {closure.cost(far, m.outside):g})")
    if m.truth:
        out.print(f"planted sensor truth in: {', '.join(m.truth)}")
    if m.unreachable:
        out.print(f"unreachable, left out: {', '.join(m.unreachable)}")



@mine_app.command("generate")
def mine_generate(
    kind: Annotated[str, typer.Option(
        help=f"{', '.join(KINDS)}: a room-and-pillar grid, a long main drift with side drifts, "
        "or irregular chambers and passages.")] = "grid",
    rooms: Annotated[int, typer.Option(help=f"Number of rooms (1 to {MAX_ROOMS}).")] = 100,
    exits: Annotated[int, typer.Option(help="Number of exits: rooms with a door to the "
                                       "outside.")] = 1,
    seed: Annotated[int, typer.Option(help="Seed: the same arguments give the same file.")
                    ] = 1,
    out: Annotated[Optional[Path], typer.Option(
        metavar="FILE", help="Write the mine to FILE, .json or .toml (default: print the "
        "JSON).")] = None,
) -> None:
    """Generate a mine in our format, with coordinates: a grid, a tunnel or a cave."""
    try:
        data = generate(kind, rooms, exits, seed)
        if out is None:
            sys.stdout.write(json.dumps(data, indent=2) + "\n")
            return
        write_mine(out, data)
        m = load_mine(out)
    except QlacsError as err:
        raise fail(err) from None
    far, cost = farthest_room(m)
    typer.echo(f"wrote {out}: {len(m.rooms)} rooms, {len(m.edges)} doors, {len(m.exits)} "
               f"exits, outside {m.outside}; farthest room from the outside: {far} "
               f"(cost {cost:g})")

app.add_typer(bench.app, name="bench")
app.command("coordinator")(coordinator_cli.command)
app.command("sensors")(sensors_cli.command)
app.command("agent")(agent_cli.command)


@app.command()
def experiment(
    out: Annotated[Path, typer.Option(
        "--out", metavar="DIR", help="Directory for runs.csv, runs.json, report.md, plots/ and "
        "every run's directory (must not hold an experiment already).")],
    robots: Annotated[str, typer.Option(
        help="Team sizes, comma-separated, e.g. 2,3,4 (the paper's Tables 5-7).")] = "2,3,4",
    runs: Annotated[int, typer.Option(help="Runs per planner and team size; run k has seed "
                                      "SEED + k - 1.")] = 10,
    mine: MineSpec = "2ee",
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
    seed: SeedOpt = 1,
    skip_unreachable: SkipUnreachable = False,
    timeout: Annotated[float, typer.Option(help="Seconds each mission may last.")] = 3600.0,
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
    err_console = Console(stderr=True, highlight=False)
    try:
        prepared = exp.prepare(exp.Settings(
            out=out, robots=exp.parse_robots(robots), runs=runs,
            planners=exp.parse_planners(planner), mine=mine, faults=tuple(fault or ()),
            scenario=scenario, clock=clock, time_scale=time_scale, seed=seed,
            skip_unreachable=skip_unreachable, timeout_s=timeout,
            command=("qlacs", *sys.argv[1:])))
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
        err_console.print(f"run {r['planner']}-{r['robots']}r-{r['run']} failed: "
                          f"{r['problem']}", markup=False)
    if result.interrupted:
        err_console.print(f"interrupted after {len(rows)} of {prepared.total} runs: every "
                          f"process stopped; what the finished runs gathered is in {out}",
                          markup=False)
        raise typer.Exit(launcher.EXIT_INTERRUPTED)
    raise typer.Exit(1 if failed or len(rows) < prepared.total else 0)


@app.command()
def history(
    directory: Annotated[Path, typer.Option(
        "--dir", metavar="DIR", help="Where to look for mission stores (mission.db), "
        "recursively: qlacs-runs, or an experiment's --out.")] = Path("qlacs-runs"),
    as_json: Annotated[bool, typer.Option("--json", help="Print the missions as a JSON "
                                          "list.")] = False,
    limit: Annotated[Optional[int], typer.Option(help="Show only the N newest.")] = None,
) -> None:
    """List past missions, newest first: when, mine, robots, planner, outcome, makespan."""
    from deploy import history as hist  # only this command needs it

    if limit is not None and limit < 1:
        raise fail(ConfigError(f"--limit {limit}: show at least 1 mission"))
    entries = hist.find(directory, limit)
    if as_json:
        sys.stdout.write(json.dumps(entries, indent=2) + "\n")
        return
    if not entries:
        typer.echo(f"no missions found under {directory}")
        return
    console = Console(highlight=False, width=min(Console().width, 80))
    console.print(hist.table(entries, Path.cwd()))
    if any(e["outcome"] == "unfinished" for e in entries):
        console.print("unfinished: no report (interrupted or crashed, or still running)")


@app.command()
def replay(
    run_dir: Annotated[Path, typer.Argument(
        metavar="RUN_DIR", help="A mission's run directory, e.g. qlacs-runs/MISSION.")],
    out: Annotated[Optional[Path], typer.Option(
        help="Where to write the rebuilt report and plots (default: RUN_DIR/replay).")] = None,
    as_json: Annotated[bool, typer.Option("--json", help="Print only the rebuilt report "
                                          "JSON.")] = False,
) -> None:
    """Rebuild a finished mission's report and plots from its run directory.

    Reads the mission store and its event log (nothing else: not report.json), writes
    report.json, events.jsonl, the mine with each robot's path (mission.png/.svg) and, if
    robots died, the timeline (timeline.png/.svg), and prints the summary.
    """
    from coordinator import replay as rebuilt  # the coordinator's own recovery
    from deploy import plots

    try:
        report, events, mine = rebuilt.rebuild(run_dir)
        where = out or run_dir / "replay"
        where.mkdir(parents=True, exist_ok=True)
        write_json(where / "report.json", report)
        rebuilt.write_events(events, where / rebuilt.EVENTS_FILE)
        files = plots.mission_figure(report, mine, where / "mission")
        files += plots.timeline_figure(events, where / "timeline",
                                       title=f"mission {report['mission']}")
    except (QlacsError, ValueError, OSError) as err:
        raise fail(err if isinstance(err, QlacsError) else ConfigError(
            f"cannot replay {run_dir}: {err}")) from None
    if as_json:
        sys.stdout.write(json.dumps(report, indent=2) + "\n")
        return
    Console(highlight=False).print(summary(report, [
        f"Rebuilt from {run_dir / rebuilt.STORE_FILE} and its {len(events)} events.",
        f"Written to {where}: report.json, {rebuilt.EVENTS_FILE}, "
        + ", ".join(f.name for f in files)]))


def main() -> None:
    app()
