"""The mission report (schema ``qlacs.report/1``): what `Mission` knows at the end, in the
shape every reader of reports (`qlacs run`, replay, plots, history) takes, with the entry
decision (`entry_decision`, and its details in `entry`: `qlacs_kernel.entry`).

A pure function of the mission: its times are the unix stamps the mission holds (`started`,
`plan_at`, `finished_at`, else `wall`), formatted without reading a clock."""

from __future__ import annotations

from datetime import UTC, datetime
from typing import TYPE_CHECKING, Any

from coordinator.contact import late_results
from qlacs_kernel.entry import decide_report
from qlacs_kernel.hazards import INCONCLUSIVE, UNSAFE, VERDICTS, WARNING
from qlacs_kernel.keys import natural_key

if TYPE_CHECKING:
    from coordinator.mission import Mission
    from coordinator.records import RobotView

REPORT_SCHEMA = "qlacs.report/1"


def mission_report(m: Mission, rejected: dict[str, int], extra: dict[str, Any] | None = None,
                   senders: dict[str, dict[str, int]] | None = None) -> dict[str, Any]:
    """The report of `m`; `rejected` counts the coordinator's own rejected messages (`senders`:
    those that came on a robot's own keys, per robot), `extra` is added at the top level (pid,
    memory, store, clock...)."""
    end = m.finished_at or m.wall
    rooms = {room: m.room_view(room) for room in m.mine.rooms}
    verdicts = [r["verdict"] for r in rooms.values() if r["verdict"]]
    report = {
        "schema": REPORT_SCHEMA,
        "mission": m.mission,
        "mine": m.mine.name,
        "mine_source": m.mine.source,
        "planner": m.planner,
        "seed": m.seed,
        "complete": m.complete() and m.abort_reason is None,
        "aborted": m.abort_reason,
        "entry_decision": None,  # below, from the rest of the report
        "entry": None,
        "makespan": m.makespan(),
        "planned_makespan": m.plan.makespan if m.plan else None,
        "lower_bound": m.plan.lower_bound if m.plan else None,
        "planning_time_s": m.plan.planning_time_s if m.plan else None,
        "startup_s": round((m.plan_at or end) - m.started, 4),
        "wall_time_s": round(end - (m.plan_at or m.started), 4),
        "started_at": iso(m.started),
        "finished_at": iso(end),
        "robots": [m.robot_entry(r) for r in sorted(m.robots, key=natural_key)],
        "rooms": rooms,
        "missed": m.missed(),
        "duplicates": m.duplicates(),
        "unreachable": list(m.mine.unreachable),
        "inconclusive": [r for r, v in rooms.items() if v["verdict"] == INCONCLUSIVE],
        # Rooms to inspect again before anyone goes in: no verdict could be trusted.
        "reinspect": {r: v["reasons"] for r, v in rooms.items()
                      if v["verdict"] == INCONCLUSIVE},
        "failures": m.failure_entries(),
        "plan_epochs": len(m.plans),
        "plan_disagreements": m.disagreements,
        "unsafe": [r for r, v in rooms.items() if v["verdict"] == UNSAFE],
        "warning": [r for r, v in rooms.items() if v["verdict"] == WARNING],
        "verdict_counts": {v: verdicts.count(v) for v in VERDICTS},
        "rejected_messages": _rejections(rejected, m.robots, senders or {}),
    }
    entry = decide_report(report)
    report["entry_decision"], report["entry"] = entry.decision, entry.as_dict()
    report["results_at_base_s"] = at_base_s(m)
    if extra:
        report.update(extra)
    if report.get("contact"):  # under visibility (`coordinator.contact`): how late results came
        report["contact"] = {**report["contact"], "late": late_results(m.results)}
    return report


def at_base_s(m: Mission) -> float | None:
    """Seconds from the plan until every room's first result was stored (at base, where a
    result counts); None while a room has none."""
    if m.plan_at is None or not m.results or m.missed():
        return None
    return round(max(recs[0].at for recs in m.results.values() if recs) - m.plan_at, 4)


def _rejections(own: dict[str, int], robots: dict[str, RobotView],
                senders: dict[str, dict[str, int]]) -> dict[str, Any]:
    """Bad messages per kind, in all (coordinator and robots), per process, and per robot
    that sent what the coordinator rejected (`by_sender`)."""
    by = {"coordinator": dict(own)}
    for rid in sorted(robots, key=natural_key):
        final = robots[rid].final
        if final is not None and final.rejected:
            by[rid] = dict(final.rejected)
    total: dict[str, int] = {}
    for counts in by.values():
        for kind, n in counts.items():
            total[kind] = total.get(kind, 0) + n
    return {"total": sum(total.values()), "by_kind": total, "by_process": by,
            "by_sender": {r: dict(senders[r]) for r in sorted(senders, key=natural_key)}}


def iso(t: float) -> str:
    """Unix seconds as an ISO 8601 UTC time to the second (``2026-01-01T00:00:00Z``)."""
    return datetime.fromtimestamp(t, UTC).strftime("%Y-%m-%dT%H:%M:%SZ")
