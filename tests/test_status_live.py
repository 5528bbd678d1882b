"""`qlacs status` live: what it draws fits 80 columns, it survives garbage on the bus, and, in a
real pseudo-terminal against a real mission, it follows the mission to its end (exit 0, the
final state on screen) and leaves cleanly on Ctrl-C."""

from __future__ import annotations

import fcntl
import io
import os
import pty
import re
import signal
import struct
import subprocess
import termios
import threading
import time
from contextlib import contextmanager
from pathlib import Path

import pytest
from conftest import processes_mentioning, stop_group, wait_for
from rich.cells import cell_len
from rich.console import Console

from deploy import monitor, status
from deploy.render_live import live_view
from qlacs_kernel import protocol as p
from qlacs_kernel.io.bus import Delivery
from qlacs_kernel.keys import Keys

ROOMS_2EE = ["F", "G", "E", "D", "A", "B", "C"]

# ---------------------------------------------------------------------------------------------
# In-process: the view and the watch


class _Clock:
    def __init__(self) -> None:
        self.t = 1000.0

    def __call__(self) -> float:
        return self.t


def _snapshot(robots: int, rooms: list[str], inspected: int) -> dict:
    ids = [f"R{i + 1}" for i in range(robots)]
    done = {room: ids[i % robots] for i, room in enumerate(rooms[:inspected])}
    return {
        "mission": "m-20261214-222427-3e2919", "phase": "running",
        "mine": "paper 2EE (Table 4)", "planner": "minmax", "expected_robots": robots,
        "complete": False,
        "robots": [{"id": rid, "pid": 40000 + i, "host": "surface-01", "status": "active",
                    "room": rooms[i % len(rooms)], "step": 12, "route_length": 135,
                    "inspected": [r for r, who in done.items() if who == rid],
                    "ignored": [], "cost": 1234.75, "entrance": "F", "activity": "deciding",
                    "q_entries": 1234, "q_max": 150.0} for i, rid in enumerate(ids)],
        "rooms": {room: {"inspected_by": [done[room]] if room in done else [],
                         "verdict": ("unsafe" if i % 7 == 3 else "safe") if room in done
                         else None} for i, room in enumerate(rooms)},
        "missed": [], "makespan": None, "lower_bound": 7.0,
        "claimed_rooms": {rooms[inspected]: ids[0]} if inspected < len(rooms) else {},
        "plan_epoch": 3, "planned_makespan": 1234.5, "elapsed_s": 3725.0,
    }


def _enc(sender: str, msg: p.Message) -> bytes:
    return p.Encoder(sender).encode(msg)


def _busy_watch(robots: int, rooms: list[str], inspected: int) -> monitor.Watch:
    """A watch that has heard a bit of everything, with long texts."""
    keys = Keys("m-20261214-222427-3e2919")
    w = monitor.Watch(keys, now=_Clock())
    w.on_snapshot(_snapshot(robots, rooms, inspected))
    for i in range(robots):
        w.on_delivery(Delivery("alive", keys.alive("robot", f"R{i + 1}"), b"", True))
    w.on_delivery(Delivery("alive", keys.alive("robot", "R2"), b"", False))
    w.now.t += 1.0  # past the grace: no shutdown of R2 came, it is LOST
    w.tick()
    w.on_delivery(Delivery("event", keys.robot_event("R1"), _enc("R1", p.RoomInspected(
        robot="R1", room=rooms[-1], epoch=1, step=3, cost=12.5, verdict="unsafe",
        reasons=["CH4 2.31 % at or above 1.5 % (unsafe)"] * 3, readings={"ch4": 2.31},
        q=50.0)), True))
    w.on_delivery(Delivery("event", keys.robot_event("R3"), _enc("R3", p.RoomIgnored(
        robot="R3", room=rooms[0], epoch=1, step=4, cost=13.0, q=100.0)), True))
    w.on_delivery(Delivery("plan", keys.plan, _enc("R3", p.Plan(
        epoch=4, planner="minmax", seed=1, mine="x", outside="H", rooms=rooms,
        routes={f"R{i + 1}": [[rooms[0], 0]] for i in range(robots) if i != 1},
        makespan=1234.5, lower_bound=7, planning_time_s=0.0213, dead=["R2"], by="R3")), True))
    w.on_delivery(Delivery("fault", keys.fault_notice, _enc("qlacs", p.FaultNotice(
        action="kill", target="R2", at=999.0, pid=40001)), True))
    w.on_delivery(Delivery("control", keys.control, _enc("coordinator", p.Abort(
        reason="mission not finished within 3600 s: " + "very long reason " * 8)), True))
    return w


