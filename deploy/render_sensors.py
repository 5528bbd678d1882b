"""What the summary and the live view say about the robots' sensors (issue 14 section 2): who is
sensor_suspect, and which rooms were re-inspected and why. Plain strings, from the report."""

from __future__ import annotations

from typing import Any


def suspect_text(kinds: dict[str, Any]) -> str:
    """A robot's suspect sensors in a few words: "tg suspect", "rc,tg suspect"."""
    return f"{','.join(sorted(kinds))} suspect"


def sensor_lines(report: dict[str, Any]) -> list[str]:
    """One line per suspect sensor, then one per re-inspected room."""
    out = []
    for r in report.get("robots") or []:
        for kind, s in sorted((r.get("sensor_suspect") or {}).items()):
            out.append(f"{r['id']} sensor_suspect for {kind}: {s['why']}; it cleared no room "
                       "with it after that")
    for room, info in (report.get("rooms") or {}).items():
        if info.get("reinspected"):
            first = next((i for i in info["inspections"] if not i["counts"]), None)
            by = ",".join(i["robot"] for i in info["inspections"] if i["counts"])
            why = (f" ({first['robot']}'s {','.join(first['untrusted']) or 'reading'} reading "
                   "was not trusted)") if first else ""
            out.append(f"{room} re-inspected by {by}{why}: its result decides "
                       f"({info['verdict']})")
    return out
