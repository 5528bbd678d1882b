"""Human views of a mission for a mine engineer: the summary after `qlacs run`, and the tables
`qlacs status` shows. Plain rich tables that fit 80 columns."""

from __future__ import annotations

from typing import Any

from rich import box
from rich.console import Group
from rich.progress_bar import ProgressBar
from rich.table import Table
from rich.text import Text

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


def robots_table(robots: list[dict[str, Any]], live: bool = False) -> Table:
    t = Table(title="Robots", box=box.SIMPLE_HEAD, title_justify="left", pad_edge=False)
    for col in ("robot", "pid", "status", "from", "exit" if not live else "room",
                "inspected", "ignored", "cost", "memory" if not live else "progress"):
        t.add_column(col, overflow="fold")
    for r in robots:
        last = (r.get("exit") or "-") if not live else (r.get("room") or "-")
        if live:
            extra = f"{r.get('step', 0)}/{r.get('route_length', 0)}"
        else:
            extra = _mb(r.get("rss_bytes"))
        status = r.get("status", "?")
        style = {"dead": "bold red", "shutdown": "green"}.get(status, "")
        if r.get("recalled"):
            status = "dead, back"
        t.add_row(r["id"], str(r.get("pid") or "-"), Text(status, style=style),
                  r.get("entrance") or "-", last, ",".join(r.get("inspected") or []) or "-",
                  ",".join(r.get("ignored") or []) or "-", _num(r.get("cost")), extra)
    return t


_SHOWN = (("ch4", "CH4 %"), ("o2", "O2 %"), ("co", "CO ppm"), ("rc_mm", "roof mm"))
ROOMS_IN_FULL = 30


def _reading(value: float | None) -> str:
    return "-" if value is None else f"{value:.2f}".rstrip("0").rstrip(".")


def rooms_table(rooms: dict[str, dict[str, Any]], detail: bool = True) -> Table:
    """Rooms with verdicts; with `detail`, the key readings and why a room is not safe. A large
    mine shows only the rooms that are not safe (the title says how many others are)."""
    shown = rooms
    title = "Rooms"
    if len(rooms) > ROOMS_IN_FULL:
        shown = {r: i for r, i in rooms.items() if i.get("verdict") != "safe"}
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
        t.add_column("why", overflow="fold", max_width=30)
    for room, info in shown.items():
        row: list[Any] = [room, ",".join(info.get("inspected_by") or []) or "-",
                          verdict_text(info.get("verdict"))]
        if detail:
            readings = info.get("readings") or {}
            row += [_reading(readings.get(name)) for name, _ in _SHOWN]
        if reasons:
            row.append(_why(info.get("reasons") or []))
        t.add_row(*row)
    return t


def _why(reasons: list[str]) -> str:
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


def headline(report: dict[str, Any]) -> Text:
    rooms = report["rooms"]
    n = len(rooms)
    if report.get("aborted"):
        return Text(f"Mission {report['mission']} ABORTED: {report['aborted']}", style="bold red")
    if report["complete"]:
        once = not report["duplicates"]
        text = (f"Mission {report['mission']} on {report['mine']}: COMPLETE, all {n} rooms "
                f"inspected{' exactly once' if once else ''}")
        return Text(text, style="bold green")
    parts = []
    if report["missed"]:
        parts.append(f"{len(report['missed'])} room(s) NOT inspected: "
                     f"{', '.join(report['missed'])}")
    if report.get("unreachable"):
        parts.append(f"{len(report['unreachable'])} unreachable room(s) left out: "
                     f"{', '.join(report['unreachable'])}")
    return Text(f"Mission {report['mission']} on {report['mine']}: NOT CLEARED - "
                + "; ".join(parts), style="bold red")


def hazard_lines(report: dict[str, Any]) -> list[Text]:
    out = []
    for key, style, label in (("unsafe", "bold red", "UNSAFE - do not enter"),
                              ("warning", "yellow", "warning"),
                              ("inconclusive", "magenta", "inconclusive - re-inspect")):
        if report.get(key):
            out.append(Text(f"{label}: {', '.join(report[key])}", style=style))
    if not out and report.get("complete"):
        out.append(Text("No hazard found: every room is safe by the profile's limits.",
                        style="green"))
    return out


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
                f"{','.join(rooms)} by {who}" for who, rooms in by.items())
        out.append(Text(text, style="yellow"))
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
    rest = {k: n for k, n in (bad.get("by_kind") or {}).items() if not k.startswith(DENIED)}
    if denied:
        where = ", ".join(f"{p} {sum(n for k, n in c.items() if k.startswith(DENIED))}"
                          for p, c in sorted((bad.get("by_process") or {}).items())
                          if any(k.startswith(DENIED) for k in c))
        out.append(Text(f"Access control refused {sum(denied.values())} message(s) ("
                        + ", ".join(f"{k} {n}" for k, n in sorted(denied.items()))
                        + f"; refused by {where}): a process sent under keys it may not "
                        "use, and none of it reached the mission.", style="red"))
    if rest:
        kinds = ", ".join(f"{k} {n}" for k, n in sorted(rest.items()))
        out.append(Text(f"Rejected {sum(rest.values())} bad message(s) on the bus ({kinds}); "
                        "every process went on.", style="yellow"))
    return out