def _lines(renderable, width: int = 80, height: int = 40, terminal: bool = False) -> list[str]:
    console = Console(width=width, height=height, file=io.StringIO(), record=True,
                      force_terminal=terminal, color_system=None)
    console.print(renderable)
    return console.export_text().splitlines()


@pytest.mark.parametrize("robots,rooms,inspected", [
    (4, ROOMS_2EE, 3),
    (16, ROOMS_2EE, 5),
    (16, [f"g{i:04d}" for i in range(400)], 150),
    (4, [f"drift-{i}-crosscut" for i in range(25)], 25),
])
def test_every_line_of_the_live_view_fits_80_columns(robots, rooms, inspected):
    frame = _busy_watch(robots, rooms, inspected).frame()
    for full in (True, False):
        lines = _lines(live_view(frame, rooms_full=full))
        too_wide = [line for line in lines if cell_len(line) > 80]
        assert not too_wide, "\n".join(too_wide)
    text = "\n".join(_lines(live_view(frame)))
    for i in range(robots):
        assert f"R{i + 1} " in text
    assert "LOST" in text and "1:02:05" in text  # R2's token vanished; the elapsed clock


def test_a_frame_fits_the_terminal_height_with_16_robots():
    frame = _busy_watch(16, ROOMS_2EE, 5).frame()
    console = Console(width=80, height=40, file=io.StringIO(), force_terminal=True)
    view = status.fit(console, frame)
    assert len(console.render_lines(view, console.options, pad=False)) <= 39
    text = "\n".join(_lines(view))
    assert "R16 " in text and "Last events" in text


def test_the_watch_overlays_the_bus_on_the_snapshot():
    w = _busy_watch(4, ROOMS_2EE, 3)
    frame = w.frame()
    rows = {r["id"]: r for r in frame["robots"]}
    assert rows["R1"]["alive"] == "yes" and rows["R2"]["alive"] == "dead"  # left out of epoch 4
    assert rows["R1"]["q_last"] == 50.0 and rows["R3"]["q_last"] == 100.0
    assert rows["R1"]["q_entries"] == 1234
    rooms = {room: (state, by, verdict) for room, state, by, verdict in frame["rooms"]}
    assert rooms["C"] == ("inspected", "R1", "unsafe")  # heard before the snapshot has it
    assert rooms["D"] == ("claimed", "R1", None)
    assert rooms["A"] == ("not inspected", "", None)
    assert frame["epoch"] == 4
    texts = [str(t) for _, t in frame["events"]]
    assert any("re-planned by R3" in t for t in texts)
    assert any(t.startswith("R2 LOST") for t in texts)
    assert any(t.startswith("fault: kill R2") for t in texts)
    assert any(t.startswith("ABORT") for t in texts)


def test_the_watch_ignores_what_does_not_decode():
    keys = Keys("m1")
    w = monitor.Watch(keys, now=_Clock())
    w.on_snapshot(_snapshot(2, ROOMS_2EE, 0))
    before = w.frame()
    good_other = _enc("R2", p.RoomIgnored(robot="R2", room="F", epoch=1, step=1, cost=0, q=1))
    for channel, key in (("event", keys.robot_event("R1")), ("plan", keys.plan),
                         ("control", keys.control), ("fault", keys.fault("R1")),
                         ("report", keys.report), ("event", keys.prefix + "/robot/x")):
        for payload in (b"", b"\xc1garbage", b"\x93\x01\x02\x03", good_other):
            w.on_delivery(Delivery(channel, key, payload, True))
    w.on_delivery(Delivery("alive", keys.prefix + "/alive/robot", b"", True))  # too short
    assert w.frame()["events"] == before["events"] and w.final is None
    assert w.frame()["rooms"] == before["rooms"]


