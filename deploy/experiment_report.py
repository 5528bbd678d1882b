"""The writers of `qlacs experiment`: report.md, runs.csv, the statistics and table cells.

Pure functions of the rows and settings that `deploy.experiment` gathers, so they can be
checked on hand-made rows. Everything `report_markdown` writes above MEASURED is a function
of the command line; what the machine decides goes below it (see `deploy.experiment`).
"""

from __future__ import annotations

import csv
import io
import platform
import shlex
import statistics
from pathlib import Path
from typing import Any

from qlacs_kernel.fleet import robot_ids
from qlacs_kernel.keys import natural_key

MEASURED = "## Measured on this machine"
#: The per-run fields, in the order of runs.csv (`inspected` becomes one column per robot).
FIELDS = ("planner", "robots", "run", "seed", "mission", "complete", "entry_decision",
          "makespan", "lower_bound",
          "mission_time_s", "wall_time_s", "learning_bytes", "peak_rss_mb", "inspected",
          "duplicates", "missed", "failures", "deaths", "run_dir", "problem",
          # The radio model (`deploy.experiment_sim.comms_fields`), after the columns of old.
          "comms", "comms_range", "policy", "results_at_base_s", "rooms_at_base", "late_results",
          "late_max_s", "out_of_contact_s")
#: What the statistics tables summarise: (row field, label).
STATS = (("makespan", "Makespan"), ("mission_time_s", "Time (s)"),
         ("learning_bytes", "Memory (bytes)"), ("duplicates", "Duplicates"))


def runs_csv(rows: list[dict[str, Any]]) -> str:
    """One line per run; `inspected` as one column per robot (R1..Rn), rooms joined by ","."""
    ids = sorted({rid for row in rows for rid in row["inspected"]}, key=natural_key)
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    head = [f for f in FIELDS if f != "inspected"]
    w.writerow(head + [f"inspected_{rid}" for rid in ids])
    for row in rows:
        w.writerow(["" if row.get(f) is None else row[f] for f in head]
                   + [",".join(row["inspected"].get(rid, [])) for rid in ids])
    return buf.getvalue()


def stats(values: list[float]) -> dict[str, float | None]:
    """Mean, median, min, max and sample standard deviation (None for fewer than 2)."""
    if not values:
        return dict.fromkeys(("mean", "median", "min", "max", "stdev"))
    return {"mean": statistics.mean(values), "median": statistics.median(values),
            "min": min(values), "max": max(values),
            "stdev": statistics.stdev(values) if len(values) > 1 else None}


def num(x: Any) -> str:
    """A table cell: '-' for nothing, whole numbers bare, others to 4 decimals."""
    if x is None:
        return "-"
    if isinstance(x, bool):
        return "yes" if x else "no"
    if isinstance(x, int) or float(x).is_integer():
        return str(int(x))
    return f"{x:.4f}".rstrip("0").rstrip(".")


def _table(head: list[str], body: list[list[str]]) -> list[str]:
    def line(cells: list[str]) -> str:
        return "| " + " | ".join(c.replace("|", "\\|") for c in cells) + " |"
    return [line(head), "|" + "|".join("---" for _ in head) + "|", *map(line, body), ""]


def _values(rows: list[dict[str, Any]], key: str) -> list[float]:
    return [row[key] for row in rows if row[key] is not None]


