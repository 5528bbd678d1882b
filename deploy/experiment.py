"""`qlacs experiment`: the paper's Tables 5-7 for any mine, planners and team sizes.

Runs every (planner, team size, run) mission in turn with the launcher, each in its own run
directory `OUT/runs/<planner>-<n>r-<k>` with its own mission id; run k uses seed `seed + k - 1`
(for every planner and team size alike), so the same `--seed` gives the same experiment. A run
that fails is recorded with its problem and the experiment goes on; Ctrl-C stops the current
mission and writes what the finished runs gathered.

It writes `runs.csv` and `runs.json` (one row per run), `report.md` (per team size the paper's
table per planner, statistics, the planners side by side) and `plots/`; the writers of
report.md and runs.csv are in `deploy.experiment_report`.

Reproducibility: `report.md` keeps everything that depends on the machine's speed, on process
ids or on the date (wall times, peak RSS, mission ids, dates, the scaling figure) in its last
section, "## Measured on this machine". Above that heading every value is a function of the
command line: two experiments run with the same command (same seed) on the sim clock give
byte-identical text there. On the wall clock the mission times ("Time (s)") are measured too,
so only the rest above the heading is reproducible.
"""

from __future__ import annotations

import logging
import os
import platform
import time
from collections import deque
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from dataclasses import asdict, dataclass, replace
from pathlib import Path
from typing import Any

from coordinator.replay import EVENTS_FILE, read_events
from deploy import launcher
from deploy.experiment_report import report_markdown, runs_csv
from deploy.experiment_sim import comms_fields, comms_slug, simulated
from deploy.spec import MissionSpec
from qlacs_kernel import defaults, fault_specs
from qlacs_kernel.comms import POLICIES, parse_comms, parse_comms_list
from qlacs_kernel.entry import entry_of
from qlacs_kernel.errors import ConfigError
from qlacs_kernel.fleet import PLANNERS, robot_ids
from qlacs_kernel.io.bus import StopFlag
from qlacs_kernel.io.files import write_json
from qlacs_kernel.keys import new_mission_id
from qlacs_kernel.mine import Mine
from qlacs_kernel.mine_io import load_mine

log = logging.getLogger(__name__)

SCHEMA = "qlacs.experiment/1"


@dataclass(frozen=True)
class Settings:
    out: Path
    robots: tuple[int, ...] = (2, 3, 4)
    runs: int = 10
    planners: tuple[str, ...] = ("paper", "minmax")
    mine: str = defaults.MINE
    faults: tuple[str, ...] = ()
    scenario: Path | None = None
    clock: str = "sim"
    time_scale: float = 1.0  # the paper's times: 1 s per unit of cost
    seed: int = defaults.SEED
    skip_unreachable: bool = False
    timeout_s: float = defaults.MISSION_TIMEOUT_S
    command: tuple[str, ...] = ()
    #: The radio models to compare (`comms_axis`: labels of `qlacs_kernel.comms`), and what
    #: runs the missions: processes (`qlacs run`'s launcher) or sim (`qlacs sim`'s cores in
    #: this process, `deploy.experiment_sim`: the one that runs visibility so far).
    comms: tuple[str, ...] = (defaults.COMMS,)
    engine: str = "processes"


@dataclass
class Result:
    data: dict[str, Any]  # what runs.json holds
    interrupted: bool


def parse_robots(text: str) -> tuple[int, ...]:
    """"2,3,4" -> (2, 3, 4); anything else is a ConfigError naming the bad part."""
    sizes: list[int] = []
    for part in (x.strip() for x in text.split(",")):
        if not part.isdecimal():
            raise ConfigError(f"--robots {text!r}: {part!r} is not a team size; give "
                              "whole numbers like 2,3,4")
        n = int(part)
        if n < 1:
            raise ConfigError(f"--robots {text!r}: a team needs at least 1 robot")
        if n in sizes:
            raise ConfigError(f"--robots {text!r}: {n} is given twice")
        sizes.append(n)
    return tuple(sizes)


ENGINES = ("processes", "sim")


