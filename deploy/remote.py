"""`qlacs launch --inventory hosts.toml`: one mission's processes on many hosts, over SSH.

The conventional way: OpenSSH on each host, `ssh` here, a key that logs in without a prompt
(`BatchMode`). Each process is `ssh HOST -- PYTHON -m MODULE ARGS` inside a small POSIX shell
wrapper that stops it (SIGTERM) when the SSH connection ends: so closing our end, Ctrl-C or
this process dying stops the remote process too, and a final sweep over every host (pid
files in the mission's directory there) catches anything left. Output goes to
RUN_DIR/logs/NAME.log here. The report comes over Zenoh (the coordinator publishes it), else
is read from the coordinator's host with `ssh cat`.

With `secure` in the inventory, each host gets only its part of the security directory
(`qlacs certs export`: the CA certificate, the fleet's public certificates, the keys of the
processes it runs), copied over SSH into the mission's directory there (`certs-HOST`), and
removed by the final sweep.

Order and readiness, as `qlacs run`: the rendezvous (ready when it logs so), then the
coordinator and the sensors, then the robots; progress is followed over the bus from a Zenoh
client session of the rendezvous (no address of this machine needs to be reachable).
"""

from __future__ import annotations

import io
import logging
import shlex
import shutil
import subprocess
import tarfile
import tempfile
import time
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field, replace
from pathlib import Path

from deploy.inventory import Host, Inventory, load_inventory
from deploy.launcher import COORDINATOR_DONE, INTERRUPT_GRACE_S
from deploy.progress import Progress
from deploy.router import READY
from deploy.run_report import interrupted_report, log_tail, mission_code, parse_report
from deploy.spec import MissionSpec, Placement, role_args
from qlacs_kernel import defaults
from qlacs_kernel import protocol as p
from qlacs_kernel.errors import ConfigError, ProtocolError
from qlacs_kernel.io.bus import BusSettings, Inbox, StopFlag, close_session, open_session
from qlacs_kernel.io.files import write_json
from qlacs_kernel.io.security import Identity
from qlacs_kernel.keys import Keys, natural_key
from qlacs_kernel.mine_io import BUILTIN_MINES, load_mine

__all__ = ["Inventory", "LaunchOutcome", "launch", "load_inventory"]

log = logging.getLogger(__name__)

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
         'rm -f "$f"; done; rm -rf certs-*; true')
#: Unpacks a host's export (a tar on stdin) into the mission's directory there, private.
UNPACK = ('umask 077; mkdir -p "$QLACS_WORKDIR" && cd "$QLACS_WORKDIR" && rm -rf "$1" && '
          'mkdir "$1" && tar -x -f - -C "$1"')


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

    def sweep(self, timeout_s: float = 30.0) -> dict[str, list[str]]:
        """Stop anything of this mission still running on any host (a process whose wrapper
        was killed, so its connection's end did not stop it); what was found, per host. The
        hosts are swept at once, each within `timeout_s` (short after a Ctrl-C)."""
        command = f"QLACS_WORKDIR={shlex.quote(self.remote_dir())} " + shlex.join(
            ["sh", "-c", SWEEP])

        def one(host: Host) -> list[str]:
            try:
                out = subprocess.run(self.ssh(host, command), capture_output=True, text=True,
                                     timeout=timeout_s, stdin=subprocess.DEVNULL)
            except subprocess.TimeoutExpired:
                return ["(the host did not answer the sweep)"]
            return [line for line in out.stdout.splitlines() if line.strip()]

        hosts = list({c.host.name: c.host for c in self.children.values()}.values())
        if not hosts:
            return {}
        with ThreadPoolExecutor(max_workers=len(hosts)) as pool:
            found = dict(zip((h.name for h in hosts), pool.map(one, hosts)))
        return {name: lines for name, lines in found.items() if lines}

    def copy_export(self, host_name: str, export: Path, into: str) -> None:
        """Copy one host's export (see `qlacs certs export`) to `into` in its mission's
        directory, keeping each file's mode; ConfigError if that fails."""
        data = io.BytesIO()
        with tarfile.open(fileobj=data, mode="w") as tar:
            for path in sorted(export.iterdir()):
                tar.add(path, arcname=path.name)
        command = (f"QLACS_WORKDIR={shlex.quote(self.remote_dir())} "
                   + shlex.join(["sh", "-c", UNPACK, "qlacs", into]))
        try:
            out = subprocess.run(self.ssh(self.inv.hosts[host_name], command),
                                 input=data.getvalue(), capture_output=True, timeout=60)
        except subprocess.TimeoutExpired:
            raise ConfigError(f"copying the certificates to {host_name} took over 60 s") from None
        if out.returncode != 0:
            raise ConfigError(f"copying the certificates to {host_name} failed: "
                              f"{out.stderr.decode(errors='replace').strip()[-300:]}")

    def fetch(self, host_name: str, path: str) -> bytes | None:
        try:
            out = subprocess.run(self.ssh(self.inv.hosts[host_name], f"cat {shlex.quote(path)}"),
                                 capture_output=True, timeout=30, stdin=subprocess.DEVNULL)
        except subprocess.TimeoutExpired:
            return None
        return out.stdout if out.returncode == 0 else None