def report_markdown(data: dict[str, Any], mine_name: str, plots: list[Path], out: Path) -> str:
    """report.md: the paper's tables per team size and planner, statistics, the planners side
    by side; then, under MEASURED, what the machine decides (see `deploy.experiment`)."""
    s, rows = data["settings"], data["runs"]
    links = {x.stem: str(x.relative_to(out)) for x in plots if x.suffix == ".png"}
    seeds = f"{s['seed']}" + (f"-{s['seed'] + s['runs'] - 1}" if s["runs"] > 1 else "")
    time_note = ("simulated, on the sim clock" if s["clock"] == "sim" else
                 "measured on the wall clock, so they vary from run to run")
    md = [f"# Experiment: {', '.join(s['planners'])} on {mine_name}, "
          f"{_and([str(n) for n in s['robots']])} robots, {s['runs']} run(s) each", "",
          f"Command: `{shlex.join(data['command'])}`", "",
          f"Mine {mine_name}; clock {s['clock']}, time scale {num(s['time_scale'])} s per unit "
          f"of cost; seeds {seeds} (run k has seed {s['seed']} + k - 1); faults: "
          f"{', '.join(s['faults']) or 'none'}"
          + (f"; scenario {s['scenario']}" if s["scenario"] else "") + ".", "",
          "Time (s) is the mission time, from the plan to the last robot's shutdown "
          f"({time_note}); Memory (bytes) is the robots' learning state (their Q-tables), "
          "summed over the team, as in the paper's \"Memory usage (bytes)\"; makespan is the "
          "largest cost a robot travelled.", ""]
    faulty = bool(s["faults"] or s["scenario"])
    if faulty:
        md += ["With faults, Memory (bytes) counts the robots that shut down (a dead robot "
               "never reports its learning state).", ""]
    done = len(rows)
    total = len(s["planners"]) * len(s["robots"]) * len(_comms(s)) * s["runs"]
    ok = sum(not r["problem"] for r in rows)
    md += [f"{ok} of {total} runs completed"
           + (f"; interrupted after {done} run(s)" if data["interrupted"] else "") + ".", ""]
    for n in s["robots"]:
        md += [f"## {n} robots", ""]
        ids = robot_ids(n)
        for planner, comms in [(pl, c) for pl in s["planners"] for c in _comms(s)]:
            mine_rows = [r for r in rows if r["robots"] == n and r["planner"] == planner
                         and r.get("comms", "full") == comms]
            md += [f"### {planner}" + (f", comms {comms}" if len(_comms(s)) > 1 else ""), ""]
            if not mine_rows:
                md += ["No run finished.", ""]
                continue
            md += _table(
                ["Run", "Time (s)", "Memory (bytes)",
                 *[f"Inspected states ({rid})" for rid in ids],
                 "Makespan", "Duplicates", "Missed", *(["Deaths"] if faulty else []), "Entry"],
                [[str(r["run"]), num(r["mission_time_s"]), num(r["learning_bytes"]),
                  *[",".join(r["inspected"].get(rid, [])) or "-" for rid in ids],
                  num(r["makespan"]), num(r["duplicates"]), num(r["missed"]),
                  *([num(r["deaths"])] if faulty else []), r.get("entry_decision") or "-"]
                 for r in mine_rows])
            md += [f"Run {r['run']} failed: {r['problem']}" for r in mine_rows if r["problem"]]
            md += [""] if any(r["problem"] for r in mine_rows) else []
            completed = [r for r in mine_rows if not r["problem"]]
            if completed:
                md += [f"Statistics over the {len(completed)} completed run(s):", ""]
                md += _table(["", "Mean", "Median", "Min", "Max", "Std dev"],
                             [[label, *map(num, stats(_values(completed, key)).values())]
                              for key, label in STATS])
            else:
                md += ["No run completed: no statistics.", ""]
            md += _figures(links, f"mission-{planner}-{n}r", f"{planner}, {n} robots")
            md += _figures(links, f"timeline-{planner}-{n}r", f"{planner}, {n} robots: faults")
    if len(_comms(s)) > 1 or _comms(s) != ["full"]:
        md += _radio_section(s, rows, links)
    md += ["## Planners side by side", ""]
    md += _table(["Robots", "Planner", "Runs completed", "Median makespan", "Median time (s)",
                  "Duplicates", "Missed", "Entry"], [
        [str(n), planner, f"{sum(not r['problem'] for r in sel)}/{len(sel)}",
         num(_median(_values(sel, "makespan"))), num(_median(_values(sel, "mission_time_s"))),
         num(sum(_values(sel, "duplicates"))), num(sum(_values(sel, "missed"))),
         _decisions(sel)]
        for n in s["robots"] for planner in s["planners"]
        for sel in [[r for r in rows if r["robots"] == n and r["planner"] == planner]]])
    md += [MEASURED, "",
           "These depend on the machine's speed and load, on process ids and on the date: they "
           "differ between two runs of the same experiment. Wall time is a whole run's, from "
           "starting its processes to having stopped them all; peak RSS is the largest robot "
           "process's.", "",
           f"Started {data['started_at']}, finished {data['finished_at']} on host "
           f"{data['host']} ({data['cpus']} CPUs, Python {platform.python_version()}).", ""]
    md += _table(["Robots", "Planner", "Median wall time (s)", "Min", "Max",
                  "Median peak RSS (MB)"], [
        [str(n), planner, num(_median(w := _values(sel, "wall_time_s"))),
         num(min(w) if w else None), num(max(w) if w else None),
         num(_median(_values(sel, "peak_rss_mb")))]
        for n in s["robots"] for planner in s["planners"]
        for sel in [[r for r in rows if r["robots"] == n and r["planner"] == planner]]])
    md += _table(["Planner", "Robots", "Run", "Mission", "Wall time (s)", "Peak RSS (MB)",
                  "Run dir"],
                 [[r["planner"], str(r["robots"]), str(r["run"]), r["mission"],
                   num(r["wall_time_s"]), num(r["peak_rss_mb"]), _rel(r["run_dir"], out)]
                  for r in rows])
    md += _figures(links, "scaling", "makespan, wall time and memory against team size")
    return "\n".join(md).rstrip("\n") + "\n"


