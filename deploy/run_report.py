"""What becomes of a run's report (`qlacs run` and `qlacs launch`): read back, completed after
Ctrl-C, counted with the rendezvous's rejections, and turned into the run's exit code."""

from __future__ import annotations

import json
from pathlib import Path

from qlacs_kernel import entry


def interrupted_report(report: dict | None, mission: str, mine: str) -> dict:
    """What a mission stopped by Ctrl-C gathered: the coordinator's report (it writes one as
    it stops: aborted, `complete: false`; or the finished one, if it had finished), or,
    stopped before it could, an empty one (`complete: false`); `interrupted: true`."""
    out = dict(report) if report is not None else {
        "schema": "qlacs.report/1", "mission": mission, "mine": mine, "complete": False,
        "robots": [], "rooms": {}, "missed": [], "duplicates": [], "failures": [],
        "aborted": "interrupted before the coordinator wrote a report"}
    out["interrupted"] = True  # `complete` as the coordinator wrote it: false unless it was
    return out


def mission_code(problem: str | None, report: dict | None) -> int:
    """The exit code of a mission run or launch: 130 interrupted, 1 a problem (the mission
    did not end with a report), else the code of its entry decision (`qlacs_kernel.entry`:
    4 do not enter, 3 aborted, 1 rooms not inspected, 5 inconclusive, 0 clear)."""
    if problem == "interrupted":
        return entry.EXIT_INTERRUPTED
    code = entry.exit_code(entry.entry_of(report)) if report is not None else None
    if problem is not None and code != entry.EXIT_DO_NOT_ENTER:  # a known hazard still says so
        return entry.EXIT_NOT_INSPECTED
    return entry.EXIT_NOT_INSPECTED if code is None else code


def add_rejections(report: dict, process: str, counts: dict[str, int]) -> None:
    """Count what `process` rejected into the report's totals (the rendezvous is this one,
    which the coordinator cannot ask)."""
    if not counts:
        return
    bad = report.setdefault("rejected_messages", {"total": 0, "by_kind": {}, "by_process": {}})
    bad.setdefault("by_process", {})[process] = dict(counts)
    kinds = bad.setdefault("by_kind", {})
    for kind, n in counts.items():
        kinds[kind] = kinds.get(kind, 0) + n
    bad["total"] = sum(kinds.values())


def log_tail(path: Path) -> str:
    """The last line a process wrote to its log (what it said before it stopped)."""
    lines = path.read_text(errors="replace").strip().splitlines()
    return lines[-1] if lines else "no output"


def parse_report(raw: str | bytes | None) -> dict | None:
    """A report's JSON, or None if there is none or it is not JSON."""
    try:
        return json.loads(raw) if raw else None
    except ValueError:
        return None


def read_report(path: Path) -> dict | None:
    try:
        return parse_report(path.read_bytes())
    except OSError:
        return None
