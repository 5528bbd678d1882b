"""Fault injection in `qlacs run`: fires the resolved fault specs at their time or inspection.

Process faults (kill, pause) act by signal on the launcher's children and announce themselves
with a FaultNotice, so the report can measure how long detection took; drop, delay and sensor
faults are Fault messages the target applies to itself. Nothing stays stopped: `close()` resumes
whatever is still paused.
"""

from __future__ import annotations

import os
import random
import signal
import socket
import threading
import time
from collections.abc import Callable, Iterable
from dataclasses import dataclass, replace
from pathlib import Path

from deploy.status import fetch_snapshot
from qlacs_kernel import protocol as p
from qlacs_kernel.auth import Auth
from qlacs_kernel.entry import EXIT_INTERRUPTED
from qlacs_kernel.errors import ConfigError
from qlacs_kernel.fault_specs import ANY_ROBOT, FaultSpec, parse_fault, resolve, sensor_text
from qlacs_kernel.io.bus import StopFlag
from qlacs_kernel.io.lanes import reliable_put
from qlacs_kernel.keys import Keys

SENDER = "injector"


def sensor_args(specs: Iterable[FaultSpec]) -> list[str]:
    """The sensors' command-line arguments for the sensor faults active from the start."""
    return [arg for s in specs if s.at_start for arg in ("--fault", sensor_text(s))]


def check_sim_faults(specs: Iterable[FaultSpec]) -> None:
    """On the simulated clock a fault must act at a point of the mission, not in real time:
    kill and pause (at a simulated time or after an inspection) and sensor faults active from
    the start do; drop, delay and sensor faults switched on later act on real time."""
    for spec in specs:
        if spec.action in ("drop", "delay") or (spec.action == "sensor" and not spec.at_start):
            raise ConfigError(f"fault {spec.label!r}: needs --clock wall ({spec.action} faults "
                              "act on real time; on the simulated clock use kill, pause, or a "
                              "sensor fault active from the start)")


@dataclass
class _Paused:
    target: str
    pid: int
    until: float


