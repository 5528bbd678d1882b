"""A room's verdict as it stands and a robot's suspect sensors, from the mission's results and
its `Trust` (`qlacs_kernel.trust`): what the report and the live view say about each.

The verdict that stands is the worst of the results that count (a re-inspection's, once a first
result that was not trusted has one), unsafe before inconclusive as in `hazards.classify`. A
result the robot called safe or a warning, from a sensor the coordinator knows to be suspect at
that step (the robot may not have known yet), is never shown as safe: it is inconclusive, and
says why.

A disputed room (two robots' readings disagree beyond tolerance, `trust.Dispute`) keeps both
results, and until a third robot's result decides it the worse verdict stands: unsafe if either
said unsafe, else inconclusive (two instruments that cannot both be right are a doubt about the
room, so it is not cleared on either's "safe" or "warning"). The room says who disputed it and
who decided (`disputed`)."""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

from qlacs_kernel.hazards import INCONCLUSIVE, SAFE, UNSAFE, VERDICTS, WARNING
from qlacs_kernel.trust import SENSOR_NAMES, Result, Trust

if TYPE_CHECKING:
    from coordinator.records import Inspection

_WORST = {v: i for i, v in enumerate(VERDICTS)}  # safe < warning < unsafe < inconclusive


def result_of(rec: Inspection) -> Result:
    return Result(rec.robot, rec.step, rec.readings, tuple(rec.untrusted), rec.recheck)


def room_view(trust: Trust, room: str, recs: list[Inspection]) -> dict[str, Any]:
    """The room in the report: who inspected it, the verdict that stands and the readings and
    reasons behind it, and every inspection (who, when, readings, what was not trusted)."""
    if not recs:
        return {"inspected_by": [], "verdict": None, "readings": {}, "reasons": [],
                "inspections": [], "reinspected": False, "disputed": None}
    counting = {r.robot for r in trust.counting(room)} or {r.robot for r in recs}
    judged = [(rec, *_judge(trust, rec)) for rec in recs]
    standing = [j for j in judged if j[0].robot in counting]
    verdict = max((v for _, v, _ in standing), key=lambda v: _WORST.get(v, 99))
    if any(v == UNSAFE for _, v, _ in standing):
        verdict = UNSAFE  # a hazard found is certain, whatever else could not be trusted
    decider = next(j for j in standing if j[1] == verdict)
    reasons = decider[2]
    dispute = trust.disputes.get(room)
    if dispute is not None and dispute.decider is None and verdict != UNSAFE:
        verdict = INCONCLUSIVE
        reasons = [*reasons, f"disputed by {' and '.join(dispute.robots)} ({dispute.why}): not "
                   "cleared until a third robot re-inspects it (inconclusive)"]
    return {
        "inspected_by": [r.robot for r in recs],
        "verdict": verdict,
        "readings": decider[0].readings,
        "reasons": reasons,
        "cost": decider[0].cost,
        "reinspected": trust.reinspected(room),
        "disputed": None if dispute is None else {
            "by": list(dispute.robots), "why": dispute.why, "decided_by": dispute.decider},
        "inspections": [_inspection(trust, rec, v, why, rec.robot in counting)
                        for rec, v, why in judged],
    }


def _judge(trust: Trust, rec: Inspection) -> tuple[str, list[str]]:
    """The verdict of one inspection as the coordinator may state it, and its reasons."""
    late = [k for k in trust.untrusted(result_of(rec)) if k not in rec.untrusted]
    if rec.verdict in (SAFE, WARNING) and late:
        whys = [f"{rec.robot}'s {SENSOR_NAMES[k]} is suspect "
                f"({trust.suspect[rec.robot][k].why}) (inconclusive)" for k in late]
        return INCONCLUSIVE, [*rec.reasons, *whys]
    return rec.verdict, list(rec.reasons)


def _inspection(trust: Trust, rec: Inspection, verdict: str, reasons: list[str],
                counts: bool) -> dict[str, Any]:
    return {"robot": rec.robot, "at": rec.at, "t": rec.t, "step": rec.step, "cost": rec.cost,
            "verdict": verdict, "readings": rec.readings, "reasons": reasons,
            "untrusted": trust.untrusted(result_of(rec)), "recheck": rec.recheck,
            "counts": counts}


def suspect_entry(trust: Trust, rid: str) -> dict[str, dict[str, Any]]:
    """A robot's suspect sensors: kind -> since which room and step, and why."""
    return {k: {"room": s.room, "step": s.step, "why": s.why}
            for k, s in sorted(trust.suspect.get(rid, {}).items())}


def duplicates(trust: Trust, rooms: list[str], results: dict[str, list[Inspection]]
               ) -> list[str]:
    """Rooms inspected more often than they had to be: a re-inspection of a result that was not
    trusted is wanted, not a duplicate."""
    return [room for room in rooms
            if len(results.get(room, ())) > 1 + int(trust.reinspected(room))]