def test_a_robot_that_shuts_down_is_not_lost():
    keys = Keys("m1")
    w = monitor.Watch(keys, now=_Clock())
    w.on_snapshot(_snapshot(2, ROOMS_2EE, 0))
    w.on_delivery(Delivery("alive", keys.alive("robot", "R1"), b"", True))
    w.on_delivery(Delivery("event", keys.robot_event("R1"), _enc("R1", p.RobotShutdown(
        robot="R1", pid=1, entrance="F", exit="F", path=["F", "H"], inspected=["F"],
        ignored=[], cost=3, q_values={}, rss_bytes=1, learning_bytes=1)), True))
    w.on_delivery(Delivery("alive", keys.alive("robot", "R1"), b"", False))
    rows = {r["id"]: r for r in w.frame()["robots"]}
    assert rows["R1"]["doing"] == "shut down" and rows["R1"]["alive"] == "-"
    assert not any("LOST" in str(t) for _, t in w.frame()["events"])


def test_a_robot_whose_token_vanished_before_its_shutdown_is_not_lost():
    """The token's withdrawal handled before the shutdown (another subscription): within the
    grace of `deploy.lost`, status says nothing, then that it shut down; LOST only once the
    grace is over with no shutdown (before, status said LOST at once)."""
    keys = Keys("m1")
    w = monitor.Watch(keys, now=_Clock())
    w.on_snapshot(_snapshot(2, ROOMS_2EE, 0))
    for rid in ("R1", "R2"):
        w.on_delivery(Delivery("alive", keys.alive("robot", rid), b"", True))
        w.on_delivery(Delivery("alive", keys.alive("robot", rid), b"", False))
    w.tick()
    rows = {r["id"]: r for r in w.frame()["robots"]}
    assert rows["R1"]["alive"] == "?" and rows["R2"]["alive"] == "?"
    w.now.t += 0.2
    w.on_delivery(Delivery("event", keys.robot_event("R1"), _enc("R1", p.RobotShutdown(
        robot="R1", pid=1, entrance="F", exit="F", path=["F", "H"], inspected=["F"],
        ignored=[], cost=3, q_values={}, rss_bytes=1, learning_bytes=1)), True))
    w.now.t += 1.0
    w.tick()
    rows = {r["id"]: r for r in w.frame()["robots"]}
    assert rows["R1"]["doing"] == "shut down" and rows["R2"]["alive"] == "LOST"
    lost = [str(t) for _, t in w.frame()["events"] if "LOST" in str(t)]
    assert lost == ["R2 LOST (its liveliness token vanished)"]


def test_a_row_is_never_older_than_the_last_message_heard_from_its_robot():
    """The snapshot lags the bus: a robot heard deciding a later visit shows that visit (its
    room, step and cost) until a snapshot is as far; after a re-plan the header shows the new
    makespan, without epoch 1's bound beside it ("makespan 5 (bound 7)" after a death)."""
    keys = Keys("m1")
    w = monitor.Watch(keys, now=_Clock())
    snap = _snapshot(2, ROOMS_2EE, 0)
    snap["plan_epoch"], snap["planned_makespan"], snap["lower_bound"] = 1, 7.0, 7.0
    for r in snap["robots"]:
        r.update(step=1, room="F", cost=0.0)
    w.on_snapshot(snap)
    w.on_delivery(Delivery("event", keys.robot_event("R1"), _enc("R1", p.RoomInspected(
        robot="R1", room="G", epoch=1, step=2, cost=1.0, verdict="safe", reasons=[],
        readings={}, q=50.0)), True))
    rows = {r["id"]: r for r in w.frame()["robots"]}
    assert (rows["R1"]["room"], rows["R1"]["step"], rows["R1"]["cost"]) == ("G", 2, 1.0)
    assert (rows["R2"]["room"], rows["R2"]["step"]) == ("F", 1)
    later = dict(snap, robots=[dict(r) for r in snap["robots"]])
    later["robots"][0].update(step=4, room="E", cost=2.0)
    w.on_snapshot(later)
    rows = {r["id"]: r for r in w.frame()["robots"]}
    assert (rows["R1"]["room"], rows["R1"]["step"]) == ("E", 4)
    assert "makespan 7 (bound 7)" in "\n".join(_lines(live_view(w.frame())))
    w.on_delivery(Delivery("plan", keys.plan, _enc("coordinator", p.Plan(
        epoch=2, planner="minmax", seed=1, mine="x", outside="H", rooms=ROOMS_2EE,
        routes={"R1": [["F", 0], ["H", 5]]}, makespan=5, lower_bound=7,
        planning_time_s=0.01, dead=["R2"], by="R1")), True))
    text = "\n".join(_lines(live_view(w.frame())))
    assert "plan epoch 2, makespan 5" in text and "bound" not in text


