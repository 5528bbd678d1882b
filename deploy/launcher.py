"""`qlacs run`: a whole mission on this machine, every role its own OS process.

Opens the rendezvous on a free loopback port (its own Zenoh session, in router mode), then
starts the coordinator, the sensors and N robots as Zenoh peers (multicast off, explicit
endpoints), follows the mission over the bus to show
progress, and stops and reaps every child however it ends: success, failure or Ctrl-C.
Children run in their own process groups and log to files in the run directory.
"""

from __future__ import annotations

import logging
import os
import shutil
import signal
import socket
import subprocess
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass, field, replace
from pathlib import Path

from deploy import injector as fault_injector
from deploy.progress import Progress
from deploy.radio_run import RadioRun, radio_line
from deploy.run_report import (
    add_rejections,
    interrupted_report,
    log_tail,
    mission_code,
    read_report,
)
from deploy.simclock import ClockServer
from deploy.spec import MissionSpec, Placement, SpecError, role_args
from qlacs_kernel import entry
from qlacs_kernel.comms import parse_comms
from qlacs_kernel.errors import ConfigError
from qlacs_kernel.fleet import robot_ids
from qlacs_kernel.io.bus import BusSettings, StopFlag, close_session, open_session
from qlacs_kernel.io.cli_options import LAUNCHER_PID_ENV
from qlacs_kernel.io.files import available_memory, write_json
from qlacs_kernel.io.lanes import reliable_put
from qlacs_kernel.io.security import AccessWatch, Identity, read_fleet
from qlacs_kernel.io.shell import CapGate
from qlacs_kernel.io.signing import boot_nonce, process_auth
from qlacs_kernel.keys import Keys
from qlacs_kernel.mine_io import load_mine
from qlacs_kernel.simclock import SIM

log = logging.getLogger(__name__)

EXIT_INTERRUPTED = entry.EXIT_INTERRUPTED
#: On Ctrl-C, how long the children have to stop on SIGTERM before they are killed: with the
#: launcher's own stop, `qlacs run` is back within 3 s, start-up included (issue 14: a big
#: fleet took 2 min 47 s).
INTERRUPT_GRACE_S = 1.0
MAX_RESTARTS = 5  # per supervised role; beyond that the mission is given up
#: Coordinator exit codes that end the mission (a mission's entry code, or bad arguments);
#: anything else (killed by a signal, a crash) gets it restarted.
COORDINATOR_DONE = (*entry.MISSION_CODES, entry.EXIT_USAGE)
#: Robots run at this lower CPU priority. On one machine the rendezvous, the coordinator and
#: the sensors stand in for the network and the surface: dozens of busy robot processes must
#: not starve them (a starved rendezvous lets healthy links time out, a starved sensors
#: process makes rooms inconclusive). Robots still get every cycle those leave idle.
ROBOT_NICE = 10
TOPOLOGIES = ("auto", "mesh", "routed")
ROUTED_FROM = 24  # a full mesh of more robot processes overloads 2 cores (see ZENOH.md)


@dataclass(frozen=True)
class RunSettings(MissionSpec):
    """A mission (every option of `MissionSpec`) with all its processes on this machine."""

    listen: str | None = None  # the rendezvous's endpoint (None: a free loopback port)
    report: Path | None = None
    run_dir: Path | None = None
    #: mesh: every robot a peer (direct links); routed: robots are clients of the rendezvous
    #: (a star: n links instead of n(n-1)/2); auto: routed beyond ROUTED_FROM robots.
    topology: str = "auto"

    def check(self) -> None:
        super().check()
        if self.topology not in TOPOLOGIES:
            raise SpecError("topology", repr(self.topology), f"use one of {', '.join(TOPOLOGIES)}")
        if not parse_comms(self.comms).full and (self.listen or self.topology == "routed"):
            raise SpecError("comms", repr(self.comms), "--listen and --topology routed do not "
                            "apply: the rendezvous is the base station's router, in its "
                            "namespace, and every robot a router (docs/comms.md)")

    def routed(self) -> bool:
        return self.topology == "routed" or (self.topology == "auto"
                                             and self.robots >= ROUTED_FROM)


@dataclass
class Child:
    name: str
    proc: subprocess.Popen
    log_path: Path


