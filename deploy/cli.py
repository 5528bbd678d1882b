"""The `qlacs` command."""

from __future__ import annotations

import json
import sys
from pathlib import Path
from typing import Annotated, Optional

import typer

from coordinator import cli as coordinator_cli
from deploy import bench, cli_bus, cli_mission, cli_sim, consoles
from deploy.cli_mission import EntrancesOpt, PlannerOpt, SeedOpt, entrance_list
from deploy.render import summary
from qlacs_kernel import defaults
from qlacs_kernel.errors import ConfigError, QlacsError
from qlacs_kernel.fleet import resolve_entrances, robot_ids
from qlacs_kernel.io.cli_options import MineSpec, SkipUnreachable, fail
from qlacs_kernel.io.files import write_json
from qlacs_kernel.mine_gen import KINDS, MAX_ROOMS, farthest_room, generate, write_mine
from qlacs_kernel.mine_io import load_mine
from robot_agent import cli as agent_cli
from sensor_sim import cli as sensors_cli

app = typer.Typer(
    name="qlacs", no_args_is_help=True, add_completion=False, pretty_exceptions_enable=False,
    rich_markup_mode="markdown",
    help="QLACS fleet: robots that inspect an underground mine for roof cracks and toxic gas "
    "before miners go in, cooperating over Zenoh.")

# Commands are listed in `qlacs --help` in the order they are registered.
app.command()(cli_mission.run)


@app.command()
def plan(
    mine: MineSpec = defaults.MINE,
    robots: Annotated[int, typer.Option(help="Number of robots.")] = defaults.ROBOTS,
    entrances: EntrancesOpt = None,
    planner: PlannerOpt = defaults.PLANNER,
    seed: SeedOpt = defaults.SEED,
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
        result = make_plan(m, resolve_entrances(m, ids, entrance_list(entrances)), planner, seed,
                           time_budget_s=time_budget)
    except QlacsError as err:
        raise fail(err) from None
    data = plan_json(m, result)
    if as_json:
        sys.stdout.write(json.dumps(data, indent=2) + "\n")
        return
    out = consoles.console()
    out.print(f"{m.name}: {len(m.rooms)} rooms, exits {', '.join(m.exits)}; planner "
              f"{planner}, seed {seed}")
    for rid in ids:
        out.print(f"  {rid} from {data['entrances'][rid]}: {'-'.join(data['routes'][rid])}  "
                  f"(cost {data['costs'][rid]:g})", soft_wrap=True)
    bound = data["certified_bound"]  # the best of three bounds, at least the plan's own
    gap = data["makespan"] / bound - 1 if bound else 0
    out.print(f"makespan {data['makespan']:g}, lower bound {bound:g}"
              f"{' (optimal)' if gap < 1e-9 else f' ({gap * 100:.1f}% above)'}; planned in "
              f"{data['planning_time_s']:.3f} s")
    if m.unreachable:
        out.print(f"unreachable, left out: {', '.join(m.unreachable)}")


app.command("status")(cli_bus.status_cmd)
app.command("fault")(cli_bus.fault_cmd)
app.command("router")(cli_bus.router_cmd)
app.command()(cli_mission.launch)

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
    """Make a development CA and a certificate per process: rendezvous, relay (the routed
    topology's rendezvous), coordinator, sensors, operator (status and fault) and each robot.

    Run it again with more robots or names to add certificates signed by the same CA.
    DIR holds every private key and ca.key: keep it where certificates are made, and give
    each host only its part, `qlacs certs export DIR NAMES OUT` (`qlacs launch` does)."""
    from deploy import certs  # the cryptography package: only this command needs it

    try:
        if robots < 0:
            raise ConfigError(f"--robots {robots}: must be 0 or more")
        issued, kept = certs.init(directory, robots, list(name or []))
    except QlacsError as err:
        raise fail(err) from None
    except OSError as err:
        raise fail(ConfigError(f"{err.filename or directory}: {err.strerror or err}")) from None
    console = consoles.console()
    if issued:
        console.print(f"issued {len(issued)} certificate(s) in {directory}: "
                      f"{', '.join(issued)}", markup=False)
    if kept:
        console.print(f"kept {len(kept)} already there: {', '.join(kept)}", markup=False)
    console.print(f"CA: {directory / 'ca.pem'} (its key {directory / 'ca.key'} signs new "
                  "certificates: keep it off the robots)", markup=False)
    console.print(f"use: qlacs run --secure {directory}", markup=False)


@certs_app.command("export")
def certs_export(
    directory: Annotated[Path, typer.Argument(metavar="DIR", help="A directory `qlacs certs "
                                              "init` made.")],
    names: Annotated[str, typer.Argument(metavar="NAME", help="The process(es) that run on "
                                         "the host, comma-separated (e.g. R1,R2).")],
    out: Annotated[Path, typer.Argument(metavar="OUT", help="Directory to write (new, or "
                                        "empty).")],
) -> None:
    """What one host needs and nothing more: the CA certificate, every public certificate of
    the fleet and its list, and the private keys of NAME only (never ca.key). Copy OUT to the
    host and give its processes `--secure OUT`."""
    from deploy import certs

    try:
        written = certs.export(directory, [n.strip() for n in names.split(",") if n.strip()],
                               out)
    except QlacsError as err:
        raise fail(err) from None
    except OSError as err:
        raise fail(ConfigError(f"{err.filename or out}: {err.strerror or err}")) from None
    keys = [p.name for p in written if p.suffix == ".key"]
    consoles.console().print(f"exported {len(written)} file(s) to {out}: private key(s) "
                             f"{', '.join(keys)}, {len(written) - len(keys)} public",
                             markup=False)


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
    out = consoles.console()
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
app.command()(cli_mission.experiment)
app.command()(cli_sim.sim)


@app.command()
def history(
    directory: Annotated[Path, typer.Option(
        "--dir", metavar="DIR", help="Where to look for mission stores (mission.db), "
        "recursively: qlacs-runs, or an experiment's --out.")] = Path("qlacs-runs"),
    as_json: Annotated[bool, typer.Option("--json", help="Print the missions as a JSON "
                                          "list.")] = False,
    limit: Annotated[Optional[int], typer.Option(help="Show only the N newest.")] = None,
) -> None:
    """List past missions, newest first: when, mine, robots, planner, entry decision,
    outcome, makespan."""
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
    console = consoles.console(width=80)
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
    consoles.console().print(summary(report, [
        f"Rebuilt from {run_dir / rebuilt.STORE_FILE} and its {len(events)} events.",
        f"Written to {where}: report.json, {rebuilt.EVENTS_FILE}, "
        + ", ".join(f.name for f in files)]))


def main() -> None:
    app()
