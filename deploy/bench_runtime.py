"""Runtime benchmarks: whole missions (`mission`) and the bus (`bus`).

`mission` runs `qlacs run --time-scale 0` as a user would (every role its own process) and
splits the wall time into start-up (processes up and joined), planning and coordination (from
the plan to the last shutdown), beside the times the paper reports for 2EE (Tables 5-7).

`bus` measures robot broadcasts between two processes: latency (p50, p99) of `RobotState`
messages through our stack (msgpack envelope, reliable put, strict decoding, the one-inbox
pattern) beside raw Zenoh pub/sub of payloads of the same size in the same run (the floor),
and the throughput of each. The two processes are the `bus-peer` command of this module.
"""

from __future__ import annotations

import json
import os
import statistics
import subprocess
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from qlacs_kernel.errors import ConfigError

#: Table 5-7 of the paper: time in seconds of each of its ten runs on 2EE.
PAPER_TIMES = {
    2: [7.0004, 10.0006, 10.0006, 11.0007, 11.0006, 8.0005, 7.0004, 7.0004, 7.0004, 8.0004],
    3: [8.0005, 23.0013, 8.0005, 7.0004, 11.0006, 8.0004, 16.0009, 17.001, 17.001, 12.0006],
    4: [10.0006, 14.0008, 10.0006, 11.0006, 8.0005, 10.0005, 11.0006, 10.0006, 7.0004, 10.0006],
}


def mission_rows(mines: list[str], robots: list[int], runs: int, work: Path,
                 say, clock: str = "wall", secure: Path | None = None) -> list[dict[str, Any]]:
    """Run each (mine, robots) `runs` times with `qlacs run --time-scale 0` (on the simulated
    clock `--clock sim --time-scale 1`: the paper's times, simulated); one row each."""
    from deploy import launcher  # the launcher needs the whole package; import it late
    from qlacs_kernel.io.bus import StopFlag

    stop = StopFlag().install()  # Ctrl-C or SIGTERM: the mission's processes stop, then we do
    rows = []
    for mine in mines:
        for n in robots:
            times: list[dict[str, float]] = []
            for i in range(runs):
                settings = launcher.RunSettings(
                    mine=mine, robots=n, time_scale=1.0 if clock == "sim" else 0.0,
                    skip_unreachable=True, run_dir=work / f"{Path(mine).stem}-{n}-{i}",
                    timeout_s=600.0, clock=clock, secure=secure)
                out = launcher.run(settings, lambda line: None, stop)
                _interrupted(out, launcher)
                if out.report is None or not out.report.get("complete"):
                    raise ConfigError(f"bench mission on {mine} with {n} robots did not complete "
                                      f"(logs in {out.run_dir / 'logs'})")
                times.append(_split(out.report))
                say(f"  {Path(mine).stem} x{n} run {i + 1}: {times[-1]['wall_s']:.2f} s")
            rows.append(_mission_row(mine, n, times))
    return rows


def _split(report: dict[str, Any]) -> dict[str, float]:
    visits = sum(len(r.get("path") or []) for r in report["robots"])
    coordination = report["wall_time_s"]
    return {"wall_s": report["launcher"]["wall_time_s"], "startup_s": report["startup_s"],
            "planning_s": report["planning_time_s"], "coordination_s": coordination,
            "visits": visits,
            "ms_per_visit": 1000.0 * coordination / max(visits, 1)}


def _mission_row(mine: str, n: int, times: list[dict[str, float]]) -> dict[str, Any]:
    row: dict[str, Any] = {"mine": Path(mine).stem, "robots": n, "runs": len(times)}
    for key in ("wall_s", "startup_s", "planning_s", "coordination_s", "ms_per_visit"):
        values = [t[key] for t in times]
        row[key] = round(statistics.median(values), 4)
        row[key + "_max"] = round(max(values), 4)
    paper = PAPER_TIMES.get(n) if mine == "2ee" else None
    row["paper_mean_s"] = round(statistics.mean(paper), 2) if paper else None
    row["paper_range_s"] = [min(paper), max(paper)] if paper else None
    return row


