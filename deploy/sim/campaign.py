"""A `qlacs sim` campaign: K missions, each on its own seed and fault schedule, each checked
against the invariants (`deploy.sim.invariants`); a violation is shrunk to the fewest faults
that still break it and comes with the command that replays it exactly.

Run i of a campaign with seed S runs on seed S + i: the network's draws and the random
schedule come from it (from separate generators, so a schedule given as ``--fault`` options
replays on the same network). Runs are independent, so they spread over worker processes
(`--workers`) or a Dask cluster (`--engine dask`, `deploy.sim.engines`) and give the same
results wherever they ran, in the order of their seeds.
"""

from __future__ import annotations

import hashlib
import os
import shlex
import time
import traceback
from collections.abc import Iterator
from dataclasses import dataclass
from functools import cached_property
from pathlib import Path

from deploy.sim import engines, invariants
from deploy.sim.mission import SimSpec, simulate
from deploy.sim.schedule import random_schedule
from qlacs_kernel import overdue
from qlacs_kernel.entry import DECISIONS
from qlacs_kernel.fault_specs import FaultSpec
from qlacs_kernel.fleet import robot_ids

#: A shrink tries at most this many smaller schedules.
SHRINK_TRIES = 64


@dataclass(frozen=True)
class Campaign:
    spec: SimSpec
    runs: int = 1
    seed: int = 1
    faults: str = "random"  # random | none | given (the `given` list)
    given: tuple[FaultSpec, ...] = ()
    workers: int = 1
    engine: str = "local"  # local (this process, or --workers processes) | dask
    scheduler: str | None = None  # the Dask scheduler's address, for the dask engine
    #: Random faults fall in the first this many seconds after the plan; None: the mission's
    #: planned length and a little after (`mission_horizon`).
    horizon_s: float | None = None

    def schedule(self, seed: int) -> list[FaultSpec]:
        base = list(self.given)
        if self.faults == "random":
            base += random_schedule(seed, robot_ids(self.spec.robots), list(self.spec.mine.rooms),
                                    self.horizon)
        return base

    @cached_property
    def horizon(self) -> float:
        return self.horizon_s if self.horizon_s is not None else mission_horizon(self.spec)


def mission_horizon(spec: SimSpec) -> float:
    """The planned mission's length in simulated seconds, and 2 s more. (The memoised
    planner: the coordinator's core of the first run gets this very plan.)"""
    from deploy.sim import memo
    from qlacs_kernel.fleet import resolve_entrances

    ids = robot_ids(spec.robots)
    plan = memo.plan(spec.mine, resolve_entrances(spec.mine, ids, spec.entrances), spec.planner,
                     spec.seed, time_budget_s=spec.time_budget_s)
    return plan.makespan * spec.time_scale + 2.0


@dataclass
class RunResult:
    seed: int
    digest: str
    violations: list[str]
    faults: list[str]
    end_s: float
    complete: bool
    makespan: float | None
    shrunk: list[str] | None = None
    entry: str | None = None  # the report's entry decision (clear, do-not-enter, not-cleared)
    faded: int = 0  # deliveries SubT's fading dropped (--comms visibility:...,fading=)


def _check(c: Campaign, faults: list[FaultSpec], seed: int):
    """Simulate and check: (outcome or None, violations). A core that raises is a process
    that crashed: a violation of its own."""
    try:
        out = simulate(c.spec, faults, seed=seed)
    except Exception as exc:  # a bug in a core (or the world): reported with its seed
        where = traceback.extract_tb(exc.__traceback__)[-1]
        return None, [invariants.Violation(
            "no core raises", f"{type(exc).__name__}: {exc} at {Path(where.filename).name}:"
            f"{where.lineno}")]
    net = c.spec.profile
    lossy = bool(net.loss or net.dup or net.reorder or c.spec.comms.fading)  # fading: loss
    return out, invariants.check(out, c.spec.mine, c.spec.seed, lossy) + _too_long(out, c)


def run_one(c: Campaign, seed: int) -> RunResult:
    faults = c.schedule(seed)
    out, found = _check(c, faults, seed)
    if out is None:
        return RunResult(seed=seed, digest="", violations=[str(x) for x in found],
                         faults=[f.label for f in faults], end_s=0.0, complete=False,
                         makespan=None, shrunk=[f.label for f in shrink(
                             c, seed, faults, found[0].invariant)])
    result = RunResult(seed=seed, digest=out.digest, violations=[str(x) for x in found],
                       faults=[f.label for f in faults], end_s=round(out.end_s, 6),
                       complete=bool(out.report and out.report["complete"]),
                       makespan=out.report["makespan"] if out.report else None,
                       entry=out.report.get("entry_decision") if out.report else None,
                       faded=out.comms.get("faded", 0))
    if found:
        result.shrunk = [f.label for f in shrink(c, seed, faults, found[0].invariant)]
    return result