class FaultInjector:
    """Fires faults as the launcher's loop reports the clock (`tick`) and inspections.

    `pid_of(target)` gives the current pid of a robot id, "coordinator" or "sensors" (None if
    not running); `publish(key, payload)` puts on the bus. `clock` is the clock of the `now`
    values (monotonic): a pause fired by an inspection ends `for` seconds after `clock()`.
    """

    def __init__(self, specs: Iterable[FaultSpec], *, pid_of: Callable[[str], int | None],
                 publish: Callable[[str, bytes], None], keys: Keys,
                 emit: Callable[[str], None],
                 clock: Callable[[], float] = time.monotonic, auth: Auth | None = None) -> None:
        self._pending = [s for s in specs if not s.at_start]
        self._pid_of = pid_of
        self._publish = publish
        self._keys = keys
        self._emit = emit
        self._clock = clock
        self._enc = (auth or Auth(keys.mission)).encoder(SENDER)
        self._t0: float | None = None
        self._inspections: dict[str, int] = {}
        self._paused: list[_Paused] = []
        self.fired: list[dict] = []
        self._lock = threading.Lock()  # the simulated clock fires from its own thread

    def start(self, now: float) -> None:
        """The plan was published: `at` counts from here (the first call only)."""
        if self._t0 is None:
            self._t0 = now

    def inspected(self, robot: str) -> None:
        """A robot reported an inspection: fire what waits for its N-th, right away (the robot
        is about to move on)."""
        n = self._inspections[robot] = self._inspections.get(robot, 0) + 1
        with self._lock:
            self._fire([s for s in self._pending if s.target == robot and s.after == n],
                       self._clock())

    def tick(self, now: float | None) -> None:
        """Fire the faults that are due at `now` and resume the pauses that are over. On the
        simulated clock `now` is None: `fire_sim` fires, and a pause lasts `for` seconds of
        `clock` (a frozen process is frozen in real time)."""
        with self._lock:
            wall = self._clock() if now is None else now
            for paused in [x for x in self._paused if x.until <= wall]:
                self._resume(paused)
            if self._t0 is not None and now is not None:
                due = [s for s in self._pending
                       if s.after is None and now >= self._t0 + (s.at or 0)]
                self._fire(sorted(due, key=lambda s: s.at or 0), now)

    def next_at(self) -> float | None:
        """Simulated clock: the time of the next timed fault, if any."""
        with self._lock:
            times = [s.at or 0.0 for s in self._pending if s.after is None]
        return min(times) if times else None

    def fire_sim(self, now: float, inspections: dict[str, int]) -> list[str] | None:
        """Simulated clock, which stands still meanwhile: fire the faults due at `now` and
        those waiting for an inspection count a robot has reached. Returns the robots killed
        (the clock waits until their deaths are seen), or None if nothing fired."""
        with self._lock:
            due = [s for s in self._pending if (s.after is None and (s.at or 0.0) <= now) or (
                s.after is not None and inspections.get(s.target, 0) >= s.after)]
            if not due:
                return None
            self._fire(sorted(due, key=lambda s: (s.at or 0.0, s.label)), self._clock())
            return [s.target for s in due if s.action == "kill" and s.on_robot]

    def close(self) -> None:
        """Resume every paused process: a stopped child would ignore SIGTERM at shutdown."""
        with self._lock:
            for paused in list(self._paused):
                self._resume(paused)

    # -- firing -------------------------------------------------------------------------------

    def _fire(self, due: list[FaultSpec], wall: float) -> None:
        """`wall`: the time now on `clock` (a pause ends `for` seconds later)."""
        for spec in due:
            self._pending.remove(spec)
            if spec.action in ("kill", "pause"):
                self._signal(spec, wall)
            else:
                self._send(spec)

    def _signal(self, spec: FaultSpec, wall: float) -> None:
        pid = self._pid_of(spec.target)
        sig = signal.SIGKILL if spec.action == "kill" else signal.SIGSTOP
        at = time.time()  # before the signal: a survivor may notice the death at once
        if pid is None or not _deliver(pid, sig):
            self._emit(f"fault: {spec.action} {spec.target} {spec.when()} skipped: "
                       "it is not running")
            return
        if spec.action == "pause":
            self._paused.append(_Paused(spec.target, pid, wall + spec.duration))
            detail = f"paused {spec.target} (pid {pid}) {spec.when()} for {spec.duration:g} s"
        else:
            detail = f"killed {spec.target} (pid {pid}) {spec.when()}"
        self._notice(spec.action, spec.target, pid, detail, at)

    def _resume(self, paused: _Paused) -> None:
        self._paused.remove(paused)
        if _deliver(paused.pid, signal.SIGCONT):
            self._notice("resume", paused.target, paused.pid,
                         f"resumed {paused.target} (pid {paused.pid})")

    def _notice(self, action: str, target: str, pid: int, detail: str,
                at: float | None = None) -> None:
        at = time.time() if at is None else at
        self._publish(self._keys.fault_notice, self._enc.encode(
            p.FaultNotice(action=action, target=target, at=at, pid=pid),
            key=self._keys.fault_notice))
        self._record(action, target, pid, detail, at)

    def _send(self, spec: FaultSpec) -> None:
        self._publish(self._keys.fault(spec.target), self._enc.encode(
            p.Fault(action=spec.action, target=spec.target, params=spec.params),
            key=self._keys.fault(spec.target)))
        self._record(spec.action, spec.target, None, f"sent {describe(spec)} to "
                     f"{spec.target} {spec.when()}", time.time())

    def _record(self, action: str, target: str, pid: int | None, detail: str,
                at: float) -> None:
        self.fired.append({"action": action, "target": target, "at": at, "pid": pid,
                           "detail": detail})
        self._emit(f"fault: {detail}")


def describe(spec: FaultSpec) -> str:
    """A bus fault in words: "drop for=2 s", "delay by=0.3 s, for=5 s", "sensor fault ..."."""
    if spec.action == "sensor":
        return f"sensor fault {sensor_text(spec)}"
    return f"{spec.action} " + ", ".join(f"{k}={v:g} s" for k, v in spec.params.items())


def _deliver(pid: int, sig: int) -> bool:
    """Send `sig`; False if the process is gone already."""
    try:
        os.kill(pid, sig)
    except ProcessLookupError:
        return False
    return True


# ---------------------------------------------------------------------------------------------
# `qlacs fault`: one fault against a running mission

LIVE_SENDER = "qlacs-fault"


def inject_live(text: str, session, keys: Keys, where: str, say: Callable[[str], None],
                stop: StopFlag, auth: Auth | None = None) -> int:
    """Inject one fault into the mission the coordinator at `where` runs; returns the exit code
    (130 if interrupted). A pause always ends with SIGCONT, Ctrl-C included."""
    spec = _live_spec(text, _snapshot(session, keys, where, auth))
    if spec.at:
        say(f"waiting {spec.at:g} s (Ctrl-C cancels)")
        if stop.wait(spec.at):
            say("cancelled: nothing injected")
            return EXIT_INTERRUPTED
    enc = (auth or Auth(keys.mission)).encoder(LIVE_SENDER)

    def put(msg: p.Message, key: str) -> None:
        reliable_put(session, key, enc.encode(msg, key=key))

    if spec.action in ("kill", "pause") and spec.on_robot:
        pid = _local_pid(spec.target, _snapshot(session, keys, where, auth), keys.mission)
        return _signal_live(spec, pid, put, keys, say, stop)
    if spec.action == "kill":  # the coordinator or the sensors: their pid is not published
        put(p.Fault(action="kill", target=spec.target, params={}), keys.fault(spec.target))
        put(p.FaultNotice(action="kill", target=spec.target, at=time.time(), pid=0),
            keys.fault_notice)
        say(f"asked the {spec.target} of mission {keys.mission} to kill itself")
        return 0
    put(p.Fault(action=spec.action, target=spec.target, params=spec.params),
        keys.fault(spec.target))
    say(f"sent {describe(spec)} to {spec.target}")
    return 0