def fleet_rows(mine: str, robots: list[int], topology: str, work: Path,
               say) -> list[dict[str, Any]]:
    """One mission per fleet size on `mine` at `--time-scale 0`: does it complete, with no
    duplicates, and what does each robot process cost (RSS, bytes of learning state)?"""
    from deploy import launcher
    from qlacs_kernel.io.bus import StopFlag

    stop = StopFlag().install()  # Ctrl-C or SIGTERM: the mission's processes stop, then we do
    rows = []
    for n in robots:
        settings = launcher.RunSettings(mine=mine, robots=n, time_scale=0.0, topology=topology,
                                        run_dir=work / f"fleet-{n}", timeout_s=1800.0,
                                        join_timeout_s=300.0)
        out = launcher.run(settings, lambda line: None, stop)
        _interrupted(out, launcher)
        r = out.report
        if r is None:
            raise ConfigError(f"bench fleet with {n} robots wrote no report: {out.problem} "
                              f"(logs in {out.run_dir / 'logs'})")
        rss = [x["rss_bytes"] for x in r["robots"] if x.get("rss_bytes")]
        learning = [x["learning_bytes"] for x in r["robots"] if x.get("learning_bytes")]
        rows.append({
            "robots": n, "topology": topology, "rooms": len(r["rooms"]),
            "complete": r["complete"], "missed": len(r["missed"]),
            "duplicates": len(r["duplicates"]), "wall_s": out.wall_time_s,
            "startup_s": r["startup_s"], "planning_s": r["planning_time_s"],
            "coordination_s": r["wall_time_s"],
            "rss_mb_median": round(statistics.median(rss) / 1e6, 1) if rss else None,
            "rss_mb_max": round(max(rss) / 1e6, 1) if rss else None,
            "learning_kb_median": round(statistics.median(learning) / 1e3, 1) if learning else None,
            "learning_kb_max": round(max(learning) / 1e3, 1) if learning else None,
            "makespan": r["makespan"], "lower_bound": r["lower_bound"],
        })
        say(f"  fleet x{n} ({topology}): complete {r['complete']}, duplicates "
            f"{len(r['duplicates'])}, {out.wall_time_s:.1f} s")
    return rows


def _interrupted(out: Any, launcher: Any) -> None:
    if out.code == launcher.EXIT_INTERRUPTED:
        raise ConfigError(f"interrupted: every process of mission {out.mission} stopped "
                          f"(logs in {out.run_dir / 'logs'})")


# -- the bus ---------------------------------------------------------------------------------

@dataclass(frozen=True)
class BusResult:
    stack: str  # "zenoh" (raw) or "qlacs"
    messages: int
    received: int
    payload_bytes: int
    p50_ms: float
    p99_ms: float
    throughput_msg_s: float


def bus_rows(messages: int, rate_hz: float, rooms: int) -> list[BusResult]:
    """Raw Zenoh and our stack, each: a paced run for latency, a flat-out run for throughput."""
    out = []
    for stack in ("zenoh", "qlacs"):
        paced = _bus_pair(stack, messages, rate_hz, rooms)
        flat = _bus_pair(stack, messages, 0.0, rooms)
        out.append(BusResult(stack, messages, paced["received"], paced["payload_bytes"],
                             paced["p50_ms"], paced["p99_ms"], flat["throughput_msg_s"]))
    return out


def _bus_pair(stack: str, messages: int, rate_hz: float, rooms: int) -> dict[str, Any]:
    from deploy.launcher import free_port

    port = free_port()
    endpoint = f"tcp/127.0.0.1:{port}"
    cmd = [sys.executable, "-m", "deploy.bench_runtime"]
    recv = subprocess.Popen([*cmd, "receive", stack, endpoint, str(messages)],
                            stdout=subprocess.PIPE, stdin=subprocess.DEVNULL, text=True)
    send = None
    try:
        line = recv.stdout.readline()  # "ready"
        if line.strip() != "ready":
            raise ConfigError(f"bench bus receiver did not start: {line.strip()!r}")
        send = subprocess.Popen([*cmd, "send", stack, endpoint, str(messages), str(rate_hz),
                                 str(rooms)], stdin=subprocess.DEVNULL)
        result = json.loads(recv.stdout.readline() or "{}")
        send.wait(timeout=60)
    finally:
        for proc in (send, recv):
            if proc is not None and proc.poll() is None:
                proc.kill()
            if proc is not None:
                proc.wait()
        recv.stdout.close()
    if not result:
        raise ConfigError("bench bus receiver gave no result")
    return result


