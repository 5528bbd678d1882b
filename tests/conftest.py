"""Shared test helpers: run the real `qlacs` command in a subprocess, with a unique mission id
and its own run directory, and make sure nothing it started is left running."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
import uuid
from dataclasses import dataclass
from pathlib import Path

import pytest

from deploy.launcher import free_port

REPO = Path(__file__).resolve().parents[1]
SHARED = REPO.parent / "shared"
SUBT = SHARED / "maps" / "subt"

needs_shared = pytest.mark.skipif(not SUBT.is_dir(), reason=f"{SUBT} not present")


def processes_mentioning(text: str) -> list[int]:
    """Pids of live processes whose command line contains `text` (our children carry the
    mission id or the rendezvous endpoint in their arguments)."""
    found = []
    for entry in Path("/proc").iterdir():
        if not entry.name.isdigit() or int(entry.name) == os.getpid():
            continue
        try:
            cmd = (entry / "cmdline").read_bytes().replace(b"\0", b" ").decode(errors="replace")
            state = (entry / "stat").read_text().split(") ")[-1][:1]
        except OSError:
            continue
        if text in cmd and state != "Z":
            found.append(int(entry.name))
    return found


def kill_all(text: str) -> None:
    for pid in processes_mentioning(text):
        try:
            os.kill(pid, signal.SIGKILL)
        except ProcessLookupError:
            pass


def stop_group(proc: subprocess.Popen, grace_s: float = 20.0) -> None:
    """Stop a process we started in its own group, and what it started: SIGTERM the group,
    wait up to `grace_s`, then SIGKILL; always reaped."""
    if proc.poll() is None:
        try:
            os.killpg(proc.pid, signal.SIGTERM)
            proc.wait(timeout=grace_s)
        except (ProcessLookupError, subprocess.TimeoutExpired):
            pass
    if proc.poll() is None:
        try:
            os.killpg(proc.pid, signal.SIGKILL)
        except ProcessLookupError:
            pass
        proc.wait()


def wait_for(condition, timeout: float, what, every: float = 0.05):
    """Poll `condition` until true; `what` (text, or a function giving it) names it."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        value = condition()
        if value:
            return value
        time.sleep(every)
    raise AssertionError(f"timed out after {timeout} s waiting for "
                         f"{what() if callable(what) else what}")


@dataclass
class Run:
    code: int
    stdout: str
    stderr: str
    report: dict | None
    mission: str
    run_dir: Path


class Qlacs:
    """Runs `python -m deploy ...` (the `qlacs` command) and cleans up after it."""

    def __init__(self, tmp_path: Path) -> None:
        self.tmp = tmp_path
        self.missions: list[str] = []

    def mission_id(self) -> str:
        m = f"t-{uuid.uuid4().hex[:10]}"
        self.missions.append(m)
        return m

    def cmd(self, *args: str) -> list[str]:
        return [sys.executable, "-m", "deploy", *args]

    def endpoint(self, scheme: str = "tcp") -> str:
        """A fresh rendezvous endpoint; the cleanup also kills anything that mentions it."""
        ep = f"{scheme}/127.0.0.1:{free_port()}"
        self.missions.append(ep)
        return ep

    def run(self, *args: str, timeout: float = 120.0, mission: str | None = None,
            listen: bool = True) -> Run:
        """`qlacs run --json ...` to the end; returns the parsed report."""
        mission = mission or self.mission_id()
        run_dir = self.tmp / mission
        argv = self.cmd("run", "--json", "--mission", mission, "--run-dir", str(run_dir), *args)
        if listen:
            argv += ["--listen", self.endpoint()]
        proc = subprocess.Popen(argv, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                                text=True, stdin=subprocess.DEVNULL, start_new_session=True)
        try:
            out, err = proc.communicate(timeout=timeout)
        except subprocess.TimeoutExpired:
            # As a user's Ctrl-C: the launcher stops what it started and deletes its network
            # namespaces (a SIGKILL left a router and six namespaces behind); then the group.
            proc.send_signal(signal.SIGINT)
            try:
                proc.communicate(timeout=60)
            except subprocess.TimeoutExpired:
                stop_group(proc)
            raise
        report = json.loads(out) if out.strip() else None
        return Run(proc.returncode, out, err, report, mission, run_dir)

    def call(self, *args: str, timeout: float = 60.0) -> subprocess.CompletedProcess:
        return subprocess.run(self.cmd(*args), capture_output=True, text=True, timeout=timeout,
                              stdin=subprocess.DEVNULL)

    def spawn(self, *args: str, log: Path) -> subprocess.Popen:
        out = open(log, "wb")
        proc = subprocess.Popen(self.cmd(*args), stdout=out, stderr=subprocess.STDOUT,
                                stdin=subprocess.DEVNULL, start_new_session=True)
        out.close()
        return proc

    def spawn_run(self, *args: str, log: Path | None = None, scheme: str = "tcp"
                  ) -> tuple[subprocess.Popen, str, str, Path]:
        """`qlacs run ARGS` in the background on a fresh mission id and rendezvous endpoint:
        (process, mission, endpoint, log)."""
        mission, endpoint = self.mission_id(), self.endpoint(scheme)
        log = log or self.tmp / "run.log"
        proc = self.spawn("run", *args, "--mission", mission, "--listen", endpoint,
                          "--run-dir", str(self.tmp / mission), log=log)
        return proc, mission, endpoint, log

    def cleanup(self) -> list[int]:
        """Kill and report whatever of ours is still running."""
        left = [pid for m in self.missions for pid in processes_mentioning(m)]
        for m in self.missions:
            kill_all(m)
        return left


@pytest.fixture
def dot_mine(tmp_path) -> Path:
    """A three-tile map in the SubT .dot format, which gives no coordinates (the shared SubT
    maps are not in every checkout)."""
    path = tmp_path / "three_tiles.dot"
    path.write_text('graph {\n  0 [label="0::base_station::BaseStation"];\n'
                    '  1 [label="1::tunnel_tile_1::tile_1"];\n'
                    '  2 [label="2::tunnel_tile_1::tile_2"];\n'
                    '  0 -- 1 [label=1];\n  1 -- 2 [label=1];\n}\n')
    return path


@pytest.fixture
def qlacs(tmp_path):
    q = Qlacs(tmp_path)
    yield q
    left = q.cleanup()
    assert not left, f"processes left running: {left}"



#: Process tests that do not measure time (they run on the simulated clock, read what a
#: mission left, or check a command's output): they may run beside anything.
_LOAD_PROOF = {"test_experiment.py", "test_history.py", "test_sim_parity.py",
               "test_status_live.py", "test_bench.py", "test_store.py"}


def pytest_collection_modifyitems(config, items):
    """Under pytest-xdist (`-n auto`, as CI runs), every test that starts processes and
    measures time (leases, detection latencies, real-time missions over Zenoh or SSH) runs on
    one worker, one at a time as before: two such missions at once on 2 cores would starve
    each other. The other tests, in-process or not timing-bound, spread over the workers."""
    for item in items:
        if (item.get_closest_marker("processes") is not None
                and item.path.name not in _LOAD_PROOF):
            item.add_marker(pytest.mark.xdist_group("processes"))
