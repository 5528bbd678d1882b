"""`qlacs history`: the missions run here, from their stores (`mission.db`) and reports, each
with its entry decision (the report's, or for an older report the same function's).

Every `mission.db` under a directory (recursively, so an experiment's OUT works too) is opened
read-only: listing never creates, migrates or locks a store, and a mission still running keeps
writing to its own. The report beside a store (`report.json`), when there is one, says how
the mission ended; a store without one belongs to a mission interrupted or crashed (or still
running). A file that is not a readable store is listed as unreadable, with the reason.
"""

from __future__ import annotations

import json
import sqlite3
import time
from pathlib import Path
from typing import Any

from rich import box
from rich.table import Table
from rich.text import Text

from coordinator.store import STORE_FILE, MissionStore, describe_error
from deploy.entry_view import STYLE, WORDS
from qlacs_kernel.auth import refusal_lines
from qlacs_kernel.entry import entry_of
from qlacs_kernel.errors import ConfigError


def entry(db_path: Path) -> dict[str, Any]:
    """What `qlacs history` shows of one store (and the report beside it)."""
    base: dict[str, Any] = {"store": str(db_path), "run_dir": str(db_path.parent),
                            "refused": []}  # the report's authentication refusals, in words
    try:
        store = MissionStore.open_read_only(db_path)
        try:
            meta = store.meta() or {}
            results = store.results()
        finally:
            store.close()
    except (ConfigError, sqlite3.Error, ValueError) as err:
        # The table names the store already: the reason alone.
        reason = (str(err).removeprefix(f"mission store {db_path}: ")
                  if isinstance(err, ConfigError) else _describe_any(err))
        return base | {"outcome": "unreadable", "reason": str(reason), "started_at": None,
                       "sort_at": _mtime(db_path), "mission": None, "mine": None,
                       "robots": None, "planner": None, "makespan": None, "duplicates": None,
                       "missed": None, "inspected": None, "report": None,
                       "entry_decision": None}
    if not isinstance(meta, dict):
        meta = {}
    started = meta.get("started_at")
    started = float(started) if isinstance(started, int | float) else None
    by_room: dict[str, set[str]] = {}
    rechecked: set[str] = set()  # a re-inspection is wanted, not a duplicate
    for room, robot, rec in results:
        by_room.setdefault(room, set()).add(robot)
        if isinstance(rec, dict) and rec.get("recheck"):
            rechecked.add(room)
    out = base | {
        "mission": store.mission, "started_at": started,
        "sort_at": started or _mtime(db_path), "mine": meta.get("mine"),
        "robots": meta.get("robots"), "planner": meta.get("planner"), "makespan": None,
        "duplicates": sum(len(robots) > 1 + (room in rechecked)
                          for room, robots in by_room.items()), "missed": None,
        "inspected": len(by_room), "outcome": "unfinished",
        "reason": "no report: interrupted or crashed (or still running)", "report": None,
        "entry_decision": None}
    report = _report(db_path.parent / "report.json", store.mission)
    if report is not None:
        missed = report.get("missed") or []
        out |= {"makespan": report.get("makespan"), "missed": len(missed),
                "duplicates": len(report.get("duplicates") or []), "reason": None,
                "refused": refusal_lines((report.get("rejected_messages") or {}).get(
                    "by_kind") or {}),
                "report": str(db_path.parent / "report.json"),
                # A report written before reports carried the decision: the same function.
                "entry_decision": _decision(report)}
        if report.get("complete"):
            out["outcome"] = "complete"
        elif report.get("aborted"):
            out |= {"outcome": "aborted", "reason": str(report["aborted"])}
        else:
            out["outcome"] = "incomplete"
    return out


def _decision(report: dict[str, Any]) -> str | None:
    """The report's entry decision; None for a report too damaged to say."""
    try:
        return entry_of(report)["decision"]
    except (AttributeError, TypeError, KeyError, ValueError):
        return None


def _describe_any(err: Exception) -> str:
    return describe_error(err) if isinstance(err, sqlite3.Error) else f"bad contents: {err}"


def _report(path: Path, mission: str) -> dict[str, Any] | None:
    try:
        report = json.loads(path.read_text())
    except (OSError, ValueError):
        return None
    if not isinstance(report, dict) or report.get("mission") != mission:
        return None  # someone else's report (a --report of another mission)
    return report


def _mtime(path: Path) -> float:
    try:
        return path.stat().st_mtime
    except OSError:
        return 0.0


def find(root: Path, limit: int | None = None) -> list[dict[str, Any]]:
    """Every store under `root`, newest first (`limit`: only that many)."""
    stores = sorted(root.rglob(STORE_FILE)) if root.is_dir() else []
    entries = [entry(p) for p in stores if p.is_file()]
    entries.sort(key=lambda e: (e["sort_at"], e["store"]), reverse=True)
    for e in entries:
        e.pop("sort_at")
    return entries[:limit] if limit is not None else entries


def outcome_text(e: dict[str, Any]) -> str:
    if e["outcome"] in ("incomplete", "aborted") and e["missed"]:
        return f"{e['outcome']} ({e['missed']} missed)"
    if e["outcome"] == "unreadable":
        return f"unreadable: {e['reason']}"
    return e["outcome"]


def local_time(t: float | None) -> str:
    return "-" if t is None else time.strftime("%Y-%m-%d %H:%M", time.localtime(t))


def table(entries: list[dict[str, Any]], cwd: Path | None = None) -> Table:
    """The missions as a rich table that fits 80 columns: each cell holds a few short lines
    (the mission, its mine and run directory; the team; the outcome and its figures)."""
    t = Table(box=box.SIMPLE_HEAD, pad_edge=False, leading=1)
    t.add_column("started", no_wrap=True)
    t.add_column("mission, mine, run dir", overflow="fold")
    t.add_column("team", overflow="fold")
    t.add_column("entry, outcome", overflow="fold", max_width=20)
    for e in entries:
        style = {"complete": "green", "incomplete": "yellow", "aborted": "red",
                 "unreadable": "magenta"}.get(e["outcome"], "")
        what = Text(e["mission"] or "?")
        if e["mine"]:
            what.append("\n" + e["mine"], style="dim")
        what.append("\n" + _shown(e["run_dir"], cwd), style="dim")
        team = "-" if e["robots"] is None else (
            f"{e['robots']} robot{'s' if e['robots'] != 1 else ''}")
        if e["planner"]:
            team += "\n" + e["planner"]
        outcome = Text()
        if e["entry_decision"]:
            outcome.append(WORDS[e["entry_decision"]] + "\n", style=STYLE[e["entry_decision"]])
        outcome.append(outcome_text(e), style=style)
        if e["makespan"] is not None:
            outcome.append(f"\nmakespan {_cell(e['makespan'])}")
        if e["duplicates"] is not None:
            outcome.append(f"\n{e['duplicates'] or 'no'} duplicate"
                           f"{'' if e['duplicates'] == 1 else 's'}")
        for line in e.get("refused") or []:
            outcome.append("\n" + line, style="red")
        t.add_row(local_time(e["started_at"]).replace(" ", "\n"), what, team, outcome)
    return t


def _cell(x: Any) -> str:
    if x is None:
        return "-"
    return f"{x:g}" if isinstance(x, float) else str(x)


def _shown(path: str, cwd: Path | None) -> str:
    if cwd is None:
        return path
    try:
        return str(Path(path).resolve().relative_to(cwd.resolve()))
    except ValueError:
        return path