def test_a_recalled_robot_is_dead_recalled_as_in_the_report():
    """Declared dead, back, handed over and left: `dead` / `recalled`, as the report says
    (status showed it "shut down" once it left)."""
    keys = Keys("m1")
    w = monitor.Watch(keys, now=_Clock())
    snap = _snapshot(2, ROOMS_2EE, 0)
    snap["robots"][1]["status"] = "dead"
    w.on_snapshot(snap)
    w.on_delivery(Delivery("alive", keys.alive("robot", "R2"), b"", True))
    w.on_delivery(Delivery("event", keys.robot_event("R2"), _enc("R2", p.RobotShutdown(
        robot="R2", pid=1, entrance="C", exit=None, path=["C"], inspected=["C"], ignored=[],
        cost=0, q_values={}, rss_bytes=1, learning_bytes=1, status="recalled")), True))
    rows = {r["id"]: r for r in w.frame()["robots"]}
    assert (rows["R2"]["alive"], rows["R2"]["doing"]) == ("back", "recalled")
    w.on_delivery(Delivery("alive", keys.alive("robot", "R2"), b"", False))
    w.now.t += 1.0
    w.tick()
    rows = {r["id"]: r for r in w.frame()["robots"]}
    assert (rows["R2"]["alive"], rows["R2"]["doing"]) == ("dead", "recalled")
    assert not any("LOST" in str(t) for _, t in w.frame()["events"])


# ---------------------------------------------------------------------------------------------
# Real processes, in a pseudo-terminal

_CSI = re.compile(r"\x1b\[[0-?]*[ -/]*[@-~]")
_OTHER = re.compile(r"\x1b\][^\x07\x1b]*(?:\x07|\x1b\\)|\x1b[@-Z\\-_]")


def plain(raw: str) -> str:
    """The text without escapes; a cursor movement or line erase becomes a line break, so that
    the frames Live draws over each other come out as lines of their own."""
    text = _CSI.sub(lambda m: "\n" if m.group()[-1] in "ABHJK" else "", raw)
    return _OTHER.sub("", text).replace("\r", "")


class Terminal:
    """A command in a pseudo-terminal of 80x40; a thread reads its output until EOF."""

    def __init__(self, argv: list[str], cwd: Path, cols: int = 80, rows: int = 40) -> None:
        master, slave = pty.openpty()
        fcntl.ioctl(slave, termios.TIOCSWINSZ, struct.pack("HHHH", rows, cols, 0, 0))
        env = {k: v for k, v in os.environ.items()
               if k not in ("NO_COLOR", "FORCE_COLOR", "TTY_INTERACTIVE", "TTY_COMPATIBLE")}
        env.update(TERM="xterm-256color", COLUMNS=str(cols), LINES=str(rows))
        self.master = master
        self._buf = bytearray()
        self._lock = threading.Lock()
        try:
            self.proc = subprocess.Popen(argv, stdin=slave, stdout=slave, stderr=slave, env=env,
                                         cwd=cwd, start_new_session=True)
        except BaseException:
            os.close(master)
            raise
        finally:
            os.close(slave)
        self._reader = threading.Thread(target=self._read, daemon=True)
        self._reader.start()

    def _read(self) -> None:
        while True:
            try:
                chunk = os.read(self.master, 65536)
            except OSError:  # EIO: every writer has closed the other side
                return
            if not chunk:
                return
            with self._lock:
                self._buf.extend(chunk)

    def raw(self) -> str:
        with self._lock:
            return self._buf.decode(errors="replace")

    def text(self) -> str:
        return plain(self.raw())

    def wait(self, timeout: float) -> int:
        """The exit code, once the output is read to its end."""
        code = self.proc.wait(timeout=timeout)
        self._reader.join(10)
        return code

    def close(self) -> None:
        stop_group(self.proc, grace_s=0)
        self._reader.join(10)
        os.close(self.master)


@contextmanager
def _status_in_terminal(qlacs, endpoint: str, mission: str):
    term = Terminal(qlacs.cmd("status", "--connect", endpoint, "--mission", mission), qlacs.tmp)
    try:
        yield term
    finally:
        term.close()


def _coordinator_started(mission: str) -> bool:
    for pid in processes_mentioning(mission):
        try:
            cmd = Path(f"/proc/{pid}/cmdline").read_bytes()
        except OSError:
            continue
        if b"coordinator" in cmd:
            return True
    return False


