"""The entry decision: may miners go in? One answer per mission, from the rooms' verdicts as
they stand, and the exit code that carries it.

- `clear`: every room inspected and every verdict safe or warning (each warning listed with
  the level it passed and what the hazard profile says to do about it);
- `do-not-enter`: at least one room unsafe (the rooms, the reading, its value and the limit it
  broke), whatever else is missing: the hazard is known;
- `not-cleared`: no room unsafe, but rooms inconclusive or not inspected remain (which, and why).

Exit codes of `qlacs run`, `qlacs launch` and the coordinator, first match wins (`exit_code`):
4 do-not-enter; 3 the mission was aborted; 1 rooms not inspected; 5 rooms inconclusive; 0 clear.
2 (a user mistake: nothing ran) and 130 (interrupted) are decided before there is a report.

Pure: `decide` reads a room's `verdict`, `readings` and `reasons` (the report's fields; with
several inspections of a room, its `verdict` is the one that stands) and says nothing a
verdict does not say. `decide_report` works from a `qlacs.report/1` report, old ones too.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

from qlacs_kernel.hazards import (
    DEFAULT_PROFILE,
    INCONCLUSIVE,
    PROFILES,
    READINGS,
    UNSAFE,
    WARNING,
    Profile,
)

CLEAR, DO_NOT_ENTER, NOT_CLEARED = "clear", "do-not-enter", "not-cleared"
DECISIONS = (CLEAR, DO_NOT_ENTER, NOT_CLEARED)

EXIT_CLEAR = 0
EXIT_NOT_INSPECTED = 1
EXIT_USAGE = 2
EXIT_ABORTED = 3
EXIT_DO_NOT_ENTER = 4
EXIT_INCONCLUSIVE = 5
EXIT_INTERRUPTED = 130
#: The codes a coordinator ends a mission with (a launcher does not restart it after these).
MISSION_CODES = (EXIT_CLEAR, EXIT_NOT_INSPECTED, EXIT_ABORTED, EXIT_DO_NOT_ENTER,
                 EXIT_INCONCLUSIVE)

NOT_YET = "not inspected yet"


@dataclass(frozen=True, slots=True)
class Entry:
    """The decision and everything it rests on, as `as_dict` puts it in the report."""

    decision: str
    profile: str
    #: room -> the readings past their unsafe limit ({reading, label, value, unit, limit,
    #: below, text}); a room called unsafe for a reason without a reading: {text} only.
    unsafe: dict[str, list[dict[str, Any]]] = field(default_factory=dict)
    #: room -> the readings past their warning level, each with the profile's `action`.
    warnings: dict[str, list[dict[str, Any]]] = field(default_factory=dict)
    inconclusive: dict[str, list[str]] = field(default_factory=dict)  # room -> reasons
    not_inspected: dict[str, str] = field(default_factory=dict)  # room -> why
    aborted: str | None = None
    running: bool = False  # decided while the mission runs (`qlacs status`): never clear

    def as_dict(self) -> dict[str, Any]:
        out = {"decision": self.decision, "profile": self.profile, "unsafe": self.unsafe,
               "warnings": self.warnings, "inconclusive": self.inconclusive,
               "not_inspected": self.not_inspected, "aborted": self.aborted}
        return out | ({"running": True} if self.running else {})


def decide(rooms: Mapping[str, Mapping[str, Any]], not_inspected: Mapping[str, str],
           profile: Profile | None = None, aborted: str | None = None,
           running: bool = False) -> Entry:
    """The entry decision.

    Args:
        rooms: room -> its `verdict` (None: not inspected), `readings` and `reasons`.
        not_inspected: every room without a verdict (rooms of `rooms`, and rooms left out of
            the mission such as unreachable ones), with why.
        profile: the thresholds the verdicts were reached by (the default profile if None).
        aborted: why the mission was aborted, if it was: it is then never clear.
        running: the mission has not ended (a live view): never clear yet, since robots may
            still report, and an abort would still make it not cleared.
    """
    profile = profile or PROFILES[DEFAULT_PROFILE]
    unsafe: dict[str, list[dict[str, Any]]] = {}
    warnings: dict[str, list[dict[str, Any]]] = {}
    inconclusive: dict[str, list[str]] = {}
    missing = dict(not_inspected)
    for room, info in rooms.items():
        verdict = info.get("verdict")
        readings = info.get("readings") or {}
        reasons = [str(r) for r in info.get("reasons") or []]
        if verdict == UNSAFE:
            unsafe[room] = (_past(readings, profile, UNSAFE)
                            or [{"text": r} for r in reasons if r.endswith("(unsafe)")]
                            or [{"text": "; ".join(reasons) or "unsafe (no reason given)"}])
        if verdict in (UNSAFE, WARNING):
            found = _past(readings, profile, WARNING)
            if found:
                warnings[room] = found
            elif verdict == WARNING:
                warnings[room] = [{"text": r, "action": ""} for r in reasons] or [
                    {"text": "warning (no reason given)", "action": ""}]
        elif verdict == INCONCLUSIVE:
            inconclusive[room] = reasons or ["no verdict could be trusted"]
        elif verdict is None:
            missing.setdefault(room, "no robot inspected it")
    if unsafe:
        decision = DO_NOT_ENTER
    elif missing or inconclusive or aborted or running:
        decision = NOT_CLEARED
    else:
        decision = CLEAR
    return Entry(decision, profile.name, unsafe, warnings, inconclusive, missing, aborted,
                 running)


def _past(readings: Mapping[str, Any], profile: Profile, level: str) -> list[dict[str, Any]]:
    """The readings whose value is past the profile's `level` (unsafe, or warning and not
    unsafe), each with its value, limit and the sentence that says so."""
    out = []
    for name, limit in profile.limits.items():
        value = readings.get(name)
        if not isinstance(value, int | float) or isinstance(value, bool):
            continue
        spec = READINGS[name]
        if level == UNSAFE and _beyond(value, limit.unsafe, limit.below):
            threshold = limit.unsafe
        elif level == WARNING and limit.warning is not None and _beyond(
                value, limit.warning, limit.below) and not _beyond(value, limit.unsafe,
                                                                   limit.below):
            threshold = limit.warning
        else:
            continue
        sign = "<" if limit.below else ">="
        what = "limit" if level == UNSAFE else "level"
        finding = {"reading": name, "label": spec.label, "value": value, "unit": spec.unit,
                   "limit": threshold, "below": limit.below,
                   "text": f"{spec.label} {value:.4g} {spec.unit} {sign} {threshold:g} "
                           f"{spec.unit} ({profile.name} {level} {what})"}
        if level == WARNING:
            finding["action"] = profile.actions.get(name, "")
        out.append(finding)
    return out


def _beyond(value: float, threshold: float, below: bool) -> bool:
    return value < threshold if below else value >= threshold


def exit_code(entry: Mapping[str, Any]) -> int:
    """The mission's exit code from its entry decision (`Entry.as_dict`), first match wins."""
    if entry.get("decision") == DO_NOT_ENTER:
        return EXIT_DO_NOT_ENTER
    if entry.get("aborted"):
        return EXIT_ABORTED
    if entry.get("not_inspected"):
        return EXIT_NOT_INSPECTED
    if entry.get("inconclusive") or entry.get("decision") != CLEAR:
        return EXIT_INCONCLUSIVE
    return EXIT_CLEAR