def commands(inv: Inventory, spec: MissionSpec, report: str = "report.json"
             ) -> dict[str, tuple[str, str, list[str]]]:
    """Every process of a launch, in the order they start (name -> host, role, package and
    arguments): a rendezvous per site, each connected to those before it, then the
    coordinator, the sensors and the robots, each connected to every rendezvous."""
    rdvs = inv.rendezvous_all()
    sites = inv.sites or (inv.roles["rendezvous"],)
    procs: dict[str, tuple[str, str, list[str]]] = {}

    def add(name: str, host: str, role: str, **where) -> None:
        here = replace(spec, secure=Path(host_certs(host))) if spec.secure is not None else spec
        module, args = role_args(here, role, Placement(**{"connect": tuple(rdvs), **where}))
        procs[name] = (host, role, module, args)

    for i, site in enumerate(sites):
        add("rendezvous" if i == 0 else f"rendezvous-{site}", site, "rendezvous",
            listen=rdvs[i], connect=tuple(rdvs[:i]))
    for role in ("coordinator", "sensors"):
        add(role, inv.roles[role], role, listen=inv.listen(inv.roles[role]), report=report)
    for rid in sorted(inv.robots, key=natural_key):
        host, entrance = inv.robots[rid]
        add(rid, host, "robot", listen=inv.listen(host), robot=rid, entrance=entrance)
    return procs


def host_certs(host: str) -> str:
    """Where a host's part of the security directory goes, in the mission's directory there
    (each process runs in it)."""
    return f"certs-{host}"


def cert_names(procs: dict[str, tuple[str, str, str, list[str]]]) -> dict[str, list[str]]:
    """Per host, the certificate names of the processes it runs (every rendezvous site is
    `rendezvous`)."""
    names: dict[str, list[str]] = {}
    for name, (host, role, _module, _args) in procs.items():
        cert = "rendezvous" if role == "rendezvous" else name
        if cert not in names.setdefault(host, []):
            names[host].append(cert)
    return names


def _send_certs(rl: RemoteLauncher, spec: MissionSpec, procs: dict) -> None:
    """Each host's export of the security directory, to that host only."""
    from deploy import certs  # the cryptography package: only a secure launch needs it
    with tempfile.TemporaryDirectory(prefix="qlacs-export-") as tmp:
        for host, names in cert_names(procs).items():
            out = Path(tmp) / host
            certs.export(spec.secure, names, out)
            rl.copy_export(host, out, host_certs(host))


