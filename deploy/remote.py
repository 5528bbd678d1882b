"""`qlacs launch --inventory hosts.toml`: one mission's processes on many hosts, over SSH.

The conventional way: OpenSSH on each host, `ssh` here, a key that logs in without a prompt
(`BatchMode`). Each process is `ssh HOST -- PYTHON -m MODULE ARGS` inside a small POSIX shell
wrapper that stops it (SIGTERM) when the SSH connection ends: so closing our end, Ctrl-C or
this process dying stops the remote process too, and a final sweep over every host (pid
files in the mission's directory there) catches anything left. Output goes to
RUN_DIR/logs/NAME.log here. The report comes over Zenoh (the coordinator publishes it), else
is read from the coordinator's host with `ssh cat`.

Order and readiness, as `qlacs run`: the rendezvous (ready when it logs so), then the
coordinator and the sensors, then the robots; progress is followed over the bus from a Zenoh
client session of the rendezvous (no address of this machine needs to be reachable).
"""

from __future__ import annotations

import logging
import shlex
import shutil
import subprocess
import time
import tomllib
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

from deploy.launcher import (
    COORDINATOR_DONE,
    Progress,
    log_tail,
    mission_code,
    parse_report,
)
from deploy.router import READY
from qlacs_kernel import protocol as p
from qlacs_kernel.bus import BusSettings, Inbox, StopFlag, close_session, open_session
from qlacs_kernel.errors import ConfigError, ProtocolError
from qlacs_kernel.files import write_json
from qlacs_kernel.fleet import PLANNERS
from qlacs_kernel.keys import Keys, check_id, natural_key, new_mission_id
from qlacs_kernel.security import Identity

log = logging.getLogger(__name__)

ROLES = ("rendezvous", "coordinator", "sensors")
RENDEZVOUS_PORT = 7447
#: Stops the process when our end of the SSH connection closes: the watcher reads the
#: connection's stdin (kept as fd 3: a background job's own stdin is /dev/null) until EOF.
#: The pid file lets the final sweep find the process if the wrapper itself was killed.
WRAPPER = ('exec 3<&0; mkdir -p "$QLACS_WORKDIR" && cd "$QLACS_WORKDIR" || exit 2; '
           '"$@" </dev/null & pid=$!; echo "$pid" > "$QLACS_NAME.pid"; '
           '(cat <&3 >/dev/null 2>&1; kill -TERM "$pid" 2>/dev/null) >/dev/null 2>&1 & '
           'wait "$pid"; code=$?; rm -f "$QLACS_NAME.pid"; exit "$code"')
#: What the sweep runs on each host, in the mission's directory: every process whose pid
#: file is still there gets SIGTERM, then SIGKILL a second later; it prints what it found.
SWEEP = ('cd "$QLACS_WORKDIR" 2>/dev/null || exit 0; found=; '
         'for f in *.pid; do [ -f "$f" ] || continue; pid=$(cat "$f"); '
         'if kill -0 "$pid" 2>/dev/null; then echo "${f%.pid} (pid $pid)"; '
         'kill -TERM "$pid"; found=1; fi; done; '
         '[ -n "$found" ] && sleep 1; '
         'for f in *.pid; do [ -f "$f" ] || continue; kill -KILL "$(cat "$f")" 2>/dev/null; '
         'rm -f "$f"; done; true')


@dataclass(frozen=True)
class Host:
    name: str
    ssh: str  # what `ssh` takes: user@address, or a Host of ~/.ssh/config
    address: str  # where the other hosts reach this one
    python: str = "python3"  # a Python with qlacs-fleet installed, on that host