def _comms(s: dict[str, Any]) -> list[str]:
    return list(s.get("comms") or ["full"])  # an experiment from before the comms axis: full


def _radio_section(s: dict[str, Any], rows: list[dict[str, Any]], links: dict[str, str]
                   ) -> list[str]:
    """The radio models side by side: per team, planner and model (range, policy), runs
    completed, median makespan, median seconds until every room's result is at base (where
    a result counts), late results, deaths."""
    md = ["## Radio models side by side", "",
          "Makespan: of the complete runs. At base (s): from the plan until every room's "
          "result was stored at base (simulated seconds; `-` when a room never got one); rooms "
          "at base: how many rooms' results got there. Late: results that reached "
          "base more than 1 s after their inspection, median count per run. Policy carry "
          "keeps a robot out of contact working; recall is the policy before (a robot cut "
          "off is dead, recalled).", ""]
    md += _table(["Robots", "Planner", "Comms", "Range", "Policy", "Runs completed",
                  "Median makespan", "Median at base (s)", "Max at base (s)",
                  "Median rooms at base", "Median late", "Deaths"], [
        [str(n), planner, comms.split(":")[0], num(sel[0].get("comms_range")) if sel else "-",
         (sel[0].get("policy") or "-") if sel else "-",
         f"{sum(not r['problem'] for r in sel)}/{len(sel)}",
         num(_median([r["makespan"] for r in sel if r["complete"] and r["makespan"] is not None])),
         num(_median(ab := [r["results_at_base_s"] for r in sel
                            if r.get("results_at_base_s") is not None])),
         num(max(ab) if ab else None),
         num(_median([r["rooms_at_base"] for r in sel if r.get("rooms_at_base") is not None])),
         num(_median([r["late_results"] for r in sel if r.get("late_results") is not None])),
         num(sum(r["deaths"] or 0 for r in sel))]
        for n in s["robots"] for planner in s["planners"] for comms in _comms(s)
        for sel in [[r for r in rows if r["robots"] == n and r["planner"] == planner
                     and r.get("comms", "full") == comms]]])
    return md + _figures(links, "comms", "makespan and time until every result is at base "
                         "against the radio range, per policy")


def _decisions(rows: list[dict[str, Any]]) -> str:
    """How many runs ended with each entry decision ("10 clear", "7 clear, 3 not-cleared")."""
    counts: dict[str, int] = {}
    for r in rows:
        d = r.get("entry_decision") or "no report"
        counts[d] = counts.get(d, 0) + 1
    return ", ".join(f"{n} {d}" for d, n in counts.items()) or "-"


def _figures(links: dict[str, str], stem: str, title: str) -> list[str]:
    if stem not in links:
        return []
    png = links[stem]
    return [f"![{title}]({png}) ([SVG]({png[:-4]}.svg))", ""]


def _median(values: list[float]) -> float | None:
    return statistics.median(values) if values else None


def _and(items: list[str]) -> str:
    return items[0] if len(items) == 1 else ", ".join(items[:-1]) + " and " + items[-1]


def _rel(path: str, out: Path) -> str:
    try:
        return str(Path(path).relative_to(out))
    except ValueError:
        return path
