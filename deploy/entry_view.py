"""The entry decision (`qlacs_kernel.entry`) as people read it: the summary's first lines, and
one line for `qlacs status`, `qlacs history`, `qlacs replay` and the experiment tables. Every
view says the same words for the same decision."""

from __future__ import annotations

from typing import Any

from rich.text import Text

from qlacs_kernel.entry import CLEAR, DO_NOT_ENTER, NOT_YET, decide_report

WORDS = {CLEAR: "CLEAR", DO_NOT_ENTER: "DO NOT ENTER", "not-cleared": "NOT CLEARED"}
STYLE = {CLEAR: "bold green", DO_NOT_ENTER: "bold red", "not-cleared": "bold yellow"}
#: Rooms named in one line at most; beyond, a count.
NAMES = 12


def names(rooms: list[str], most: int = NAMES) -> str:
    """Room names, or the first `most` and how many more."""
    if len(rooms) <= most:
        return ", ".join(rooms)
    return ", ".join(rooms[:most]) + f" ... (+{len(rooms) - most} more)"


def live_entry(snap: dict[str, Any], heard: dict[str, dict[str, Any]] | None = None
               ) -> dict[str, Any]:
    """The entry decision as far as a snapshot (and the inspections `heard` on the bus since,
    room -> verdict, readings, reasons) shows it: the same function as the report's; while
    the mission runs, the rooms without a verdict are "not inspected yet"."""
    if isinstance(snap.get("entry"), dict):
        return snap["entry"]  # a final snapshot, from the report
    rooms = {room: (info if info.get("verdict") or room not in (heard or {})
                    else heard[room]) for room, info in (snap.get("rooms") or {}).items()}
    missed = [room for room, info in rooms.items() if not info.get("verdict")]
    running = snap.get("phase") not in ("finished", "aborted")
    return decide_report({**snap, "rooms": rooms, "missed": missed}, running=running
                         ).as_dict()


def _rooms(n: int) -> str:
    return f"{n} room{'' if n == 1 else 's'}"


def short(entry: dict[str, Any]) -> str:
    """One line: the decision and what it rests on (`qlacs status`, history, experiments)."""
    d = entry.get("decision")
    if d == DO_NOT_ENTER:
        unsafe = list(entry.get("unsafe") or {})
        return f"DO NOT ENTER: {_rooms(len(unsafe))} unsafe ({names(unsafe, 6)})"
    if d == CLEAR:
        warned = list(entry.get("warnings") or {})
        return "CLEAR" + (f", {_rooms(len(warned))} with a warning ({names(warned, 6)})"
                          if warned else "")
    parts = []
    missing = entry.get("not_inspected") or {}
    pending = [r for r, why in missing.items() if why == NOT_YET]
    if entry.get("aborted"):
        parts.append("aborted")
    if len(pending) < len(missing):
        parts.append(f"{_rooms(len(missing) - len(pending))} not inspected")
    if pending:
        parts.append(f"{_rooms(len(pending))} to inspect yet")
    if entry.get("inconclusive"):
        parts.append(f"{_rooms(len(entry['inconclusive']))} inconclusive")
    if not parts and entry.get("running"):
        parts.append("every room inspected, the mission has not ended")
    return "NOT CLEARED: " + ", ".join(parts or ["no decision"])


def lines(entry: dict[str, Any]) -> list[Text]:
    """The summary's first lines: the decision, then per room (grouped when rooms share a
    reason) what it rests on. Nothing below the decision contradicts it: for do-not-enter the
    rooms not cleared are listed too, since they are not cleared either."""
    d = entry.get("decision")
    profile = entry.get("profile") or "?"
    unsafe = entry.get("unsafe") or {}
    warned = entry.get("warnings") or {}
    inconclusive = entry.get("inconclusive") or {}
    missing = entry.get("not_inspected") or {}
    if d == DO_NOT_ENTER:
        head = f"{_rooms(len(unsafe))} unsafe: {names(list(unsafe))}"
    elif d == CLEAR:
        head = (f"every room inspected and safe or warning by the {profile} limits; "
                f"{_rooms(len(warned))} with a warning: act on it first" if warned else
                f"every room inspected and safe by the {profile} limits")
    else:
        head = short(entry).removeprefix("NOT CLEARED: ")
        if entry.get("aborted"):
            head = head.replace("aborted", f"the mission was aborted ({entry['aborted']})", 1)
    out = [Text(f"ENTRY: {WORDS.get(d, '?')} - {head}", style=STYLE.get(d, "bold"))]
    sections = [
        ("red", [f"  {room}: " + "; ".join(f["text"] for f in found)
                 for room, found in unsafe.items()]),
        ("yellow", [f"  warning {room}: {f['text']}" + (f": {f['action']}" if f.get("action")
                                                        else "")
                    for room, found in warned.items() for f in found]),
        ("magenta", [f"  inconclusive, re-inspect {group}: {text}" for group, text in
                     _grouped({r: why(reasons) for r, reasons in inconclusive.items()})]),
        ("yellow", [f"  not inspected {group}: {text}" for group, text in _grouped(missing)]),
    ]
    for style, said in sections:
        out += [Text(line, style=style) for line in said[:NAMES]]
        if len(said) > NAMES:
            out.append(Text(f"  ... and {len(said) - NAMES} more line(s) like these: the "
                            "report's `entry` holds them all", style=style))
    return out


def _grouped(by_room: dict[str, str]) -> list[tuple[str, str]]:
    """(rooms, text) per distinct text, rooms in their first order."""
    groups: dict[str, list[str]] = {}
    for room, text in by_room.items():
        groups.setdefault(text, []).append(room)
    return [(names(rooms), text) for text, rooms in groups.items()]


def why(reasons: list[str]) -> str:
    """Reasons, short: readings that fail the same way are named once ("CH4, O2: ...")."""
    groups: dict[str, list[str]] = {}
    for r in reasons:
        r = r.replace(" (unsafe)", "").replace(" (warning)", "").replace(" (inconclusive)", "")
        label, sep, problem = r.partition(": ")
        if not sep:
            label, problem = "", r
        groups.setdefault(problem, []).append(label.split(" ")[-1] if label else "")
    return "; ".join(f"{', '.join(x for x in labels if x)}: {problem}" if any(labels)
                     else problem for problem, labels in groups.items())
