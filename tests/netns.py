"""Several "hosts" on this machine for tests: network namespaces on one bridge.

Each host is a namespace with one interface on a private /24 (a random 10.x.y.0 per test, so
parallel tests never meet); the bridge lives in a namespace of its own, so no address of the
machine itself is ever the target of traffic. `cut` and `heal` take a host's link down and up.
Everything started in a host is killed and every namespace deleted at `close()`.
Needs root and iproute2; `available()` says whether they are there.
"""

from __future__ import annotations

import os
import random
import shutil
import signal
import subprocess
import sys
import uuid
from pathlib import Path

from conftest import stop_group


def available() -> str | None:
    """Why namespaces cannot be used here, or None if they can."""
    if os.geteuid() != 0:
        return "network namespaces need root"
    if shutil.which("ip") is None:
        return "iproute2 (the ip command) is not installed"
    probe = f"qp{uuid.uuid4().hex[:8]}"
    made = subprocess.run(["ip", "netns", "add", probe], capture_output=True, text=True)
    if made.returncode != 0:
        return f"cannot create a network namespace: {made.stderr.strip()}"
    subprocess.run(["ip", "netns", "del", probe], capture_output=True)
    return None


def _ip(*args: str) -> None:
    subprocess.run(["ip", *args], check=True, capture_output=True, text=True)


class Hosts:
    """`Hosts(["rdv", "surface", "a", "b"])`: one namespace and address per name."""

    def __init__(self, names: list[str], logs: Path) -> None:
        self.tag = uuid.uuid4().hex[:6]
        self.logs = logs
        self.net = f"10.{random.randint(200, 249)}.{random.randint(0, 255)}"
        self.ns = {name: f"q{self.tag}{i}" for i, name in enumerate(names)}
        self.addr = {name: f"{self.net}.{i + 1}" for i, name in enumerate(names)}
        self.switch = f"q{self.tag}sw"
        self.procs: list[subprocess.Popen] = []
        self._made: list[str] = []
        try:
            self._build()
        except BaseException:
            self.close()
            raise

    def _build(self) -> None:
        _ip("netns", "add", self.switch)
        self._made.append(self.switch)
        _ip("-n", self.switch, "link", "add", "br0", "type", "bridge")
        _ip("-n", self.switch, "link", "set", "br0", "up")
        for name, ns in self.ns.items():
            _ip("netns", "add", ns)
            self._made.append(ns)
            port = self._port(name)
            _ip("link", "add", port, "type", "veth", "peer", "name", "eth0", "netns", ns)
            _ip("link", "set", port, "netns", self.switch)
            _ip("-n", self.switch, "link", "set", port, "master", "br0", "up")
            _ip("-n", ns, "addr", "add", f"{self.addr[name]}/24", "dev", "eth0")
            _ip("-n", ns, "link", "set", "eth0", "up")
            _ip("-n", ns, "link", "set", "lo", "up")

    def _port(self, name: str) -> str:
        return f"q{self.tag}p{list(self.ns).index(name)}"

    def endpoint(self, name: str, port: int | str = 0) -> str:
        return f"tcp/{self.addr[name]}:{port}"

    def start(self, host: str, label: str, *args: str) -> subprocess.Popen:
        """`python ARGS` in `host`'s namespace, its output in logs/LABEL.log."""
        return self.command(host, label, sys.executable, *args)

    def command(self, host: str, label: str, *argv: str) -> subprocess.Popen:
        """Any command in `host`'s namespace, its output in logs/LABEL.log."""
        log = open(self.logs / f"{label}.log", "wb")
        proc = subprocess.Popen(["ip", "netns", "exec", self.ns[host], *argv],
                                stdout=log, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL,
                                start_new_session=True)
        log.close()
        self.procs.append(proc)
        return proc

    def cut(self, host: str) -> None:
        """The host's link goes down (at the switch: the host itself does not notice)."""
        _ip("-n", self.switch, "link", "set", self._port(host), "down")

    def heal(self, host: str) -> None:
        _ip("-n", self.switch, "link", "set", self._port(host), "up")

    def running(self) -> list[int]:
        """Pids still running in any of our namespaces."""
        pids: list[int] = []
        for ns in self._made:
            out = subprocess.run(["ip", "netns", "pids", ns], capture_output=True, text=True)
            pids += [int(x) for x in out.stdout.split()]
        return pids

    def close(self) -> list[int]:
        """Stop everything (SIGTERM, then SIGKILL) and delete the namespaces; returns the pids
        that were still running when it was called."""
        left = self.running()
        for proc in self.procs:
            stop_group(proc, grace_s=5)
        for pid in self.running():  # anything that left our process groups
            try:
                os.kill(pid, signal.SIGKILL)
            except ProcessLookupError:
                pass
        for ns in reversed(self._made):
            subprocess.run(["ip", "netns", "del", ns], capture_output=True)
        self._made.clear()
        return left