def _too_long(out, c: Campaign) -> list[invariants.Violation]:
    """The mission ends within a bound in simulated time: three planned makespans, every
    fault's span, and a minute for leases, re-plans and the robots' waits."""
    r = out.report
    if r is None or out.plan_t is None or r.get("planned_makespan") is None:
        return []
    spans = sum((f.duration or 0.0) for f in out.faults)
    bound = 3 * r["planned_makespan"] * c.spec.time_scale + spans + 60.0
    walk = [(room, r["planned_makespan"]) for room in c.spec.mine.rooms]  # at most
    # A robot hung for good (its token up) is found stuck only once past its due time.
    hangs = len({f.target for f in out.faults if f.action == "hang" and f.duration is None})
    bound += hangs * (overdue.due_at(0.0, walk, 1, c.spec.time_scale)
                      + overdue.stuck_margin(int(c.spec.profile.lease_s * 1000)))
    if not c.spec.comms.full:
        # A robot out of contact is waited for until it is overdue, and each robot the
        # schedule kills out there is found only then: the re-planned work, up to a plan's
        # length again, starts at that robot's due time. (Found: a generated tunnel, max=5,
        # run 771, a kill and a robot's slow sensor took 148.6 s against a bound of 143.1.)
        kills = len({f.target for f in out.faults if f.action == "kill"})
        bound += (1 + kills) * overdue.due_at(0.0, walk, 1, c.spec.time_scale)
    took = out.end_s - out.plan_t
    if took > bound:
        return [invariants.Violation("it ends", f"took {took:.1f} s after the plan, bound "
                                     f"{bound:.1f} s")]
    return []


def shrink(c: Campaign, seed: int, faults: list[FaultSpec], invariant: str
           ) -> list[FaultSpec]:
    """Remove faults one at a time while the run still breaks `invariant`."""
    current = list(faults)
    tries = 0
    changed = True
    while changed and tries < SHRINK_TRIES:
        changed = False
        for i in range(len(current)):
            trial = current[:i] + current[i + 1:]
            tries += 1
            broken = [v for v in _check(c, trial, seed)[1] if v.invariant == invariant]
            if broken:
                current, changed = trial, True
                break
    return current


def _chunk(c: Campaign, seeds: list[int]) -> list[RunResult]:
    return [run_one(c, s) for s in seeds]


def run(c: Campaign) -> Iterator[RunResult]:
    """Every run, in seed order, on the campaign's engine (`deploy.sim.engines`)."""
    seeds = [c.seed + i for i in range(c.runs)]
    engines.check(c.engine, c.scheduler)
    if c.engine == "dask":
        yield from engines.dask(_chunk, c, seeds, c.scheduler or "")
    else:
        yield from engines.local(_chunk, c, seeds, c.workers)


def summary(c: Campaign, results: list[RunResult], wall_s: float) -> dict:
    bad = [r for r in results if r.violations]
    fading = {"faded": sum(r.faded for r in results)} if c.spec.comms.fading else {}
    return {
        "schema": "qlacs.sim/1",
        "mine": c.spec.mine.name,
        "robots": c.spec.robots,
        "seed": c.seed,
        "runs": len(results),
        "faults": c.faults,
        "violations": sum(len(r.violations) for r in bad),
        "failed_runs": [{"seed": r.seed, "violations": r.violations, "faults": r.faults,
                         "shrunk": r.shrunk, "replay": replay_command(c, r)} for r in bad],
        "complete": sum(r.complete for r in results),
        "entry_decisions": {d: sum(r.entry == d for r in results) for d in DECISIONS},
        "hashes": [r.digest for r in results],
        "campaign_hash": _fold(r.digest for r in results),
        "wall_time_s": round(wall_s, 3),
        "workers": c.workers,
        "engine": c.engine,
        "cpus": os.cpu_count(),
        **fading,
    }


def _fold(digests) -> str:
    h = hashlib.sha256()
    for d in digests:
        h.update(d.encode())
    return h.hexdigest()


def replay_command(c: Campaign, r: RunResult) -> str:
    """The one command that replays run `r` with its shrunk schedule."""
    s = c.spec
    parts = ["qlacs", "sim", "--replay", str(r.seed), "--mine", s.mine_spec,
             "--robots", str(s.robots), "--seed", str(s.seed)]
    if s.time_scale != SimSpec.time_scale:
        parts += ["--time-scale", f"{s.time_scale:g}"]
    if s.entrances:
        parts += ["--entrances", ",".join(s.entrances)]
    if s.planner != SimSpec.planner:
        parts += ["--planner", s.planner]
    if s.time_budget_s is not None:
        parts += ["--time-budget", f"{s.time_budget_s:g}"]
    if s.mine.unreachable:
        parts += ["--skip-unreachable"]
    if s.profile.label:
        parts += ["--net", s.profile.label]
    if not s.comms.full:
        parts += ["--comms", s.comms.label]
    for f in (r.shrunk if r.shrunk is not None else r.faults):
        parts += ["--fault", f]
    return " ".join(shlex.quote(x) for x in parts)


def timed(c: Campaign) -> tuple[list[RunResult], float]:
    t = time.perf_counter()
    results = list(run(c))
    return results, time.perf_counter() - t