@dataclass
class Outcome:
    code: int
    report: dict | None
    report_path: Path
    run_dir: Path
    endpoint: str
    mission: str
    wall_time_s: float
    children: dict[str, int] = field(default_factory=dict)
    exit_codes: dict[str, int | None] = field(default_factory=dict)
    problem: str | None = None


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


class Launcher:
    """Owns the children of one `qlacs run`; `close()` leaves nothing running."""

    def __init__(self, run_dir: Path) -> None:
        self.run_dir = run_dir
        self.logs = run_dir / "logs"
        self.logs.mkdir(parents=True, exist_ok=True)
        self.children: dict[str, Child] = {}

    def start(self, name: str, module: str, args: list[str], log_name: str | None = None,
              nice: int = 0, netns: list[str] | tuple[str, ...] = ()) -> Child:
        """Start `python -m module args`, its output in the log; `nice` > 0 runs it at a lower
        CPU priority (with the `nice` command, so that every thread it starts inherits it);
        `netns`: the command prefix that runs it in a network namespace (`deploy.radio_run`)."""
        log_path = self.logs / f"{log_name or name}.log"
        env = dict(os.environ, PYTHONUNBUFFERED="1", **{LAUNCHER_PID_ENV: str(os.getpid())})
        prefix = ["nice", "-n", str(nice)] if nice > 0 and shutil.which("nice") else []
        with open(log_path, "ab") as out:
            proc = subprocess.Popen([*netns, *prefix, sys.executable, "-m", module, *args],
                                    stdin=subprocess.DEVNULL,
                                    stdout=out, stderr=subprocess.STDOUT, env=env,
                                    start_new_session=True)
        child = Child(name, proc, log_path)
        self.children[name] = child
        return child

    def close(self, grace_s: float = 3.0, settle_s: float = 0.0) -> dict[str, int | None]:
        """Give children that end by themselves `settle_s` to do so (the sensors end with the
        report: a SIGTERM in their interpreter's last moments killed them, exit -15), then
        SIGTERM every child's process group, wait, SIGKILL what is left, and reap."""
        self._wait_all(settle_s)
        for c in self.children.values():
            if c.proc.poll() is None:
                _signal_group(c.proc, signal.SIGTERM)
        self._wait_all(grace_s)
        for c in self.children.values():
            if c.proc.poll() is None:
                log.warning("%s did not stop on SIGTERM; killing it", c.name)
            _signal_group(c.proc, signal.SIGKILL)  # the group may hold grandchildren
            c.proc.wait()
        return {name: c.proc.returncode for name, c in self.children.items()}

    def _wait_all(self, within_s: float) -> None:
        """Wait until every child has ended, or `within_s` has passed."""
        deadline = time.monotonic() + within_s
        for c in self.children.values():
            try:
                c.proc.wait(timeout=max(0.0, deadline - time.monotonic()))
            except subprocess.TimeoutExpired:
                pass


def _signal_group(proc: subprocess.Popen, sig: int) -> None:
    try:
        os.killpg(proc.pid, sig)
    except (ProcessLookupError, PermissionError):
        pass


def commands(s: RunSettings, endpoint: str, report: Path,
             entrances: dict[str, str]) -> dict[str, tuple[str, list[str]]]:
    """Every process a run starts (name -> package and arguments): the coordinator and the
    sensors, then each robot of `entrances` from its room; all connect to `endpoint`."""
    here = Placement(connect=(endpoint,), report=str(report))
    procs = {role: role_args(s, role, here) for role in ("coordinator", "sensors")}
    for rid, room in entrances.items():
        procs[rid] = role_args(s, "robot", replace(here, client=s.routed(), robot=rid,
                                                   entrance=room))
    return procs