def _check_screen(term: Terminal) -> str:
    """What a terminal showed: no traceback, the cursor shown again, every line within 80."""
    raw, text = term.raw(), term.text()
    assert "Traceback" not in text, text[-3000:]
    assert raw.rfind("\x1b[?25h") > raw.rfind("\x1b[?25l"), "the cursor was left hidden"
    too_wide = [line for line in text.splitlines() if cell_len(line) > 80]
    assert not too_wide, "\n".join(too_wide)
    return text


@pytest.mark.processes
def test_live_status_follows_a_mission_to_its_end(qlacs):
    run, mission, endpoint, _ = qlacs.spawn_run("--robots", "3", "--time-scale", "1",
                                                "--quiet")
    try:
        wait_for(lambda: _coordinator_started(mission), 30, "the coordinator's process")
        with _status_in_terminal(qlacs, endpoint, mission) as term:
            code = term.wait(timeout=120)
            text = _check_screen(term)
        assert code == 0, text[-3000:]
        for rid in ("R1", "R2", "R3"):
            assert re.search(rf"^{rid} ", text, re.M), rid  # a row of the robots table
        assert "Last events" in text and " inspected " in text
        last = text.strip().splitlines()[-1]
        assert last == (f"mission {mission} finished: entry CLEAR; complete, 7/7 rooms "
                        "inspected"), last
        final = text[text.rfind("FINISHED"):]  # the final frame
        assert "7/7 rooms inspected" in final and "not inspected" not in final
        assert run.wait(timeout=60) == 0
    finally:
        stop_group(run)


@pytest.mark.processes
def test_live_status_started_before_the_plan(qlacs, tmp_path):
    """Status is up before any robot: it shows the mission joining, then the plan, the robots
    and the end."""
    mission, endpoint = qlacs.mission_id(), qlacs.endpoint()
    common = ["--connect", endpoint, "--mission", mission]
    procs: list[subprocess.Popen] = []
    try:
        procs.append(qlacs.spawn("router", "--listen", endpoint, log=tmp_path / "router.log"))
        wait_for(lambda: "ready" in (tmp_path / "router.log").read_text(), 20, "the router")
        procs.append(qlacs.spawn("coordinator", *common, "--robots", "2", "--report",
                                 str(tmp_path / "report.json"),
                                 log=tmp_path / "coordinator.log"))
        procs.append(qlacs.spawn("sensors", *common, log=tmp_path / "sensors.log"))
        with _status_in_terminal(qlacs, endpoint, mission) as term:
            wait_for(lambda: "JOINING" in term.text(), 30, "status to show the mission joining")
            for rid in ("R1", "R2"):
                procs.append(qlacs.spawn("agent", "--id", rid, "--time-scale", "0.3", *common,
                                         log=tmp_path / f"{rid}.log"))
            code = term.wait(timeout=120)
            text = _check_screen(term)
        assert code == 0, text[-3000:]
        assert "plan epoch 1 (minmax)" in text  # heard on the bus, not read in a snapshot
        assert re.search(r"^R1 ", text, re.M) and re.search(r"^R2 ", text, re.M)
        assert text.strip().splitlines()[-1] == (
            f"mission {mission} finished: entry CLEAR; complete, 7/7 rooms inspected")
    finally:
        for proc in reversed(procs):
            stop_group(proc)


@pytest.mark.processes
def test_ctrl_c_leaves_the_live_status_cleanly(qlacs):
    # --time-scale 4: the mission lasts about 30 s, far beyond the wait below
    run, mission, endpoint, log = qlacs.spawn_run("--robots", "3", "--time-scale", "4")
    try:
        wait_for(lambda: " inspected " in log.read_text(), 30, "a first inspection")
        with _status_in_terminal(qlacs, endpoint, mission) as term:  # started late
            wait_for(lambda: re.search(r"^R3 ", term.text(), re.M), 30, "the robots table")
            assert "RUNNING" in term.text()
            t0 = time.monotonic()
            term.proc.send_signal(signal.SIGINT)
            code = term.wait(timeout=15)
            took = time.monotonic() - t0
            text = _check_screen(term)
        assert code == 0, text[-3000:]
        assert took < 5, took
        assert text.strip().splitlines()[-1].startswith(f"stopped watching mission {mission}")
        assert run.poll() is None  # watching stopped, the mission goes on
    finally:
        stop_group(run)
