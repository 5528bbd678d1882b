"""`qlacs experiment --engine sim`: each mission of the experiment run by `qlacs sim`'s cores
in this process (`deploy.sim.mission.simulate`: the coordinator's, the sensors' and every
robot's core, on a simulated network and clock), which is the one way to run a radio model
other than ``full`` so far (real processes need network namespaces: docs/comms.md).

A run gives what the launcher gives for a `qlacs run` (`launcher.Outcome`), so the rows,
tables and plots are the same; its directory holds `report.json` (the coordinator core's
report). Its times are simulated seconds (the network's seed is the run's seed, so the same
command gives the same runs); wall time is how long the simulation took here.
"""

from __future__ import annotations

import time
from pathlib import Path
from typing import TYPE_CHECKING, Any

from deploy import launcher
from deploy.sim.mission import SimSpec, simulate
from qlacs_kernel.comms import parse_comms
from qlacs_kernel.fault_specs import FaultSpec
from qlacs_kernel.io.files import write_json
from qlacs_kernel.mine import Mine

if TYPE_CHECKING:
    from deploy.experiment import Settings


def comms_slug(label: str) -> str:
    """A radio model in a run's name: ``full``, ``vis10``, ``vis10-recall``, ``vis10-r2``,
    ``vis10-f20`` (fading, metres per unit)."""
    spec = parse_comms(label)
    if spec.full:
        return "full"
    return (f"vis{spec.max_cost:g}" + (f"-r{spec.relays}" if spec.relays else "")
            + (f"-f{spec.fading:g}" if spec.fading else "")
            + ("" if spec.carries else f"-{spec.policy}"))


def simulated(mine: Mine, s: Settings, planner: str, robots: int, comms: str, seed: int,
              faults: tuple[FaultSpec, ...], mission: str, run_dir: Path) -> launcher.Outcome:
    """One mission of the experiment in the simulator, as the launcher's outcome."""
    spec = SimSpec(mine=mine, mine_spec=s.mine, robots=robots, planner=planner, seed=seed,
                   time_scale=s.time_scale, mission_timeout_s=s.timeout_s,
                   comms=parse_comms(comms))
    started = time.perf_counter()
    out = simulate(spec, list(faults), seed=seed)
    took = time.perf_counter() - started
    run_dir.mkdir(parents=True, exist_ok=True)
    report_path = run_dir / "report.json"
    if out.report is not None:
        write_json(report_path, out.report)
    code = out.codes.get("coordinator")
    problem = None if out.ended else f"still running at t={out.end_s:.1f} s (simulated)"
    return launcher.Outcome(code=1 if code is None else code, report=out.report,
                            report_path=report_path, run_dir=run_dir, endpoint="sim",
                            mission=mission, wall_time_s=round(took, 3), problem=problem)


def comms_fields(comms: str, report: dict[str, Any] | None) -> dict[str, Any]:
    """A row's radio columns: the model, its range and policy (None under full), the seconds
    from the plan until every room's result was at base and how many rooms' results got
    there, late results (count, largest delay) and base's time out of contact in all."""
    spec = parse_comms(comms)
    r = report or {}
    late = (r.get("contact") or {}).get("late") or {}
    away = [x.get("out_of_contact_s") or 0.0
            for x in ((r.get("contact") or {}).get("robots") or {}).values()]
    return {"comms": spec.label, "comms_range": None if spec.full else spec.max_cost,
            "policy": None if spec.full else spec.policy,
            "results_at_base_s": r.get("results_at_base_s"),
            "rooms_at_base": (len(r["rooms"]) - len(r.get("missed") or [])
                              if r.get("rooms") is not None else None),
            "late_results": late.get("count"), "late_max_s": late.get("max_s"),
            "out_of_contact_s": round(sum(away), 3) if away else None}