def comms_axis(text: str, policies: str | None = None) -> tuple[str, ...]:
    """The radio models of an experiment, as labels: ``--comms`` (a list,
    `comms.parse_comms_list`) crossed with ``--policy carry,recall`` for each visibility
    model that names no policy itself (full has none)."""
    wanted = [x.strip() for x in policies.split(",")] if policies else None
    for name in wanted or ():
        if name not in POLICIES:
            raise ConfigError(f"--policy {policies!r}: {name!r} is not a policy; use "
                              f"{', '.join(POLICIES)} (comma-separated)")
    labels: list[str] = []
    for text_of, spec in parse_comms_list(text):
        named = spec.full or "policy=" in text_of or wanted is None
        for policy in [spec.policy] if named else wanted or ():
            label = replace(spec, policy=policy).label
            if label not in labels:
                labels.append(label)
    return tuple(labels)


def parse_planners(text: str) -> tuple[str, ...]:
    names = [x.strip() for x in text.split(",")]
    for name in names:
        if name not in PLANNERS:
            raise ConfigError(f"--planner {text!r}: {name!r} is not a planner; use "
                              f"{', '.join(PLANNERS)} (comma-separated)")
    if len(set(names)) != len(names):
        raise ConfigError(f"--planner {text!r}: a planner is given twice")
    return tuple(names)


@dataclass(frozen=True)
class Prepared:
    """Checked settings: the mine, and the faults of every (team size, seed)."""

    s: Settings
    mine: Mine
    faults: dict[tuple[int, int], tuple]

    @property
    def total(self) -> int:
        return len(self.s.planners) * len(self.s.robots) * len(self.s.comms) * self.s.runs


def prepare(s: Settings) -> Prepared:
    """Check everything a user can get wrong before any process starts (ConfigError)."""
    if s.runs < 1:
        raise ConfigError(f"--runs {s.runs}: at least 1 run is needed")
    if s.engine not in ENGINES:
        raise ConfigError(f"--engine {s.engine!r}: use {' or '.join(ENGINES)}")
    radio = [c for c in s.comms if not parse_comms(c).full]
    if radio and s.engine != "sim":
        raise ConfigError(f"--comms {radio[0]}: real processes cannot run visibility yet; "
                          "add --engine sim (the simulator runs the same cores)")
    MissionSpec(clock=s.clock, time_scale=s.time_scale, timeout_s=s.timeout_s)  # checks them
    if s.out.exists() and not s.out.is_dir():
        raise ConfigError(f"--out {s.out}: is a file, not a directory")
    if (s.out / "runs.json").exists() or (s.out / "runs").exists():
        raise ConfigError(f"--out {s.out}: already holds an experiment; give a new directory")
    mine = load_mine(s.mine, skip_unreachable=s.skip_unreachable)
    specs: dict[tuple[int, int], tuple] = {}
    for n in s.robots:
        for k in range(1, s.runs + 1):
            seed = s.seed + k - 1
            specs[n, seed] = fault_specs.collect(list(s.faults), s.scenario, robot_ids(n), seed)
            # Each run's mission, checked as `qlacs run` checks it (its faults on this clock
            # and this mine, its entrances).
            MissionSpec(mine=s.mine, robots=n, time_scale=s.time_scale, seed=seed,
                        clock=s.clock, faults=specs[n, seed], timeout_s=s.timeout_s,
                        skip_unreachable=s.skip_unreachable).check_mine(mine)
    try:
        s.out.mkdir(parents=True, exist_ok=True)
    except OSError as err:
        raise ConfigError(f"--out {s.out}: cannot create it: {err.strerror}") from None
    return Prepared(s, mine, specs)


def run(p: Prepared, stop: StopFlag, step: Callable[[int, str], None],
        note: Callable[[str], None]) -> Result:
    """Run every mission in turn, then write the files: also after Ctrl-C, or an error that
    ends the experiment early, with what the finished runs gathered.

    `step(done, label)` is told before each run and at the end; `note(text)` gets a line per
    failed run (with the mission's last progress lines)."""
    s = p.s
    started = time.time()
    rows: list[dict[str, Any]] = []
    reports: dict[tuple[str, int], tuple[dict, Path]] = {}  # the run to draw per team
    interrupted = True  # until the missions say otherwise
    try:
        interrupted = _missions(p, stop, step, note, rows, reports)
    finally:
        data = {"schema": SCHEMA, "command": list(s.command), "settings": settings_json(s),
                "interrupted": interrupted, "started_at": _iso(started), "finished_at": None,
                "host": platform.node(), "cpus": os.cpu_count(), "runs": rows}
        (s.out / "runs.csv").write_text(runs_csv(rows))
        plots = draw_plots(p, rows, reports, note)
        data["plots"] = [str(x.relative_to(s.out)) for x in plots]
        data["finished_at"] = _iso(time.time())
        write_json(s.out / "runs.json", data)
        (s.out / "report.md").write_text(report_markdown(data, p.mine.name, plots, s.out))
    return Result(data, interrupted)