def launch(inv: Inventory, emit: Callable[[str], None], stop: StopFlag,
           mission: str | None = None, run_dir: Path | None = None,
           timeout_s: float = defaults.MISSION_TIMEOUT_S,
           ready_timeout_s: float = defaults.JOIN_TIMEOUT_S, force: bool = False,
           verbose: int = 0) -> LaunchOutcome:
    """Run one mission on the inventory's hosts; never leaves a process of it running."""
    t0 = time.monotonic()
    spec = replace(inv.spec, mission=mission, timeout_s=timeout_s,
                   join_timeout_s=ready_timeout_s, force=force,
                   verbose=verbose).with_mission()
    # The fleet's check of `qlacs run`; the mine only if it is readable here (it may be on
    # the coordinator's host only), the memory not at all (the robots run elsewhere).
    here = spec.mine.strip().casefold() in BUILTIN_MINES or Path(spec.mine).is_file()
    spec.check_fleet(len(load_mine(spec.mine, skip_unreachable=spec.skip_unreachable).rooms)
                     if here else None, None)
    if shutil.which("ssh") is None:
        raise ConfigError("qlacs launch needs the OpenSSH client (ssh) on this machine")
    mission = spec.mission
    run_dir = run_dir or Path("qlacs-runs") / mission
    report_path = run_dir / "report.json"
    identity = Identity(spec.secure, "operator") if spec.secure is not None else None
    if identity is not None:
        identity.check()
    rl = RemoteLauncher(inv, mission, run_dir)
    outcome = LaunchOutcome(code=1, report=None, report_path=report_path, run_dir=run_dir,
                            mission=mission, wall_time_s=0.0)
    rdvs = inv.rendezvous_all()
    remote_report = "report.json"  # in the coordinator's remote directory
    session = progress = None
    report_msg: list[dict] = []
    try:
        sites = inv.sites or (inv.roles["rendezvous"],)
        emit(f"mission {mission}: {len(inv.robots)} robot(s) on {len(inv.hosts)} host(s) from "
             f"{inv.source}; rendezvous {', '.join(rdvs)} on {', '.join(sites)}; logs in "
             f"{rl.logs}")
        procs = commands(inv, spec, remote_report)
        if spec.secure is not None:
            _send_certs(rl, spec, procs)
            emit("certificates: each host got only its own processes' keys")
        for name, (host, role, module, args) in procs.items():
            if role == "rendezvous":
                _wait_ready(rl.start(name, host, module, args), ready_timeout_s, stop)
        emit(f"rendezvous ready on {', '.join(sites)}")
        session = open_session(BusSettings(mode="client", connect=tuple(rdvs), listen=(),
                                           lease_ms=spec.lease(), identity=identity))
        keys = Keys(mission)
        progress = Progress(keys, session, emit)
        reports = Inbox(session)
        reports.subscribe(keys.report, "report")
        for name, (host, role, module, args) in procs.items():
            if role != "rendezvous":
                rl.start(name, host, module, args)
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
        quick = outcome.problem == "interrupted"  # Ctrl-C: back within 3 s, as qlacs run
        outcome.exit_codes = rl.close(INTERRUPT_GRACE_S if quick else 5.0)
        outcome.left_running = rl.sweep(1.5 if quick else 30.0)
        if progress is not None:
            progress.close()
        if session is not None:
            close_session(session, 0.5 if quick else 3.0)
    report = report_msg[0] if report_msg else None
    if report is None and outcome.problem != "interrupted":
        raw = rl.fetch(inv.roles["coordinator"], f"{rl.remote_dir()}/{remote_report}")
        report = parse_report(raw)
    if outcome.problem == "interrupted":
        report = interrupted_report(report, mission, spec.mine)
    if report is not None:
        report["launcher"] = {"inventory": inv.source, "hosts": {
            n: {"host": c.host.name, "ssh": c.host.ssh} for n, c in rl.children.items()},
            "exit_codes": outcome.exit_codes, "left_running": outcome.left_running,
            "wall_time_s": round(time.monotonic() - t0, 3), "time_scale": spec.time_scale,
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