@dataclass(frozen=True)
class Inventory:
    hosts: dict[str, Host]
    roles: dict[str, str]  # role -> host name
    robots: dict[str, tuple[str, str | None]]  # robot id -> (host name, entrance)
    mine: str = "2ee"
    planner: str = "minmax"
    seed: int = 1
    time_scale: float = 0.1
    lease_ms: int = 2000
    secure: str | None = None  # the certificate directory, the same path on every host
    workdir: str = "qlacs-runs"  # on each host, relative to the login's home
    rendezvous_port: int = RENDEZVOUS_PORT
    ssh_options: tuple[str, ...] = ()
    source: str = ""
    #: The hosts that run a rendezvous (one per site; the first is roles["rendezvous"]).
    #: Each connects to those before it; every process connects to all of them.
    sites: tuple[str, ...] = ()

    def scheme(self) -> str:
        return "tls" if self.secure else "tcp"

    def rendezvous(self, host: str | None = None) -> str:
        return f"{self.scheme()}/{self.hosts[host or self.roles['rendezvous']].address}:" \
               f"{self.rendezvous_port}"

    def rendezvous_all(self) -> list[str]:
        return [self.rendezvous(site) for site in self.sites or (self.roles["rendezvous"],)]

    def listen(self, host: str) -> str:
        return f"{self.scheme()}/{self.hosts[host].address}:0"


def load_inventory(path: Path) -> Inventory:
    """Read and check an inventory file; ConfigError names the first problem."""
    where = str(path)
    try:
        data = tomllib.loads(path.read_text())
    except OSError as exc:
        raise ConfigError(f"inventory {where}: {exc.strerror or exc}") from None
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as exc:
        raise ConfigError(f"inventory {where}: not valid TOML ({exc})") from None
    known = {"mission", "ssh", "hosts", "roles", "robots"}
    for key in data:
        if key not in known:
            raise ConfigError(f"inventory {where}: unknown section [{key}] (use "
                              f"{', '.join(sorted(known))})")
    hosts: dict[str, Host] = {}
    for name, h in _table(data, "hosts", where).items():
        if not isinstance(h, dict):
            raise ConfigError(f"inventory {where}: [hosts.{name}] must be a table")
        _only(h, {"ssh", "address", "python"}, f"[hosts.{name}]", where)
        address = _text(h, "address", f"[hosts.{name}]", where)
        hosts[name] = Host(name, str(h.get("ssh") or address), address,
                           str(h.get("python") or "python3"))
    if not hosts:
        raise ConfigError(f"inventory {where}: no [hosts.NAME] table")
    roles = _table(data, "roles", where)
    _only(roles, set(ROLES) | {"rendezvous_port"}, "[roles]", where)
    sites = roles.get("rendezvous")
    if sites is None:
        raise ConfigError(f"inventory {where}: [roles] needs rendezvous = \"HOST\" (one of "
                          f"{', '.join(hosts)})")
    sites = sites if isinstance(sites, list) and sites else [sites]
    if len(set(map(str, sites))) != len(sites) or not all(site in hosts for site in sites):
        raise ConfigError(f"inventory {where}: [roles] rendezvous = {roles.get('rendezvous')!r}: "
                          f"a host, or a list of different hosts, of {', '.join(hosts)}")
    roles = {**roles, "rendezvous": sites[0]}
    for role in ROLES:
        if roles.get(role) not in hosts:
            raise ConfigError(f"inventory {where}: [roles] {role} = {roles.get(role)!r} is not "
                              f"one of the hosts ({', '.join(hosts)})")
    robots: dict[str, tuple[str, str | None]] = {}
    for rid, spec in _table(data, "robots", where).items():
        check_id(rid, f"inventory {where}: robot id")
        host, entrance = (spec, None) if isinstance(spec, str) else (
            (spec.get("host"), spec.get("entrance")) if isinstance(spec, dict) else (None, None))
        if host not in hosts:
            raise ConfigError(f"inventory {where}: robot {rid}: host {host!r} is not one of the "
                              f"hosts ({', '.join(hosts)})")
        robots[rid] = (host, entrance)
    if not robots:
        raise ConfigError(f"inventory {where}: no robot in [robots] (e.g. R1 = \"shaft-a\")")
    m = _table(data, "mission", where)
    _only(m, {"mine", "planner", "seed", "time_scale", "lease_ms", "secure", "workdir"},
          "[mission]", where)
    ssh = _table(data, "ssh", where)
    _only(ssh, {"options"}, "[ssh]", where)
    options = ssh.get("options", [])
    if not isinstance(options, list) or not all(isinstance(o, str) for o in options):
        raise ConfigError(f"inventory {where}: [ssh] options must be a list of strings")
    try:
        inv = Inventory(
            hosts=hosts, roles={r: roles[r] for r in ROLES}, robots=robots,
            mine=str(m.get("mine", "2ee")), planner=str(m.get("planner", "minmax")),
            seed=int(m.get("seed", 1)), time_scale=float(m.get("time_scale", 0.1)),
            lease_ms=int(m.get("lease_ms", 2000)),
            secure=str(m["secure"]) if m.get("secure") else None,
            workdir=str(m.get("workdir", "qlacs-runs")),
            rendezvous_port=int(roles.get("rendezvous_port", RENDEZVOUS_PORT)),
            sites=tuple(sites),
            ssh_options=tuple(options), source=where)
    except (TypeError, ValueError) as exc:
        raise ConfigError(f"inventory {where}: [mission]: {exc}") from None
    if inv.planner not in PLANNERS:
        raise ConfigError(f"inventory {where}: planner {inv.planner!r}: use one of "
                          f"{', '.join(PLANNERS)}")
    if not 1 <= inv.rendezvous_port <= 65535:
        raise ConfigError(f"inventory {where}: rendezvous_port {inv.rendezvous_port}")
    return inv