def _missions(p: Prepared, stop: StopFlag, step: Callable[[int, str], None],
              note: Callable[[str], None], rows: list[dict[str, Any]],
              reports: dict[tuple[str, int], tuple[dict, Path]]) -> bool:
    """Run the missions, appending a row each; whether a stop cut the experiment short."""
    s = p.s
    prefix = new_mission_id()
    todo = [(pl, n, c, k) for pl in s.planners for n in s.robots for c in s.comms
            for k in range(1, s.runs + 1)]
    for done, (planner, n, comms, k) in enumerate(todo):
        if stop.is_set():
            return True
        axis = len(s.comms) > 1
        step(done, f"{planner}, {n} robots{f', {comms}' if axis else ''}, run {k}/{s.runs}")
        seed = s.seed + k - 1
        name = f"{planner}-{n}r-{comms_slug(comms)}-{k}" if axis else f"{planner}-{n}r-{k}"
        lines: deque[str] = deque(maxlen=5)  # the mission's last progress lines
        if s.engine == "sim":
            outcome = simulated(p.mine, s, planner, n, comms, seed, p.faults[n, seed],
                                f"{prefix}-{name}", s.out / "runs" / name)
        else:
            outcome = launcher.run(launcher.RunSettings(
                mine=s.mine, robots=n, planner=planner, time_scale=s.time_scale, seed=seed,
                mission=f"{prefix}-{name}", run_dir=s.out / "runs" / name,
                skip_unreachable=s.skip_unreachable, timeout_s=s.timeout_s,
                faults=p.faults[n, seed], clock=s.clock), lines.append, stop)
        if outcome.code == launcher.EXIT_INTERRUPTED:
            return True  # that mission is not finished: it is left out
        row = run_row(planner, n, k, seed, outcome, comms)
        rows.append(row)
        if row["problem"]:
            note(f"run {name} failed: {row['problem']}"
                 + "".join(f"\n  {line}" for line in lines))
        report = outcome.report
        if report is not None and ((planner, n) not in reports or (
                row["complete"] and not reports[planner, n][0].get("complete"))):
            reports[planner, n] = (report, outcome.run_dir)  # the first completed, if any
    step(len(todo), "done")
    return False


def settings_json(s: Settings) -> dict[str, Any]:
    d = asdict(s)
    d.pop("command")
    return d | {"out": str(s.out), "scenario": str(s.scenario) if s.scenario else None,
                "robots": list(s.robots), "planners": list(s.planners),
                "faults": list(s.faults), "comms": list(s.comms)}