def why_missed(missed: Sequence[str], unreachable: Sequence[str],
               robots: Sequence[Mapping[str, Any]], aborted: str | None = None,
               running: bool = False) -> dict[str, str]:
    """Why each room has no verdict: left out as unreachable, not reached yet (`running`),
    the mission aborted, its robot died, or no robot left alive."""
    out = {room: "not reachable from the outside: left out of the mission"
           for room in unreachable}
    dead = [r["id"] for r in robots if r.get("status") == "dead"]
    alive = [r["id"] for r in robots if r.get("status") != "dead"]
    for room in missed:
        if running:
            why = NOT_YET
        elif aborted:
            why = f"the mission was aborted first ({aborted})"
        elif dead and not alive:
            why = f"every robot died ({', '.join(dead)})"
        else:
            owners = [r["id"] for r in robots if r.get("status") == "dead"
                      and room in (r.get("planned_route") or [])]
            why = (f"on the route of {', '.join(owners)}, which died; no survivor inspected it"
                   if owners else "no robot inspected it")
        out[room] = why
    return out


def decide_report(report: Mapping[str, Any], profile: Profile | None = None,
                  running: bool = False) -> Entry:
    """The entry decision of a report (or of a mission still `running`: what is known now)."""
    rooms = report.get("rooms") or {}
    missed = report.get("missed")
    if missed is None:
        missed = [r for r, info in rooms.items() if not info.get("verdict")]
    aborted = report.get("aborted")
    return decide(rooms, why_missed(missed, report.get("unreachable") or [],
                                    report.get("robots") or [], aborted, running),
                  profile, aborted, running)


def entry_of(report: Mapping[str, Any]) -> dict[str, Any]:
    """The report's entry decision: as it holds it, or computed for a report written before
    reports carried one."""
    held = report.get("entry")
    if isinstance(held, dict) and held.get("decision") in DECISIONS:
        return held
    return decide_report(report).as_dict()
