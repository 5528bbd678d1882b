"""`qlacs launch --inventory hosts.toml` over SSH: OpenSSH's sshd in each network namespace
(a "host"), the launcher on a host of its own, a key that logs in without a prompt."""

from __future__ import annotations

import json
import os
import shutil
import signal
import subprocess
import sys
import time
import uuid
from pathlib import Path

import pytest
from conftest import wait_for
from netns import Hosts, available

pytestmark = pytest.mark.processes

SSHD = shutil.which("sshd") or "/usr/sbin/sshd"
_WHY = available() or (None if Path(SSHD).exists() else
                       "OpenSSH's sshd is not installed (apt-get install openssh-server)")


def _cmdline(pid: int) -> str:
    try:
        return Path(f"/proc/{pid}/cmdline").read_bytes().replace(b"\0", b" ").decode()
    except OSError:
        return ""


def _ours(h: Hosts) -> list[str]:
    """What runs in the namespaces besides the sshd daemons themselves."""
    return [c for c in map(_cmdline, h.running()) if c and not _is_sshd(c)]


def _is_sshd(cmdline: str) -> bool:
    """The daemon, whose title reads "sshd: /usr/sbin/sshd -D ... [listener]"."""
    return cmdline.startswith(SSHD) or (cmdline.startswith(f"sshd: {SSHD}")
                                        and "[listener]" in cmdline)


@pytest.fixture
def ssh_hosts(tmp_path):
    """Hosts op (the launcher's), rdv, surface, a, b; sshd on all but op; the inventory."""
    if _WHY is not None:
        pytest.skip(_WHY)
    os.makedirs("/run/sshd", mode=0o755, exist_ok=True)  # sshd's privilege separation dir
    h = Hosts(["op", "rdv", "surface", "a", "b"], tmp_path)
    try:
        key = tmp_path / "id_ed25519"
        for path in (key, tmp_path / "host_key"):
            subprocess.run(["ssh-keygen", "-q", "-t", "ed25519", "-N", "", "-f", str(path)],
                           check=True)
        (tmp_path / "authorized_keys").write_text((tmp_path / "id_ed25519.pub").read_text())
        for name in ("rdv", "surface", "a", "b"):
            conf = tmp_path / f"sshd_{name}.conf"
            conf.write_text("\n".join([
                f"ListenAddress {h.addr[name]}", f"HostKey {tmp_path / 'host_key'}",
                f"AuthorizedKeysFile {tmp_path / 'authorized_keys'}",
                "PermitRootLogin prohibit-password", "PasswordAuthentication no",
                "KbdInteractiveAuthentication no", "UsePAM no", "StrictModes no",
                "PidFile none", "LogLevel INFO", ""]))
            h.command(name, f"sshd-{name}", SSHD, "-D", "-e", "-f", str(conf))
        for name in ("rdv", "surface", "a", "b"):
            wait_for(lambda n=name: "Server listening" in (
                tmp_path / f"sshd-{n}.log").read_text(), 10, f"sshd on {name}")
        hosts = "\n".join(
            f'[hosts.{n}]\nssh = "root@{h.addr[n]}"\naddress = "{h.addr[n]}"\n'
            f'python = "{sys.executable}"\n' for n in ("rdv", "surface", "a", "b"))
        inventory = tmp_path / "hosts.toml"
        inventory.write_text(f'''[mission]
mine = "2ee"
time_scale = 0.3
lease_ms = 1000
workdir = "{tmp_path / 'remote'}"

[ssh]
options = ["-i", "{key}", "-o", "StrictHostKeyChecking=no",
           "-o", "UserKnownHostsFile=/dev/null", "-o", "LogLevel=ERROR"]

{hosts}
[roles]
rendezvous = "rdv"
coordinator = "surface"
sensors = "surface"

[robots]
R1 = "a"
R2 = "a"
R3 = {{ host = "b", entrance = "C" }}
''')
        yield h, inventory
    finally:
        left = h.close()
        assert not h.running()
        assert not [c for c in map(_cmdline, left) if c and not _is_sshd(c)]


