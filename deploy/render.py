"""Human views of a mission for a mine engineer: the summary after `qlacs run` (and `qlacs
replay`). Plain rich tables that fit 80 columns on a terminal; off one (`deploy.consoles`)
nothing is wrapped. The live view of `qlacs status` is `deploy.render_live`."""

from __future__ import annotations

from typing import Any

from rich import box
from rich.console import Group
from rich.table import Table
from rich.text import Text

from deploy.entry_view import lines as entry_lines
from deploy.entry_view import names, why
from deploy.render_contact import contact_lines
from deploy.render_sensors import sensor_lines, suspect_text
from qlacs_kernel.auth import parse_refusal, refusal_lines
from qlacs_kernel.entry import entry_of

_VERDICT_STYLE = {"safe": "green", "warning": "yellow", "unsafe": "bold red",
                  "inconclusive": "magenta", None: "dim"}


def _mb(n: int | None) -> str:
    return f"{n / 1e6:.0f} MB" if n else "-"


def _num(x: float | None) -> str:
    if x is None:
        return "-"
    return f"{x:g}" if float(x).is_integer() else f"{x:.2f}"


def verdict_text(verdict: str | None) -> Text:
    return Text(verdict.upper() if verdict == "unsafe" else (verdict or "not inspected"),
                style=_VERDICT_STYLE.get(verdict, ""))


def robots_table(robots: list[dict[str, Any]], counts: bool = False) -> Table:
    """One row per robot; with `counts` (a big mine) how many rooms it inspected and ignored
    rather than their names (a robot's 100 room names made a row 20 lines high)."""
    t = Table(title="Robots", box=box.SIMPLE_HEAD, title_justify="left", pad_edge=False)
    for col in ("robot", "pid", "status", "from", "exit", "inspected", "ignored", "cost",
                "memory"):
        t.add_column(col, overflow="fold", justify="right" if counts and col in (
            "inspected", "ignored") else "left")

    def rooms(names: list[str] | None) -> str:
        return str(len(names or [])) if counts else ",".join(names or []) or "-"

    for r in robots:
        status = r.get("status", "?")
        style = {"dead": "bold red", "shutdown": "green"}.get(status, "")
        if r.get("recalled"):
            status = "dead, back"
        if r.get("sensor_suspect"):
            status += f", {suspect_text(r['sensor_suspect'])}"
        t.add_row(r["id"], str(r.get("pid") or "-"), Text(status, style=style),
                  r.get("entrance") or "-", r.get("exit") or "-", rooms(r.get("inspected")),
                  rooms(r.get("ignored")), _num(r.get("cost")), _mb(r.get("rss_bytes")))
    return t


_SHOWN = (("ch4", "CH4 %"), ("o2", "O2 %"), ("co", "CO ppm"), ("rc_mm", "roof mm"))
ROOMS_IN_FULL = 30


def _reading(value: float | None) -> str:
    return "-" if value is None else f"{value:.2f}".rstrip("0").rstrip(".")


def rooms_table(rooms: dict[str, dict[str, Any]], detail: bool = True) -> Table | Text:
    """Rooms with verdicts; with `detail`, the key readings and why a room is not safe. A large
    mine shows only the rooms that are not safe (the title says how many others are), or one
    line if every room is safe (not a table header over no rows)."""
    shown = rooms
    title = "Rooms"
    if len(rooms) > ROOMS_IN_FULL:
        shown = {r: i for r, i in rooms.items() if i.get("verdict") != "safe"}
        if not shown:
            return Text(f"Rooms: all {len(rooms)} inspected and safe.")
        title = f"Rooms not safe ({len(rooms) - len(shown)} of {len(rooms)} rooms safe)"
    t = Table(title=title, box=box.SIMPLE_HEAD, title_justify="left", pad_edge=False)
    t.add_column("room")
    t.add_column("by")
    t.add_column("verdict")
    if detail:
        for _, label in _SHOWN:
            t.add_column(label, justify="right")
    reasons = detail and any(i.get("reasons") for i in shown.values())
    if reasons:
        t.add_column("why", overflow="fold")  # folds on a terminal; off one, one line
    for room, info in shown.items():
        row: list[Any] = [room, ",".join(info.get("inspected_by") or []) or "-",
                          verdict_text(info.get("verdict"))]
        if detail:
            readings = info.get("readings") or {}
            row += [_reading(readings.get(name)) for name, _ in _SHOWN]
        if reasons:
            row.append(why(info.get("reasons") or []))
        t.add_row(*row)
    return t


