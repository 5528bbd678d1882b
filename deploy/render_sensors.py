"""What the summary and the live view say about the robots' sensors (issue 14 section 2): who is
sensor_suspect, which rooms were re-inspected and why, and which were disputed (two robots'
readings that cannot both be right). Plain strings, from the report (a report from before
disputes has no `disputed`: none)."""

from __future__ import annotations

from typing import Any


def suspect_text(kinds: dict[str, Any]) -> str:
    """A robot's suspect sensors in a few words: "tg suspect", "rc,tg suspect"."""
    return f"{','.join(sorted(kinds))} suspect"


def sensor_lines(report: dict[str, Any]) -> list[str]:
    """One line per suspect sensor, then one per re-inspected or disputed room."""
    out = []
    for r in report.get("robots") or []:
        for kind, s in sorted((r.get("sensor_suspect") or {}).items()):
            out.append(f"{r['id']} sensor_suspect for {kind}: {s['why']}; it cleared no room "
                       "with it after that")
    for room, info in (report.get("rooms") or {}).items():
        if info.get("disputed"):
            out.append(dispute_line(room, info))
        elif info.get("reinspected"):
            first = next((i for i in info["inspections"] if not i["counts"]), None)
            by = ",".join(i["robot"] for i in info["inspections"] if i["counts"])
            why = (f" ({first['robot']}'s {','.join(first['untrusted']) or 'reading'} reading "
                   "was not trusted)") if first else ""
            out.append(f"{room} re-inspected by {by}{why}: its result decides "
                       f"({info['verdict']})")
    return out


def inspectors(info: dict[str, Any], by: list[str]) -> str:
    """Who inspected a room, for the live view: "R4,R5 (disputed)" while a dispute awaits its
    third robot."""
    d = info.get("disputed")
    return ",".join(by) + (" (disputed)" if d and not d.get("decided_by") else "")


def dispute_line(room: str, info: dict[str, Any]) -> str:
    """A disputed room: who disagreed on what, and who decided it (or that nobody could)."""
    d = info["disputed"]
    head = f"{room} disputed by {' and '.join(d['by'])} ({d['why']})"
    if d.get("decided_by"):
        return f"{head}: {d['decided_by']}'s re-inspection decides ({info['verdict']})"
    return (f"{head}: no third robot re-inspected it, the worse verdict stands "
            f"({info['verdict']})")