def _table(data: dict, key: str, where: str) -> dict:
    value = data.get(key, {})
    if not isinstance(value, dict):
        raise ConfigError(f"inventory {where}: [{key}] must be a table")
    return value


def _only(table: dict, allowed: set[str], what: str, where: str) -> None:
    for key in table:
        if key not in allowed:
            raise ConfigError(f"inventory {where}: {what}: unknown key {key!r} (use "
                              f"{', '.join(sorted(allowed))})")


def _text(table: dict, key: str, what: str, where: str) -> str:
    value = table.get(key)
    if not isinstance(value, str) or not value:
        raise ConfigError(f"inventory {where}: {what} needs {key} = \"...\"")
    return value


@dataclass
class RemoteChild:
    name: str
    host: Host
    proc: subprocess.Popen
    log_path: Path


@dataclass
class LaunchOutcome:
    code: int
    report: dict | None
    report_path: Path
    run_dir: Path
    mission: str
    wall_time_s: float
    exit_codes: dict[str, int | None] = field(default_factory=dict)
    left_running: dict[str, list[str]] = field(default_factory=dict)
    problem: str | None = None


class RemoteLauncher:
    """Owns the SSH sessions of one launch; `close()` stops them and sweeps every host."""

    def __init__(self, inv: Inventory, mission: str, run_dir: Path) -> None:
        self.inv = inv
        self.mission = mission
        self.logs = run_dir / "logs"
        self.logs.mkdir(parents=True, exist_ok=True)
        self.children: dict[str, RemoteChild] = {}

    def ssh(self, host: Host, command: str) -> list[str]:
        return ["ssh", "-o", "BatchMode=yes", "-o", "ConnectTimeout=10",
                *self.inv.ssh_options, host.ssh, command]

    def remote_dir(self) -> str:
        return f"{self.inv.workdir}/{self.mission}"

    def start(self, name: str, host_name: str, module: str, args: list[str]) -> RemoteChild:
        host = self.inv.hosts[host_name]
        argv = [host.python, "-m", module, *args]
        command = (f"QLACS_WORKDIR={shlex.quote(self.remote_dir())} "
                   f"QLACS_NAME={shlex.quote(name)} "
                   + shlex.join(["sh", "-c", WRAPPER, "qlacs", *argv]))
        log_path = self.logs / f"{name}.log"
        with open(log_path, "ab") as out:
            proc = subprocess.Popen(self.ssh(host, command), stdin=subprocess.PIPE,
                                    stdout=out, stderr=subprocess.STDOUT,
                                    start_new_session=True)
        child = RemoteChild(name, host, proc, log_path)
        self.children[name] = child
        return child

    def close(self, grace_s: float = 5.0) -> dict[str, int | None]:
        """End every SSH session (its remote process gets SIGTERM), then kill what is left."""
        for c in self.children.values():
            if c.proc.poll() is None and c.proc.stdin is not None:
                try:
                    c.proc.stdin.close()  # EOF: the wrapper stops the remote process
                except OSError:
                    pass
        deadline = time.monotonic() + grace_s
        for c in self.children.values():
            try:
                c.proc.wait(timeout=max(0.0, deadline - time.monotonic()))
            except subprocess.TimeoutExpired:
                c.proc.kill()  # the connection drops: the wrapper stops the process too
                c.proc.wait()
        return {n: c.proc.returncode for n, c in self.children.items()}

    def sweep(self) -> dict[str, list[str]]:
        """Stop anything of this mission still running on any host (a process whose wrapper
        was killed, so its connection's end did not stop it); what was found, per host."""
        command = f"QLACS_WORKDIR={shlex.quote(self.remote_dir())} " + shlex.join(
            ["sh", "-c", SWEEP])
        found: dict[str, list[str]] = {}
        for host in {c.host.name: c.host for c in self.children.values()}.values():
            try:
                out = subprocess.run(self.ssh(host, command), capture_output=True, text=True,
                                     timeout=30, stdin=subprocess.DEVNULL)
            except subprocess.TimeoutExpired:
                found[host.name] = ["(the host did not answer the sweep)"]
                continue
            lines = [line for line in out.stdout.splitlines() if line.strip()]
            if lines:
                found[host.name] = lines
        return found

    def fetch(self, host_name: str, path: str) -> bytes | None:
        try:
            out = subprocess.run(self.ssh(self.inv.hosts[host_name], f"cat {shlex.quote(path)}"),
                                 capture_output=True, timeout=30, stdin=subprocess.DEVNULL)
        except subprocess.TimeoutExpired:
            return None
        return out.stdout if out.returncode == 0 else None


