"""What every `qlacs bench` suite's results go through: the consoles, the tables' style and
percentages, and the JSON holding the machine, the code, the command line and every row."""

from __future__ import annotations

import hashlib
import json
import os
import platform
import sys
from collections.abc import Callable, Iterator
from datetime import datetime
from pathlib import Path
from typing import Any

import typer
from rich import box
from rich.console import Console

#: Tables fit 100 columns with the longest SubT map name: one space between columns.
TABLE_STYLE: dict[str, Any] = {"box": box.SIMPLE_HEAD, "collapse_padding": True,
                               "pad_edge": False}

REPO = Path(__file__).resolve().parents[1]
#: The code whose figures these are: other files change while benchmarks run, and a run must
#: say which version of the planner (and of the mine generator) it measured; deploy/bench*.py
#: is every module of the suites themselves, a suite added later included.
MEASURED = ("qlacs_kernel/planning/*.py", "qlacs_kernel/mine.py", "qlacs_kernel/shortest_paths.py",
            "qlacs_kernel/mine_gen.py", "qlacs_kernel/mine_shapes.py", "coordinator/routes.py",
            "deploy/bench*.py", "deploy/sim/*.py", "robot_agent/*.py", "coordinator/*.py",
            "sensor_sim/*.py", "qlacs_kernel/codec.py", "qlacs_kernel/protocol.py",
            "qlacs_kernel/trust.py", "qlacs_kernel/hazards.py")


def gap_pct(makespan: float | None, reference: float | None) -> float | None:
    """How far above the reference a makespan is, in percent (None when there is none)."""
    if makespan is None or reference is None or not reference > 0:
        return None
    return (makespan / reference - 1) * 100


def pct(value: float) -> str:
    """A signed percentage to 0.1; a makespan a rounding error below its bound shows +0.0."""
    return f"{round(value, 1) + 0.0:+.1f}%"


def machine() -> dict[str, Any]:
    """What the figures were measured on."""
    import numpy as np

    from deploy.bench_solvers import ortools_version

    uname = os.uname()
    return {
        "os": {"sysname": uname.sysname, "nodename": uname.nodename, "release": uname.release,
               "version": uname.version, "machine": uname.machine},
        "cpu_count": os.cpu_count(), "cpus_usable": len(os.sched_getaffinity(0)),
        "cpu_model": _proc_field("/proc/cpuinfo", "model name"),
        "memory": _proc_field("/proc/meminfo", "MemTotal"),
        "load_average": os.getloadavg(),  # other work on the machine skews the timings
        "python": sys.version.split()[0], "numpy": np.__version__,
        "ortools": ortools_version(), "platform": platform.platform(),
    }


def code_fingerprint() -> dict[str, dict[str, str]]:
    """sha256 (first 16 hex digits) and modification time of every measured source file."""
    out = {}
    for pattern in MEASURED:
        for path in sorted(REPO.glob(pattern)):
            stamp = datetime.fromtimestamp(path.stat().st_mtime).astimezone()
            out[str(path.relative_to(REPO))] = {
                "sha256": hashlib.sha256(path.read_bytes()).hexdigest()[:16],
                "modified": stamp.isoformat(timespec="seconds")}
    return out


_code_at_start: dict[str, dict[str, str]] = {}


def start() -> str:
    """A suite starts: its time, and the fingerprint of the code it is about to run (taken
    now, not when `qlacs` imports this module: every `qlacs` command would hash the planner
    then, and not at the end: the files may change while a long suite runs)."""
    _code_at_start.update(code_fingerprint())
    return _now()


def _proc_field(path: str, key: str) -> str | None:
    """The first `key: value` of a /proc file (Linux only; None elsewhere)."""
    try:
        for line in Path(path).read_text().splitlines():
            if line.split(":")[0].strip() == key:
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return None


def _now() -> str:
    return datetime.now().astimezone().isoformat(timespec="seconds")


def consoles() -> tuple[Console, Callable[[str], None]]:
    """The table goes to stdout; progress lines go to stderr so stdout stays the result."""
    progress = Console(stderr=True, highlight=False)
    return Console(highlight=False, width=100), lambda line: progress.print(line, markup=False)


def finish(suite: str, options: dict, started: str, rows: list[dict], out: Path | None,
           console: Console, extra: dict) -> None:
    """Write the JSON, say where, and exit 1 loudly if any plan failed its check."""
    failures = list(_failures(rows))
    path = out or Path("bench-results") / f"{suite}-{datetime.now():%Y%m%d-%H%M%S}.json"
    path.parent.mkdir(parents=True, exist_ok=True)
    doc = {"schema": "qlacs.bench/1", "suite": suite, "started": started, "finished": _now(),
           "machine": machine(), "code": dict(_code_at_start),
           "command": {"argv": sys.argv, "options": _plain(options)},
           **extra, "rows": rows, "failures": len(failures)}
    path.write_text(json.dumps(doc, indent=2, default=str) + "\n")
    console.print(f"results: {path}")
    for line in failures:
        console.print(f"[bold red]INVALID PLAN[/] {line}", soft_wrap=True)
    if failures:
        raise typer.Exit(1)


def _failures(rows: list[dict]) -> Iterator[str]:
    """One line per failed plan: which solver, on what, and everything wrong with it."""
    for row in rows:
        where = row.get("name") or f"{row['kind']} {row['rooms']} rooms"
        solved = [(s, row[s]) for s in ("ours", "ortools", "lkh", "pyvrp") if row.get(s)
                  ] or [("ours", row)]
        for solver, result in solved:
            if result["errors"]:
                yield (f"{solver} on {where}, {row['robots']} robots: "
                       f"{'; '.join(result['errors'])}")


def _plain(options: dict) -> dict:
    return {k: str(v) if isinstance(v, Path) else v for k, v in options.items()}