def _session(endpoint: str, listen: bool):
    from qlacs_kernel.io.bus import BusSettings, open_session

    settings = (BusSettings(listen=(endpoint,)) if listen else
                BusSettings(connect=(endpoint,), listen=("tcp/127.0.0.1:0",)))
    return open_session(settings)


KEY = "qlacs/bench-bus/robot/R1/state"


def _state(rooms: int, seq: int):
    from qlacs_kernel import protocol as p

    names = [f"x{i}" for i in range(rooms)]
    q = {r: {"inspect": 50.0} for r in names[: rooms // 2]}
    return p.RobotState(robot="R1", pid=os.getpid(), entrance="x0", status="moving", epoch=1,
                        room=names[seq % rooms], step=seq, cost=float(seq),
                        inspected=names[: rooms // 2], ignored=[], q=q, host="bench")


def _receive(stack: str, endpoint: str, messages: int) -> None:
    """Count deliveries and their latency (send time is in the payload or the envelope)."""
    import struct

    from qlacs_kernel import protocol as p
    from qlacs_kernel.io.bus import Inbox, close_session

    session = _session(endpoint, listen=True)
    lat: list[float] = []
    size = 0
    first = last = 0.0
    inbox = Inbox(session)
    inbox.subscribe(KEY, "bench")
    print("ready", flush=True)
    deadline = time.monotonic() + 60.0
    try:
        while len(lat) < messages and time.monotonic() < deadline:
            d = inbox.get(timeout=2.0 if lat else 30.0)
            if d is None:
                break
            now = time.time()
            if stack == "qlacs":
                sent = p.decode(d.payload, expect=p.RobotState, sender="R1").ts
            else:
                sent = struct.unpack_from("<d", d.payload)[0]
            size = len(d.payload)
            first = first or now
            last = now
            lat.append((now - sent) * 1000.0)
    finally:
        inbox.close()
        close_session(session)
    lat.sort()
    span = max(last - first, 1e-9)
    print(json.dumps({
        "received": len(lat), "payload_bytes": size,
        "p50_ms": round(lat[len(lat) // 2], 3) if lat else None,
        "p99_ms": round(lat[min(len(lat) - 1, int(len(lat) * 0.99))], 3) if lat else None,
        "throughput_msg_s": round((len(lat) - 1) / span, 1) if len(lat) > 1 else None,
    }), flush=True)


def _send(stack: str, endpoint: str, messages: int, rate_hz: float, rooms: int) -> None:
    import struct

    from qlacs_kernel import protocol as p
    from qlacs_kernel.io.bus import close_session
    from qlacs_kernel.io.lanes import reliable_put

    session = _session(endpoint, listen=False)
    enc = p.Encoder("R1")
    template = enc.encode(_state(rooms, 0))
    time.sleep(1.0)  # let the link come up: the first puts of a new peer can be lost
    gap = 1.0 / rate_hz if rate_hz > 0 else 0.0
    try:
        start = time.monotonic()
        for i in range(messages):
            if stack == "qlacs":
                payload = enc.encode(_state(rooms, i))
            else:
                payload = struct.pack("<d", time.time()) + template[8:]
            reliable_put(session, KEY, payload)
            if gap:
                time.sleep(max(0.0, start + (i + 1) * gap - time.monotonic()))
        time.sleep(0.5)
    finally:
        close_session(session)


def main(argv: list[str]) -> None:
    """`python -m deploy.bench_runtime receive|send ...`: the two ends of the bus benchmark."""
    role, stack, endpoint, messages = argv[0], argv[1], argv[2], int(argv[3])
    if role == "receive":
        _receive(stack, endpoint, messages)
    else:
        _send(stack, endpoint, messages, float(argv[4]), int(argv[5]))


if __name__ == "__main__":
    main(sys.argv[1:])