def launch(inv: Inventory, emit: Callable[[str], None], stop: StopFlag,
           mission: str | None = None, run_dir: Path | None = None,
           timeout_s: float = 3600.0, ready_timeout_s: float = 60.0) -> LaunchOutcome:
    """Run one mission on the inventory's hosts; never leaves a process of it running."""
    t0 = time.monotonic()
    if shutil.which("ssh") is None:
        raise ConfigError("qlacs launch needs the OpenSSH client (ssh) on this machine")
    mission = check_id(mission or new_mission_id(), "mission id")
    run_dir = run_dir or Path("qlacs-runs") / mission
    report_path = run_dir / "report.json"
    identity = Identity(Path(inv.secure), "operator") if inv.secure else None
    if identity is not None:
        identity.check()
    rl = RemoteLauncher(inv, mission, run_dir)
    outcome = LaunchOutcome(code=1, report=None, report_path=report_path, run_dir=run_dir,
                            mission=mission, wall_time_s=0.0)
    rdvs = inv.rendezvous_all()
    secure = ["--secure", inv.secure] if inv.secure else []
    common = [*(x for ep in rdvs for x in ("--connect", ep)), "--mission", mission,
              "--lease-ms", str(inv.lease_ms), *secure]
    remote_report = "report.json"  # in the coordinator's remote directory
    session = progress = None
    report_msg: list[dict] = []
    try:
        sites = inv.sites or (inv.roles["rendezvous"],)
        emit(f"mission {mission}: {len(inv.robots)} robot(s) on {len(inv.hosts)} host(s) from "
             f"{inv.source}; rendezvous {', '.join(rdvs)} on {', '.join(sites)}; logs in "
             f"{rl.logs}")
        for i, site in enumerate(sites):
            router = rl.start("rendezvous" if i == 0 else f"rendezvous-{site}", site, "deploy",
                              ["router", "--listen", rdvs[i], "--lease-ms", str(inv.lease_ms),
                               *(x for ep in rdvs[:i] for x in ("--connect", ep)), *secure])
            _wait_ready(router, ready_timeout_s, stop)
        emit(f"rendezvous ready on {', '.join(sites)}")
        session = open_session(BusSettings(mode="client", connect=tuple(rdvs), listen=(),
                                           lease_ms=inv.lease_ms, identity=identity))
        keys = Keys(mission)
        progress = Progress(keys, session, emit)
        reports = Inbox(session)
        reports.subscribe(keys.report, "report")
        rl.start("coordinator", inv.roles["coordinator"], "coordinator", [
            *common, "--listen", inv.listen(inv.roles["coordinator"]), "--mine", inv.mine,
            "--robots", str(len(inv.robots)), "--planner", inv.planner, "--seed",
            str(inv.seed), "--report", remote_report, "--timeout", str(timeout_s),
            "--join-timeout", str(ready_timeout_s)])
        rl.start("sensors", inv.roles["sensors"], "sensor_sim", [
            *common, "--listen", inv.listen(inv.roles["sensors"]), "--mine", inv.mine,
            "--seed", str(inv.seed)])
        for rid in sorted(inv.robots, key=natural_key):
            host, entrance = inv.robots[rid]
            rl.start(rid, host, "robot_agent", [
                *common, "--listen", inv.listen(host), "--id", rid, "--time-scale",
                str(inv.time_scale), "--join-timeout", str(ready_timeout_s),
                *(["--entrance", entrance] if entrance else [])])
        coordinator = rl.children["coordinator"]
        deadline = time.monotonic() + ready_timeout_s + timeout_s + 30.0
        while True:
            if stop.is_set():
                outcome.problem = "interrupted"
                break
            code = coordinator.proc.poll()
            if code is not None:
                if code == 2:
                    outcome.problem = (f"the coordinator on {coordinator.host.name} refused to "
                                       f"start: {log_tail(coordinator.log_path)}")
                elif code not in COORDINATOR_DONE:
                    outcome.problem = (f"the coordinator on {coordinator.host.name} exited with "
                                       f"code {code}: {log_tail(coordinator.log_path)}")
                break
            if time.monotonic() > deadline:
                outcome.problem = "the coordinator did not finish in time"
                break
            for name, child in rl.children.items():
                if name != "coordinator" and child.proc.poll() == 255:
                    outcome.problem = (f"ssh to {child.host.name} ({child.host.ssh}) failed for "
                                       f"{name}: {log_tail(child.log_path)}")
            if outcome.problem:
                break
            progress.pump(0.1)
            for d in reports.drain():
                _take_report(d, report_msg)
        progress.pump(0.2)
        for d in reports.drain():
            _take_report(d, report_msg)
        reports.close()
    except _Interrupted:
        outcome.problem = "interrupted"
    finally:
        outcome.exit_codes = rl.close()
        outcome.left_running = rl.sweep()
        if progress is not None:
            progress.close()
        if session is not None:
            close_session(session)
    report = report_msg[0] if report_msg else None
    if report is None and outcome.problem != "interrupted":
        raw = rl.fetch(inv.roles["coordinator"], f"{rl.remote_dir()}/{remote_report}")
        report = parse_report(raw)
    if report is not None:
        report["launcher"] = {"inventory": inv.source, "hosts": {
            n: {"host": c.host.name, "ssh": c.host.ssh} for n, c in rl.children.items()},
            "exit_codes": outcome.exit_codes, "left_running": outcome.left_running,
            "wall_time_s": round(time.monotonic() - t0, 3), "time_scale": inv.time_scale,
            "store": f"{inv.roles['coordinator']}:{rl.remote_dir()}/mission.db"}
        if inv.secure:
            report["launcher"]["secure"] = {"directory": inv.secure}
        write_json(report_path, report)
    outcome.report = report
    outcome.wall_time_s = round(time.monotonic() - t0, 3)
    if outcome.problem is None and report is None:
        outcome.problem = f"no report came back (see {rl.logs}/coordinator.log)"
    outcome.code = mission_code(outcome.problem, report)
    return outcome


class _Interrupted(Exception):
    """Ctrl-C before the mission's processes were all started."""


def _wait_ready(router: RemoteChild, timeout_s: float, stop: StopFlag) -> None:
    """Until the rendezvous says it is ready; ConfigError if it exits or takes too long."""
    deadline = time.monotonic() + timeout_s
    while READY not in router.log_path.read_text(errors="replace"):
        if router.proc.poll() is not None:
            raise ConfigError(f"the rendezvous on {router.host.name} ({router.host.ssh}) "
                              f"did not start: {log_tail(router.log_path)}")
        if stop.is_set():
            raise _Interrupted
        if time.monotonic() > deadline:
            raise ConfigError(f"the rendezvous on {router.host.name} was not ready within "
                              f"{timeout_s:g} s (log {router.log_path})")
        stop.wait(0.1)  # Ctrl-C wakes it at once


def _take_report(d, found: list[dict]) -> None:
    try:
        found.append(p.decode(d.payload, expect=p.Report).msg.report)
    except ProtocolError as err:
        log.warning("a report that is not one was ignored: %s", err)