def headline(report: dict[str, Any]) -> Text:
    """The coverage line (below the entry decision): were all rooms inspected, and once."""
    rooms = report["rooms"]
    n = len(rooms)
    if report.get("aborted"):
        return Text(f"Mission {report['mission']} ABORTED: {report['aborted']}", style="bold red")
    if report["complete"]:
        again = [r for r, info in rooms.items() if info.get("reinspected")]
        disputed = [r for r, info in rooms.items() if info.get("disputed")]
        once = not report["duplicates"] and not again and not disputed
        notes = ([f"{', '.join(again)} re-inspected"] if again else []) + (
            [f"{', '.join(disputed)} disputed"] if disputed else [])
        return Text(f"Mission {report['mission']} on {report['mine']}: COMPLETE, all {n} rooms "
                    f"inspected{' exactly once' if once else ''}"
                    + (f" ({'; '.join(notes)})" if notes else ""))
    parts = []
    if report["missed"]:
        parts.append(f"{len(report['missed'])} room(s) NOT inspected: "
                     f"{names(report['missed'])}")
    if report.get("unreachable"):
        parts.append(f"{len(report['unreachable'])} unreachable room(s) left out: "
                     f"{names(report['unreachable'])}")
    return Text(f"Mission {report['mission']} on {report['mine']}: INCOMPLETE - "
                + "; ".join(parts), style="yellow")


def failure_lines(report: dict[str, Any]) -> list[Text]:
    """What went wrong and how the mission coped, one line per event."""
    out = []
    for f in report.get("failures") or []:
        how = ("killed" if f.get("killed_at") else "frozen" if f.get("paused_at")
               else "lost")
        text = f"{f['robot']} {how}"
        if f.get("detection_latency_s") is not None:
            text += f", noticed after {f['detection_latency_s'] * 1000:.0f} ms"
        if f.get("replan_epoch"):
            text += (f"; re-planned by {f.get('replan_by')} in {f.get('replan_s') or 0:.3f} s "
                     f"(plan epoch {f['replan_epoch']})")
        taken = f.get("taken_over") or {}
        if taken:
            by: dict[str, list[str]] = {}
            for room, who in taken.items():
                by.setdefault(who, []).append(room)
            text += "; its rooms taken over: " + ", ".join(
                f"{_names(rooms, 60) if len(rooms) > 8 else ','.join(rooms)} by {who}"
                for who, rooms in by.items())
        out.append(Text(text, style="yellow"))
    out += [Text(line, style="yellow") for line in sensor_lines(report)]
    for r in report.get("robots") or []:
        if r.get("recalled"):
            out.append(Text(f"{r['id']} came back after it was declared dead: recalled, its "
                            f"{len(r.get('inspected') or [])} result(s) kept", style="yellow"))
    restarts = (report.get("launcher") or {}).get("restarts") or {}
    for role, n in restarts.items():
        if n:
            out.append(Text(f"The {role} process died and was restarted {n} time(s); nothing "
                            "it had stored was lost.", style="yellow"))
    bad = report.get("rejected_messages") or {}
    denied = {k.removeprefix(DENIED): n for k, n in (bad.get("by_kind") or {}).items()
              if k.startswith(DENIED)}
    forged = refusal_lines(bad.get("by_kind") or {})
    out += [Text(line[0].upper() + line[1:] + " (none of it believed).", style="red")
            for line in forged]
    capped: dict[str, dict[str, int]] = {}  # sender -> reason -> count
    for k, n in (bad.get("by_kind") or {}).items():
        if k.startswith(CAPPED):
            reason, _, sender = k.removeprefix(CAPPED).rpartition(" from ")
            capped.setdefault(sender, {})[reason] = n
    rest = {k: n for k, n in (bad.get("by_kind") or {}).items()
            if not k.startswith((DENIED, CAPPED)) and parse_refusal(k) is None}
    if denied:
        where = ", ".join(f"{p} {sum(n for k, n in c.items() if k.startswith(DENIED))}"
                          for p, c in sorted((bad.get("by_process") or {}).items())
                          if any(k.startswith(DENIED) for k in c))
        out.append(Text(f"Access control refused {sum(denied.values())} message(s) ("
                        + ", ".join(f"{k} {n}" for k, n in sorted(denied.items()))
                        + f"; refused by {where}): a process sent under keys it may not "
                        "use, and none of it reached the mission.", style="red"))
    if capped:
        out.append(Text(f"Caps dropped {sum(sum(c.values()) for c in capped.values())} "
                        "message(s) before reading them (" + "; ".join(
                            f"from {who}: " + ", ".join(f"{r} {n}" for r, n in sorted(c.items()))
                            for who, c in sorted(capped.items()))
                        + "): a sender went over its budget, which holds up only that sender.",
                        style="yellow"))
    if rest:
        kinds = ", ".join(f"{k} {n}" for k, n in sorted(rest.items()))
        out.append(Text(f"Rejected {sum(rest.values())} bad message(s) on the bus ({kinds}); "
                        "every process went on.", style="yellow"))
    for who, kinds in (bad.get("by_sender") or {}).items():
        out.append(Text(f"The coordinator rejected {sum(kinds.values())} message(s) from {who} ("
                        + ", ".join(f"{k} {n}" for k, n in sorted(kinds.items())) + ").",
                        style="yellow"))
    return out