DENIED = "access-denied "


def summary(report: dict[str, Any], extra: list[str] | None = None) -> Group:
    """The whole end-of-mission summary."""
    lines: list[Any] = [headline(report), *hazard_lines(report), *failure_lines(report),
                        Text("")]
    lines.append(robots_table(report["robots"]))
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
    dups = report.get("duplicates") or []
    lines.append(Text(f"Duplicates: {', '.join(dups) if dups else 'none'}; missed: "
                      f"{', '.join(report['missed']) if report['missed'] else 'none'}."))
    secure = (report.get("launcher") or {}).get("secure")
    if secure:
        refused = sum(n for k, n in ((report.get("rejected_messages") or {}).get("by_kind")
                                     or {}).items() if k.startswith(DENIED))
        lines.append(Text(f"Secure: every link mutual TLS with access control (certificates "
                          f"in {secure['directory']}); "
                          + (f"{refused} message(s) refused." if refused
                             else "nothing was refused.")))
    rss = [r["rss_bytes"] for r in report["robots"] if r.get("rss_bytes")]
    if rss:
        each = _mb(min(rss)) if _mb(min(rss)) == _mb(max(rss)) else (
            f"{_mb(min(rss))}-{_mb(max(rss))}")
        lines.append(Text(f"Memory: robots {each} peak RSS each, coordinator "
                          f"{_mb(report.get('coordinator_rss_bytes'))}."))
    for line in extra or []:
        lines.append(Text(line))
    return Group(*lines)


# ---------------------------------------------------------------------------------------------
# The live view of `qlacs status`: one frame, built from what `deploy.monitor.Watch` knows.

LIVE_EVENTS = 8
#: A mine with more rooms than this is summed up in a few lines instead of a row per room.
LIVE_ROOMS_IN_FULL = 30
_PHASE_STYLE = {"running": "bold cyan", "finished": "bold green", "aborted": "bold red"}
_ROOM_STATE_STYLE = {"inspected": "green", "claimed": "cyan", "not inspected": "dim"}
_ALIVE_STYLE = {"yes": "green", "LOST": "bold red", "dead": "bold red", "back": "yellow",
                "-": "dim", "?": "dim"}


def clock(seconds: float | None) -> str:
    """Elapsed time as m:ss (h:mm:ss past an hour)."""
    if seconds is None:
        return "-"
    h, rest = divmod(int(max(0.0, seconds)), 3600)
    m, s = divmod(rest, 60)
    return f"{h}:{m:02d}:{s:02d}" if h else f"{m}:{s:02d}"


def _line(*parts: Any) -> Text:
    """One line that is cut with an ellipsis rather than wrapped."""
    text = Text.assemble(*parts)
    text.no_wrap, text.overflow = True, "ellipsis"
    return text


def _live_header(f: dict[str, Any]) -> Table:
    head = Table.grid(expand=True, padding=(0, 1))
    head.add_column(ratio=1, no_wrap=True, overflow="ellipsis")
    head.add_column(justify="right", no_wrap=True)
    phase = f.get("phase") or "?"
    head.add_row(_line(("mission ", "dim"), (str(f.get("mission")), "bold"), "  ",
                       (phase.upper(), _PHASE_STYLE.get(phase, "yellow"))),
                 Text(f"elapsed {clock(f.get('elapsed_s'))}"))
    plan = f"plan epoch {f['epoch']}" if f.get("epoch") else "no plan yet"
    if f.get("makespan") is not None:
        plan += f", makespan {_num(f['makespan'])}"
        # The bound is epoch 1's (every robot from its entrance): a re-plan is another
        # problem, and "makespan 5 (bound 7)" after a death read as a contradiction.
        if f.get("lower_bound") is not None and f.get("epoch") == 1:
            plan += f" (bound {_num(f['lower_bound'])})"
    head.add_row(_line(f"{f.get('mine') or '?'} / {f.get('planner') or '?'}, {plan}"),
                 Text(f"robots up {f.get('up', 0)}/{len(f.get('robots') or [])}"))
    return head


def _live_bar(f: dict[str, Any]) -> Table:
    rooms = f.get("rooms") or []
    done = sum(1 for r in rooms if r[1] == "inspected")
    claimed = sum(1 for r in rooms if r[1] == "claimed")
    bar = Table.grid(padding=(0, 1))
    bar.add_row(ProgressBar(total=max(1, len(rooms)), completed=done, width=36),
                _line(f"{done}/{len(rooms)} rooms inspected"
                      + (f", {claimed} claimed" if claimed else "")))
    return bar