def _launch(h: Hosts, inventory: Path, tmp_path: Path, *extra: str):
    mission = f"t-{uuid.uuid4().hex[:10]}"
    proc = h.start("op", "launch", "-m", "deploy", "launch", "--inventory", str(inventory),
                   "--mission", mission, "--run-dir", str(tmp_path / "run"), *extra)
    return proc, mission, tmp_path / "launch.log"


@pytest.mark.parametrize("secure", [False, True], ids=["plain", "secure"])
def test_launch_over_ssh_runs_the_mission_to_its_report_and_leaves_nothing(ssh_hosts,
                                                                            tmp_path, secure):
    h, inventory = ssh_hosts
    if secure:  # every process on its host with mutual TLS and access control
        certs = tmp_path / "certs"
        out = subprocess.run([sys.executable, "-m", "deploy", "certs", "init", str(certs),
                              "--robots", "3"], capture_output=True, text=True)
        assert out.returncode == 0, out.stderr
        # and a rendezvous on two sites (each process connects to both)
        inventory.write_text(inventory.read_text().replace(
            "[mission]\n", f'[mission]\nsecure = "{certs}"\n').replace(
            'rendezvous = "rdv"', 'rendezvous = ["rdv", "surface"]'))
    proc, mission, log = _launch(h, inventory, tmp_path)
    assert proc.wait(timeout=180) == 0, log.read_text()
    r = json.loads((tmp_path / "run" / "report.json").read_text())
    assert r["mission"] == mission and r["complete"]
    assert r["duplicates"] == [] and r["missed"] == []
    assert all(len(v["inspected_by"]) == 1 for v in r["rooms"].values())
    assert {x["id"]: x["status"] for x in r["robots"]} == dict.fromkeys(["R1", "R2", "R3"],
                                                                        "shutdown")
    where = {name: v["ssh"] for name, v in r["launcher"]["hosts"].items()}
    assert where["R1"] == where["R2"] == f"root@{h.addr['a']}"  # as the inventory says
    assert where["R3"] == f"root@{h.addr['b']}" and where["rendezvous"] == f"root@{h.addr['rdv']}"
    assert set(r["launcher"]["exit_codes"]) == {"rendezvous", "coordinator", "sensors", "R1",
                                                "R2", "R3"} | (
        {"rendezvous-surface"} if secure else set())
    assert r["launcher"]["left_running"] == {}
    assert ("secure" in r["launcher"]) == secure
    if secure:
        assert "tls/" in log.read_text() and r["rejected_messages"]["total"] == 0
        # Each host had only its own processes' keys, and none is left there after the run.
        assert "each host got only its own processes' keys" in log.read_text()
        assert not list((tmp_path / "remote" / mission).glob("certs-*"))
    assert all(code == 0 for code in r["launcher"]["exit_codes"].values()), r["launcher"]
    text = log.read_text()
    assert "rendezvous ready on rdv" in text and "COMPLETE" in text and "Traceback" not in text
    for name in ("coordinator", "R3"):
        assert (tmp_path / "run" / "logs" / f"{name}.log").stat().st_size > 0
    wait_for(lambda: not _ours(h), 10, lambda: f"every remote process to end: {_ours(h)}")


def test_ctrl_c_during_a_launch_stops_every_remote_process(ssh_hosts, tmp_path):
    h, inventory = ssh_hosts
    inventory.write_text(inventory.read_text().replace("time_scale = 0.3", "time_scale = 5"))
    proc, mission, log = _launch(h, inventory, tmp_path)
    wait_for(lambda: "plan epoch 1" in log.read_text(), 90, "the plan")
    assert any(mission in c for c in _ours(h))  # the mission runs on the hosts
    t0 = time.monotonic()
    os.killpg(proc.pid, signal.SIGINT)
    assert proc.wait(timeout=60) == 130, log.read_text()
    took = time.monotonic() - t0
    assert "interrupted" in log.read_text()
    assert took < 3.0, f"{took:.2f} s"  # issue 14: Ctrl-C returns within 3 s, as qlacs run
    wait_for(lambda: not any(mission in c for c in _ours(h)), 10, "the remote processes to end")