def run_row(planner: str, n: int, k: int, seed: int, outcome: launcher.Outcome,
            comms: str = defaults.COMMS) -> dict[str, Any]:
    """One run's row (`experiment_report.FIELDS`) from the launcher's outcome, with its radio
    model's columns (`experiment_sim.comms_fields`)."""
    r = outcome.report or {}
    robots = r.get("robots") or []
    learning = [x["learning_bytes"] for x in robots if x.get("learning_bytes") is not None]
    rss = [x["rss_bytes"] for x in robots if x.get("rss_bytes")]
    problem = outcome.problem
    if problem is None and outcome.report is None:
        problem = f"no report (exit code {outcome.code})"
    elif problem is None and r.get("aborted"):
        problem = f"aborted: {r['aborted']}"
    elif problem is None and not r.get("complete"):
        problem = f"not every room was inspected: missed {','.join(r.get('missed') or [])}"
    return {
        "planner": planner, "robots": n, "run": k, "seed": seed, "mission": outcome.mission,
        "complete": bool(r.get("complete")),
        # A run that found a hazard, or could not trust a reading, ran fine: its decision
        # says what it found (do-not-enter, not-cleared), not a problem.
        "entry_decision": entry_of(r)["decision"] if outcome.report is not None else None,
        "makespan": r.get("makespan"),
        "lower_bound": r.get("lower_bound"),
        "mission_time_s": (r["sim_time_s"] if r.get("sim_time_s") is not None
                           else r.get("wall_time_s")),
        "wall_time_s": outcome.wall_time_s,
        "learning_bytes": sum(learning) if learning else None,
        "peak_rss_mb": round(max(rss) / 2**20, 1) if rss else None,
        "inspected": {x["id"]: list(x.get("inspected") or []) for x in robots},
        "duplicates": len(r["duplicates"]) if "duplicates" in r else None,
        "missed": len(r["missed"]) if "missed" in r else None,
        "failures": len(r["failures"]) if "failures" in r else None,
        "deaths": sum(x.get("status") == "dead" for x in robots) if robots else None,
        "run_dir": str(outcome.run_dir), "problem": problem,
    } | comms_fields(comms, outcome.report)


def _iso(t: float) -> str:
    return time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime(t))


def draw_plots(p: Prepared, rows: list[dict[str, Any]],
               reports: dict[tuple[str, int], tuple[dict, Path]],
               note: Callable[[str], None]) -> list[Path]:
    """OUT/plots: scaling (every run), per (planner, team) a mission figure and, with faults,
    a timeline. A figure that cannot be drawn is a note, never the loss of the tables."""
    try:
        from deploy import plots  # matplotlib: only here
    except ImportError as err:
        note(f"no plots: {err}")
        return []
    folder = p.s.out / "plots"
    folder.mkdir(parents=True, exist_ok=True)
    made: list[Path] = []

    def draw(what: str, fn: Callable[[], list[Path]]) -> None:
        try:
            made.extend(fn())
        except Exception as err:  # noqa: BLE001 - a broken figure must not cost the tables
            log.warning("plot %s failed", what, exc_info=True)
            note(f"plot {what} failed: {err}")

    scaling = [{"robots": r["robots"], "planner": r["planner"], "makespan": r["makespan"],
                "wall_time_s": r["wall_time_s"], "memory_mb": r["peak_rss_mb"]}
               for r in rows if r["makespan"] is not None]
    if scaling:
        draw("scaling", lambda: plots.scaling_figure(scaling, folder / "scaling"))
    if len(p.s.comms) > 1 or p.s.comms != ("full",):
        from deploy.plots_comms import comms_figure

        radio = [{k: r.get(k) for k in ("comms_range", "policy", "complete", "makespan",
                                        "results_at_base_s", "rooms_at_base")} for r in rows]
        if radio:
            draw("comms", lambda: comms_figure(radio, folder / "comms", title=p.mine.name))
    for (planner, n), (report, run_dir) in reports.items():
        stem = f"{planner}-{n}r"
        draw(f"mission-{stem}", lambda r=report, st=stem: plots.mission_figure(
            r, p.mine, folder / f"mission-{st}"))
        if p.s.faults or p.s.scenario:
            events = read_events(run_dir / EVENTS_FILE)
            if events is not None:
                draw(f"timeline-{stem}", lambda e=events, st=stem, t=f"{planner}, {n} robots":
                     plots.timeline_figure(e, folder / f"timeline-{st}", title=t))
    return sorted(made)


@contextmanager
def progress_bar(console: Any, total: int, enabled: bool
                 ) -> Iterator[tuple[Callable[[int, str], None], Callable[[str], None]]]:
    """(step, note) for `run`: a rich bar on `console` (runs done / total and the current
    one), notes printed above it; with `enabled` False, nothing at all."""
    if not enabled:
        yield (lambda done, label: None), (lambda text: None)
        return
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn

    with Progress(TextColumn("{task.description}"), BarColumn(), MofNCompleteColumn(),
                  TimeElapsedColumn(), console=console) as bar:
        task = bar.add_task("starting", total=total)
        yield ((lambda done, label: bar.update(task, completed=done, description=label)),
               (lambda text: bar.console.print(text, markup=False, highlight=False)))