def _live_robots(robots: list[dict[str, Any]]) -> Table:
    t = Table(title="Robots", box=box.SIMPLE_HEAD, title_justify="left", pad_edge=False,
              show_edge=False, collapse_padding=True)
    # Minimum widths for what changes as the mission goes on, so that columns do not shift
    # from one frame to the next.
    t.add_column("robot", overflow="fold")
    t.add_column("alive", no_wrap=True, min_width=5)
    t.add_column("doing", no_wrap=True, min_width=9)
    t.add_column("room", overflow="fold", min_width=4)
    t.add_column("step", justify="right", no_wrap=True, min_width=5)
    t.add_column("insp", justify="right")
    t.add_column("cost", justify="right", min_width=5)
    t.add_column("Q n", justify="right", min_width=3)
    t.add_column("Q max", justify="right")
    t.add_column("Q last", justify="right")
    for r in robots:
        alive = r.get("alive") or "?"
        steps = f"{r.get('step', 0)}/{r['route_length']}" if r.get("route_length") else "-"
        t.add_row(r["id"], Text(alive, style=_ALIVE_STYLE.get(alive, "")),
                  Text(r.get("doing") or "-", style="green" if r.get("doing") == "shut down"
                       else ""),
                  r.get("room") or "-", steps, str(r.get("inspected", 0)), _num(r.get("cost")),
                  str(r["q_entries"]) if r.get("q_entries") is not None else "-",
                  _num(r.get("q_max")), _num(r.get("q_last")))
    return t


def _live_rooms_table(rooms: list[tuple[str, str, str, str | None]]) -> Table:
    t = Table(title="Rooms", box=box.SIMPLE_HEAD, title_justify="left", pad_edge=False,
              show_edge=False)
    t.add_column("room", overflow="fold")
    t.add_column("state", overflow="fold", min_width=13)
    t.add_column("by", overflow="fold", min_width=3)
    t.add_column("verdict", overflow="fold", min_width=12)
    for room, state, by, verdict in rooms:
        t.add_row(room, Text(state, style=_ROOM_STATE_STYLE.get(state, "")), by or "-",
                  verdict_text(verdict) if verdict else Text("-", style="dim"))
    return t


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


def _live_rooms_summary(rooms: list[tuple[str, str, str, str | None]]) -> Group:
    """A big mine in a few lines: counts, the rooms not safe, the claims, the rooms left."""
    done = [r for r in rooms if r[1] == "inspected"]
    claimed = [r for r in rooms if r[1] == "claimed"]
    left = [r[0] for r in rooms if r[1] != "inspected"]
    counts = {v: sum(1 for r in done if r[3] == v) for v in ("safe", "warning", "unsafe",
                                                             "inconclusive")}
    shown = ", ".join(f"{n} {v.upper() if v == 'unsafe' else v}" for v, n in counts.items() if n)
    lines: list[Any] = [Text("Rooms", style="italic"),
                        _line(f"{len(done)} of {len(rooms)} inspected"
                              + (f" ({shown})" if shown else "")
                              + f"; {len(claimed)} claimed, {len(left) - len(claimed)} "
                              "not inspected")]
    bad = [r for r in done if r[3] != "safe"]
    if bad:
        lines.append(_line("not safe: ", *[
            part for i, (room, _, by, verdict) in enumerate(bad) for part in (
                (", " if i else ""), (room, ""), " ", verdict_text(verdict), f" ({by})")]))
    if claimed:
        lines.append(_line("claimed: " + ", ".join(f"{r[0]} by {r[2]}" for r in claimed)))
    if left:
        lines.append(Text(f"left ({len(left)}): {_names(left)}"))
    return Group(*lines)


def live_view(frame: dict[str, Any], rooms_full: bool = True, events: int = LIVE_EVENTS
              ) -> Group:
    """One frame of `qlacs status`: header, progress, robots, rooms, the last events.

    `frame` is what `deploy.monitor.Watch.frame` builds; `rooms_full` asks for a row per room
    (granted up to LIVE_ROOMS_IN_FULL rooms), `events` how many of the last events to show.
    Every line fits the console's width: long lines are cut, tables fold."""
    rooms = frame.get("rooms") or []
    parts: list[Any] = [_live_header(frame), _live_bar(frame)]
    if frame.get("note"):
        parts.append(_line((frame["note"], "yellow")))
    parts += [Text(""), _live_robots(frame.get("robots") or []), Text("")]
    if rooms_full and len(rooms) <= LIVE_ROOMS_IN_FULL:
        parts.append(_live_rooms_table(rooms))
    else:
        parts.append(_live_rooms_summary(rooms))
    parts.append(Text(""))
    if events > 0:
        parts.append(Text("Last events", style="italic"))
        shown = (frame.get("events") or [])[-events:]
        for stamp, text in shown:
            parts.append(_line((f"{stamp:>7} ", "dim"), text))
        if not shown:
            parts.append(Text("(none yet)", style="dim"))
    return Group(*parts)
