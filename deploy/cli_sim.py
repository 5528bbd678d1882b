"""`qlacs sim`: missions of the real cores in one process, on a simulated network and clock,
under seeded fault schedules, each checked against the invariants (`deploy.sim`)."""

from __future__ import annotations

import json
import sys
from pathlib import Path
from typing import Annotated, Optional

import typer

from deploy.cli_mission import EntrancesOpt, PlannerOpt, SeedOpt, entrance_list
from deploy.sim import campaign as camp
from deploy.sim import engines, schedule
from deploy.sim.mission import SimSpec, simulate
from deploy.sim.network import Profile
from qlacs_kernel import defaults
from qlacs_kernel.comms import parse_comms
from qlacs_kernel.errors import ConfigError, QlacsError
from qlacs_kernel.fleet import robot_ids
from qlacs_kernel.io.cli_options import Comms, MineSpec, SkipUnreachable, Verbose, fail
from qlacs_kernel.io.files import write_json
from qlacs_kernel.mine_io import load_mine


def sim(
    mine: MineSpec = defaults.MINE,
    robots: Annotated[int, typer.Option(help="Number of robots.")] = defaults.ROBOTS,
    runs: Annotated[int, typer.Option(help="Missions to run, on seeds SEED, SEED+1, ...")] = 1,
    seed: SeedOpt = defaults.SEED,
    faults: Annotated[str, typer.Option(
        help="random: a seeded schedule per run (kills, freezes, cuts, restarts, sensor "
        "faults, lost messages); none; or a FILE of fault specs, one per line.")] = "random",
    fault: Annotated[Optional[list[str]], typer.Option(
        "--fault", metavar="SPEC", help="A fault for every run, as in qlacs run (kill:R2:"
        "after=1, pause:R1:at=1,for=2, sensor:E:tg:nan, robot-sensor:R2:tg:low:factor=0.1) "
        "or cut:R1+R2:at=S,for=S, loss:net:"
        "p=P,at=S,for=S (repeatable).")] = None,
    replay: Annotated[Optional[int], typer.Option(
        metavar="RUN_SEED", help="Run only the run of this seed (as a violation names it), "
        "with --fault options as its schedule (no random faults).")] = None,
    entrances: EntrancesOpt = None,
    planner: PlannerOpt = defaults.PLANNER,
    time_scale: Annotated[float, typer.Option(
        help="Simulated seconds an edge of cost 1 takes.")] = defaults.TIME_SCALE,
    time_budget: Annotated[Optional[float], typer.Option(
        help="Seconds the first plan may take (real seconds: a budget that cuts the search "
        "makes runs differ).")] = None,
    skip_unreachable: SkipUnreachable = False,
    net: Annotated[Optional[str], typer.Option(
        help="The simulated links, e.g. latency=5,jitter=2,loss=0.01,dup=0.01,reorder=0.05,"
        "lease=1000,cut-lag=10 (ms for latency, jitter and lease).")] = None,
    comms: Comms = defaults.COMMS,
    workers: Annotated[int, typer.Option(help="Processes to spread the runs over.")] = 1,
    engine: Annotated[str, typer.Option(
        help="Where the runs go: local (this machine, --workers processes) or dask (an "
        "existing Dask cluster; pip install 'qlacs-fleet[cluster]').")] = "local",
    scheduler: Annotated[Optional[str], typer.Option(
        metavar="ADDRESS", help="The Dask scheduler, e.g. tcp://host:8786 (--engine dask).")
                         ] = None,
    as_json: Annotated[bool, typer.Option("--json", help="Print the summary as JSON.")] = False,
    report: Annotated[Optional[Path], typer.Option(
        help="Write the last run's report (qlacs.report/1) to this file.")] = None,
    log: Annotated[Optional[Path], typer.Option(
        help="Write the last run's event log (what its hash is made of) to this file.")
                   ] = None,
    verbose: Verbose = 0,
) -> None:
    """Simulate missions of the real robot, coordinator and sensor cores in one process, on a
    simulated network and clock; check the invariants after each; shrink and print a replay
    command for every violation. The same seed gives the same event-log hash on any machine."""
    try:
        m = load_mine(mine, skip_unreachable=skip_unreachable)
        if runs < 1 or workers < 1:
            raise ConfigError("--runs and --workers must be 1 or more")
        engines.check(engine, scheduler)
        if time_scale < 0:
            raise ConfigError(f"--time-scale {time_scale}: must be 0 or more")
        given = tuple(schedule.parse(x) for x in fault or ())
        mode = faults
        if faults not in ("random", "none"):
            given += tuple(schedule.read_file(Path(faults)))
            mode = "given"
        schedule.check(list(given), robot_ids(robots), list(m.rooms))
        if replay is not None:
            mode, runs, first = ("given" if given else "none"), 1, replay
        else:
            first = seed
        spec = SimSpec(mine=m, mine_spec=mine, robots=robots,
                       entrances=entrance_list(entrances), planner=planner, seed=seed,
                       time_scale=time_scale, time_budget_s=time_budget,
                       profile=Profile.parse(net), comms=parse_comms(comms))
        c = camp.Campaign(spec=spec, runs=runs, seed=first, faults=mode, given=given,
                          workers=workers, engine=engine, scheduler=scheduler)
        results, wall_s = camp.timed(c)
    except QlacsError as err:
        raise fail(err) from None
    last = results[-1]
    if report is not None or log is not None or verbose or replay is not None:
        out = simulate(spec, c.schedule(last.seed), seed=last.seed, keep_log=log is not None,
                       log_text=bool(verbose))
        if report is not None:
            write_json(report, out.report or {})
        if log is not None:
            log.write_text("\n".join(out.log) + "\n")
        if verbose:
            for t, node, _level, text in out.logs:
                typer.echo(f"[t={t:8.3f}] {node}: {text}", err=True)
    s = camp.summary(c, results, wall_s)
    if as_json:
        typer.echo(json.dumps(s, indent=2))
    else:
        _show(s, results)
    raise typer.Exit(1 if s["violations"] else 0)


def _show(s: dict, results: list) -> None:
    out = sys.stdout
    for bad in s["failed_runs"]:
        out.write(f"VIOLATION in run {bad['seed']}: {bad['violations'][0]}\n")
        for more in bad["violations"][1:]:
            out.write(f"  also: {more}\n")
        out.write(f"  faults: {', '.join(bad['faults']) or 'none'}\n")
        out.write(f"  shrunk: {', '.join(bad['shrunk'] or []) or 'none'}\n")
        out.write(f"  replay: {bad['replay']}\n")
    if len(results) == 1:
        r = results[0]
        out.write(f"run {r.seed}: {'complete' if r.complete else 'NOT complete'}, entry "
                  f"{r.entry or 'none'}, makespan "
                  f"{r.makespan}, ended at t={r.end_s:.3f} s, faults: "
                  f"{', '.join(r.faults) or 'none'}\nhash {r.digest}\n")
    out.write(f"{s['runs']} run(s) on {s['mine']} with {s['robots']} robot(s), faults "
              f"{s['faults']}: {s['violations']} violation(s), {s['complete']} complete; "
              f"{s['wall_time_s']:.2f} s; campaign hash {s['campaign_hash'][:16]}\n")
    if "faded" in s:
        out.write(f"fading dropped {s['faded']} deliveries\n")