DENIED = "access-denied "
CAPPED = "capped "  # qlacs_kernel.caps: "capped <reason> from <sender>"


def summary(report: dict[str, Any], extra: list[str] | None = None) -> Group:
    """The whole end-of-mission summary: the entry decision first, then coverage."""
    lines: list[Any] = [*entry_lines(entry_of(report)), headline(report),
                        *failure_lines(report), Text("")]
    lines.append(robots_table(report["robots"], counts=len(report["rooms"]) > ROOMS_IN_FULL))
    lines.append(rooms_table(report["rooms"]))
    ms, lb = report.get("makespan"), report.get("lower_bound")
    if ms is not None:
        gap = "" if lb in (None, 0) or not report["complete"] else (
            " (optimal)" if abs(ms - lb) < 1e-9 else f" ({(ms / lb - 1) * 100:.0f}% above)")
        if report.get("failures"):
            gap = " before the failures"
        lines.append(Text(f"Makespan {_num(ms)}, lower bound {_num(lb)}{gap}; planner "
                          f"{report['planner']}, seed {report['seed']}, planned in "
                          f"{report.get('planning_time_s') or 0:.3f} s."))
    dups, missed = report.get("duplicates") or [], report["missed"]
    lines.append(Text(f"Duplicates: {_names(dups) if dups else 'none'}; missed: "
                      f"{_names(missed) if missed else 'none'}."))
    lines += [Text(line) for line in contact_lines(report)]  # under visibility only
    secure = (report.get("launcher") or {}).get("secure")
    if secure:
        refused = sum(n for k, n in ((report.get("rejected_messages") or {}).get("by_kind")
                                     or {}).items()
                      if k.startswith(DENIED) or parse_refusal(k) is not None)
        lines.append(Text(f"Secure: every link mutual TLS with access control, every message "
                          f"signed by its sender (certificates "
                          f"in {secure['directory']}); "
                          + (f"access control and signature checks refused {refused} "
                             "message(s)." if refused
                             else "access control and signature checks refused nothing.")))
    rss = [r["rss_bytes"] for r in report["robots"] if r.get("rss_bytes")]
    if rss:
        each = _mb(min(rss)) if _mb(min(rss)) == _mb(max(rss)) else (
            f"{_mb(min(rss))}-{_mb(max(rss))}")
        lines.append(Text(f"Memory: robots {each} peak RSS each, coordinator "
                          f"{_mb(report.get('coordinator_rss_bytes'))}."))
    for line in extra or []:
        lines.append(Text(line))
    return Group(*lines)


def _names(names: list[str], budget: int = 150) -> str:
    """As many names as fit in about `budget` characters, then how many more."""
    out: list[str] = []
    used = 0
    for i, name in enumerate(names):
        if out and used + len(name) + 2 > budget:
            return ", ".join(out) + f" ... (+{len(names) - i} more)"
        out.append(name)
        used += len(name) + 2
    return ", ".join(out)


# The live view of `qlacs status` (`deploy.render_live`), re-exported: imported here last, as
# it takes the helpers above from this module.
from deploy.render_live import LIVE_EVENTS, clock, live_view  # noqa: E402

__all__ = ["LIVE_EVENTS", "clock", "live_view", "rooms_table", "robots_table", "summary",
           "verdict_text"]