def run(s: RunSettings, emit: Callable[[str], None], stop: StopFlag) -> Outcome:
    """Run one mission; `emit` receives progress lines. Never leaves a child running."""
    t_start = time.monotonic()
    s = s.with_mission()
    mine = load_mine(s.mine, skip_unreachable=s.skip_unreachable)
    s.check_fleet(len(mine.rooms), available_memory())
    entrances = s.check_mine(mine)
    mission = s.mission
    run_dir = s.run_dir or Path("qlacs-runs") / mission
    report_path = s.report or run_dir / "report.json"
    identity = None
    if s.secure is not None:
        # The routed topology's rendezvous forwards everyone's messages to its clients, so it
        # is the `relay`; a mesh's rendezvous publishes only its own (security.acl).
        identity = Identity(s.secure.resolve(), "relay" if s.routed() else "rendezvous")
        identity.check()
        names = read_fleet(identity.directory)
        missing = [r for r in robot_ids(s.robots) if r not in names]
        if missing:
            raise ConfigError(f"--secure {s.secure}: no certificate for robot(s) "
                              f"{', '.join(missing)} (make them with: qlacs certs init "
                              f"{s.secure} --robots {s.robots})")
        s = replace(s, secure=identity.directory)
    # Under --comms visibility every radio is a network namespace (made here, deleted in the
    # `finally` below), and the rendezvous is the base station's router in its own.
    radio = None if parse_comms(s.comms).full else RadioRun(s, mine, entrances)
    try:
        launcher = Launcher(run_dir)
    except BaseException:
        if radio is not None:
            radio.close()
        raise
    lease_ms = s.lease()
    endpoint = radio.endpoint if radio is not None else (
        s.listen or f"{'tls' if s.secure else 'tcp'}/127.0.0.1:{free_port()}")
    outcome = Outcome(code=1, report=None, report_path=report_path, run_dir=run_dir,
                      endpoint=endpoint, mission=mission, wall_time_s=0.0)
    progress = session = injector = clock = None
    gate = CapGate()  # the caps of this process's own subscriptions (qlacs_kernel.caps)
    restarts: dict[str, int] = {}
    radio_summary: dict | None = None

    def start(name: str, module: str, args: list[str], **kw) -> Child:
        where = radio.prefix(name.split("#")[0]) if radio is not None else ()
        return launcher.start(name, module, args, netns=where, **kw)

    try:
        procs = (radio.commands(report_path) if radio is not None
                 else commands(s, endpoint, report_path, entrances))
        if radio is not None:
            start("rendezvous", *radio.base_router())
            session = radio.open_bus(lease_ms, stop.is_set)
        else:
            # The rendezvous is this process's own session, in router mode: one process
            # fewer to start (a Python process takes about a second here), and it lives
            # exactly as long as the run it belongs to.
            session = open_session(BusSettings(mode="router", listen=(endpoint,),
                                               lease_ms=lease_ms, identity=identity))
        emit(f"mission {mission}: rendezvous {endpoint}, {s.robots} robot(s) on {mine.name}, "
             f"run directory {run_dir}")
        keys = Keys(mission)
        roles = {role: procs.pop(role) for role in list(procs)
                 if role == "coordinator" or role.startswith("sensors")}
        restarts.update({role: 0 for role in roles})
        current: dict[str, Child] = {}

        def pid_of(target: str) -> int | None:
            child = current.get(target) or launcher.children.get(target)
            return child.proc.pid if child is not None and child.proc.poll() is None else None

        progress = Progress(keys, session, emit, gate=gate)
        progress.visibility = radio is not None
        progress.auth = auth = process_auth(mission, identity, boot_nonce())
        injector = fault_injector.FaultInjector(
            list(s.faults), pid_of=pid_of, keys=keys, emit=progress.say, auth=auth,
            publish=lambda key, payload: reliable_put(session, key, payload))
        if s.clock == SIM:
            # The clock fires the faults while it stands still (see deploy.simclock).
            clock = ClockServer(session, keys, injector, auth=auth.fork(), gate=gate)
            progress.clock = clock
        else:
            progress.on_plan = lambda: injector.start(time.monotonic())
            progress.on_inspected = injector.inspected
        for role, (module, args) in roles.items():
            current[role] = start(role, module, args)
        for rid, (module, args) in procs.items():
            if stop.is_set():
                break  # Ctrl-C while starting a big fleet: start no more
            start(rid, module, args, nice=ROBOT_NICE)
        deadline = time.monotonic() + s.join_timeout_s + s.timeout_s + 30.0
        reported: set[str] = set()
        while True:
            if stop.is_set():
                outcome.problem = "interrupted"
                break
            if time.monotonic() > deadline:
                outcome.problem = "the coordinator did not finish in time"
                break
            code = current["coordinator"].proc.poll()
            if code in COORDINATOR_DONE:
                if code == 2:  # it refused its arguments or its store
                    outcome.problem = ("the coordinator process refused to start: "
                                       f"{_last_line(current['coordinator'])}")
                break
            for role in roles:
                child = current[role]
                code = child.proc.poll()
                if code is None or (role.startswith("sensors") and code == 0):
                    continue  # running, or the sensors ended with the mission (its report)
                if code == 2:  # it refused its arguments: starting it again cannot help
                    outcome.problem = f"the {role} process refused to start: {_last_line(child)}"
                    break
                if restarts[role] >= MAX_RESTARTS:
                    outcome.problem = (f"the {role} process died {MAX_RESTARTS + 1} times "
                                       f"(log {child.log_path})")
                    break
                restarts[role] += 1
                progress.say(f"{role} process died (exit code {code}): restarting it "
                     f"({restarts[role]} of {MAX_RESTARTS})"
                     + ("; it recovers the mission from its store" if role == "coordinator"
                        else ""))
                module, args = roles[role]
                current[role] = start(f"{role}#{restarts[role] + 1}", module, args,
                                               log_name=role)
            if outcome.problem:
                break
            progress.pump(0.1)
            if radio is not None:
                radio.tick(time.monotonic(), progress.say, ended=lambda rid: (
                    (c := launcher.children.get(rid)) is not None and c.proc.poll() is not None),
                    start=start)
            injector.tick(None if clock is not None else time.monotonic())
            killed = {f["target"] for f in injector.fired if f["action"] == "kill"}
            for name, child in launcher.children.items():
                if name.split("#")[0] in roles or name in killed or name in reported:
                    continue  # supervised above, or the fault line said so, or said already
                code = child.proc.poll()
                if code is not None and code != 0:
                    reported.add(name)
                    progress.say(f"warning: {name} exited with code {code} "
                                 f"(log {child.log_path})")
        if progress is not None:
            progress.pump(0.05)
    finally:
        if clock is not None:
            clock.close()
        if injector is not None:
            injector.close()  # nothing stays SIGSTOPped
        outcome.children = {n: c.proc.pid for n, c in launcher.children.items()}
        # The children first, whatever happens next.
        outcome.exit_codes = launcher.close(
            INTERRUPT_GRACE_S if stop.is_set() else 3.0,
            settle_s=0.0 if stop.is_set() or outcome.problem else 1.0)
        if progress is not None:
            progress.close()
        if session is not None:
            close_session(session, 0.5 if stop.is_set() else 3.0)
        if radio is not None:
            radio_summary = radio.summary(time.monotonic())
            radio.close()
            emit(radio_line(radio_summary))
    outcome.wall_time_s = round(time.monotonic() - t_start, 3)
    outcome.report = read_report(report_path)
    if outcome.report is not None and outcome.report.get("mission") != mission:
        # Another mission's, left in a reused run directory: not ours to show (it was shown,
        # and a coordinator that refused that directory's store ended the run with exit 0).
        outcome.report = None
    if outcome.problem == "interrupted":
        outcome.report = interrupted_report(outcome.report, mission, mine.name)
    if outcome.report is not None:
        outcome.report["launcher"] = {
            "pid": os.getpid(), "endpoint": endpoint, "run_dir": str(run_dir),
            "wall_time_s": outcome.wall_time_s, "processes": outcome.children,
            "exit_codes": outcome.exit_codes, "time_scale": s.time_scale, "clock": s.clock,
            "restarts": restarts, "faults": injector.fired if injector is not None else [],
        }
        if identity is not None:
            outcome.report["launcher"]["secure"] = {"directory": str(identity.directory)}
        if radio_summary is not None:
            outcome.report["radio"] = radio_summary
        add_rejections(outcome.report, "rendezvous", {**AccessWatch.counts(), **gate.counts()})
        write_json(report_path, outcome.report)
    if outcome.problem is None and outcome.report is None:
        outcome.problem = f"the coordinator wrote no report (see {launcher.logs}/coordinator.log)"
    outcome.code = mission_code(outcome.problem, outcome.report)
    return outcome


def _last_line(child: Child) -> str:
    return f"{log_tail(child.log_path)} (log {child.log_path})"
