"""`qlacs status`: join a running mission read-only and show it (once, or live)."""

from __future__ import annotations

import time
from typing import Any

from rich.console import Console, Group
from rich.live import Live
from rich.progress_bar import ProgressBar
from rich.table import Table
from rich.text import Text

from deploy.render import ROOMS_IN_FULL, robots_table, rooms_table
from qlacs_kernel import protocol as p
from qlacs_kernel.bus import Inbox, StopFlag
from qlacs_kernel.errors import ProtocolError
from qlacs_kernel.keys import Keys


def fetch_snapshot(session, keys: Keys, timeout: float = 3.0) -> dict[str, Any] | None:
    """Ask the coordinator for the mission as it stands; None if none answered in `timeout`.

    Asks again until the deadline: a session that has just opened may not yet have learnt
    where the coordinator's queryable is."""
    deadline = time.monotonic() + timeout
    while True:
        left = deadline - time.monotonic()
        for reply in session.get(keys.snapshot, timeout=max(0.1, min(1.0, left))):
            if reply.ok is None:
                continue
            try:
                snap = p.decode(reply.ok.payload.to_bytes(), expect=p.Snapshot).msg
            except ProtocolError:
                continue
            return {"mission": snap.mission, "phase": snap.phase, **snap.state}
        if time.monotonic() >= deadline:
            return None
        time.sleep(0.1)


def view(snap: dict[str, Any]) -> Group:
    rooms = snap["rooms"]
    done = sum(1 for r in rooms.values() if r["inspected_by"])
    head = Table.grid(padding=(0, 1))
    head.add_row(Text(f"mission {snap['mission']}", style="bold"),
                 Text(snap["phase"], style="bold green" if snap["phase"] == "finished" else ""),
                 Text(f"{snap['mine']} / {snap['planner']}"))
    bar = Table.grid(padding=(0, 1))
    bar.add_row(ProgressBar(total=max(1, len(rooms)), completed=done, width=40),
                Text(f"{done}/{len(rooms)} rooms inspected"))
    parts: list[Any] = [head, bar, robots_table(snap["robots"], live=True)]
    if len(rooms) <= ROOMS_IN_FULL:
        parts.append(rooms_table(rooms, detail=False))
    else:
        left = [r for r, v in rooms.items() if not v["inspected_by"]]
        parts.append(Text(f"{len(left)} room(s) left: " + ", ".join(left[:40])
                          + (" ..." if len(left) > 40 else "")))
    return Group(*parts)


def from_report(report: dict[str, Any]) -> dict[str, Any]:
    """A final snapshot built from the coordinator's report."""
    return {"mission": report["mission"], "mine": report["mine"], "planner": report["planner"],
            "phase": "aborted" if report.get("aborted") else "finished",
            "robots": report["robots"], "rooms": report["rooms"],
            "complete": report["complete"], "missed": report["missed"]}


def live(session, keys: Keys, console: Console, stop: StopFlag, period_s: float = 0.5) -> int:
    """Refresh until the mission ends (its report arrives), the coordinator goes away, or
    Ctrl-C; returns 1 if no coordinator answered at all."""
    inbox = Inbox(session)
    inbox.subscribe(keys.report, "report")
    try:
        snap = fetch_snapshot(session, keys)
        if snap is None:
            return 1
        note = ""
        missing_since: float | None = None
        with Live(view(snap), console=console, auto_refresh=False) as screen:
            while not stop.is_set() and snap["phase"] not in ("finished", "aborted"):
                d = inbox.get(timeout=period_s)
                if d is not None:
                    try:
                        snap = from_report(p.decode(d.payload, expect=p.Report).msg.report)
                    except (ProtocolError, KeyError):
                        pass
                    else:
                        screen.update(view(snap), refresh=True)
                        break
                new = fetch_snapshot(session, keys, timeout=1.0)
                if new is None:
                    missing_since = missing_since or time.monotonic()
                    if time.monotonic() - missing_since > 3.0:
                        note = ("the coordinator stopped answering: the mission has ended or "
                                "the coordinator is down")
                        break
                    continue
                missing_since, snap = None, new
                screen.update(view(snap), refresh=True)
        if snap["phase"] in ("finished", "aborted"):
            done = "complete" if snap.get("complete") else "NOT complete"
            note = f"mission {snap['mission']} {snap['phase']}: {done}"
        if note:
            if not console.is_terminal:
                console.print()  # a non-terminal Live leaves its last line open
            console.print(note)
        return 0
    finally:
        inbox.close()