def _snapshot(session, keys: Keys, where: str, auth: Auth | None) -> dict:
    snap = fetch_snapshot(session, keys, timeout=3.0, auth=auth)
    if snap is None:
        raise ConfigError(f"no coordinator of mission {keys.mission} answered at {where}: is "
                          "the mission running?")
    return snap


def _live_spec(text: str, snap: dict) -> FaultSpec:
    """The spec, checked against the mission's robots; any-robot is one still active."""
    spec = parse_fault(text)
    if spec.after is not None:
        raise ConfigError(f"fault {spec.label!r}: after= works with qlacs run only (it counts "
                          "from the start); use at=S (seconds from now)")
    active = [r["id"] for r in snap["robots"] if r["status"] == "active"]
    if spec.target == ANY_ROBOT:
        if not active:
            raise ConfigError(f"fault {spec.label!r}: no robot is active")
        spec = replace(spec, target=random.choice(active))
    (spec,) = resolve([spec], [r["id"] for r in snap["robots"]], seed=0)
    return spec


def _local_pid(robot: str, snap: dict, mission: str) -> int:
    """The pid of `robot` if it runs on this host; else ConfigError saying why. A robot the
    coordinator declared dead may still run (paused, cut off): only one that shut down is out."""
    entry = next(r for r in snap["robots"] if r["id"] == robot)
    here = socket.gethostname()
    if entry["status"] == "shutdown":
        raise ConfigError(f"robot {robot} of mission {mission} has shut down: nothing to signal")
    if not entry["pid"]:
        raise ConfigError(f"robot {robot} has not reported its pid yet: try again")
    if entry["host"] != here:
        raise ConfigError(f"robot {robot} runs on host {entry['host'] or '(not reported)'} "
                          f"(pid {entry['pid']}), not here ({here}): run qlacs fault there")
    if not _runs_robot(entry["pid"], robot):
        raise ConfigError(f"robot {robot} (pid {entry['pid']}) is not running on this host")
    return entry["pid"]


def _runs_robot(pid: int, robot: str) -> bool:
    """Whether `pid` is still that robot's process: pids are reused, and a robot's id is always
    on its command line (``--id R2``). Without /proc (not Linux) the pid is trusted."""
    proc = Path("/proc")
    if not proc.is_dir():
        return True
    try:
        args = (proc / str(pid) / "cmdline").read_bytes().decode(errors="replace").split("\0")
    except OSError:
        return False
    return f"--id={robot}" in args or any(
        a == "--id" and b == robot for a, b in zip(args, args[1:]))


def _signal_live(spec: FaultSpec, pid: int, put, keys: Keys, say: Callable[[str], None],
                 stop: StopFlag) -> int:
    """Kill, or pause for `spec.duration` and resume whatever happens (Ctrl-C, an error)."""
    sig = signal.SIGKILL if spec.action == "kill" else signal.SIGSTOP
    try:
        delivered = _deliver(pid, sig)
    except PermissionError:
        raise ConfigError(f"not allowed to signal robot {spec.target} (pid {pid}): it runs "
                          "as another user") from None
    if not delivered:
        raise ConfigError(f"robot {spec.target} (pid {pid}) is not running on this host")
    if spec.action == "kill":
        put(p.FaultNotice(action="kill", target=spec.target, at=time.time(), pid=pid),
            keys.fault_notice)
        say(f"killed {spec.target} (pid {pid})")
        return 0
    t0 = time.monotonic()
    try:
        put(p.FaultNotice(action="pause", target=spec.target, at=time.time(), pid=pid),
            keys.fault_notice)
        say(f"paused {spec.target} (pid {pid}) for {spec.duration:g} s (Ctrl-C resumes it now)")
        interrupted = stop.wait(spec.duration)
    finally:
        _deliver(pid, signal.SIGCONT)
    put(p.FaultNotice(action="resume", target=spec.target, at=time.time(), pid=pid),
        keys.fault_notice)
    say(f"resumed {spec.target} (pid {pid}) after {time.monotonic() - t0:.1f} s")
    return EXIT_INTERRUPTED if interrupted else 0
