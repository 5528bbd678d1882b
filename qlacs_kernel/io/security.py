"""The `--secure` profile: mutual TLS and access control for every session, and the checks of
a security directory's files.

A security directory (made by `qlacs certs init DIR`, or one host's part of it by `qlacs certs
export`) holds a development CA's certificate, the public certificate of every process name,
the private key of the names that run on this host, and `fleet.json`, the list of names.
Every process of a secure mission opens its session with:

- mutual TLS on every link, plain TCP refused (`transport/link/protocols: ["tls"]`): a process
  without a certificate from this CA cannot open a link. No user/password: in a mesh every
  process listens, so every host would hold every password (Zenoh's dictionary is plain text),
  and a password kept beside the key it would second is stolen with it (docs/security.md);
- access control (ACL) on what it receives, by the certificate's common name: a robot may only
  publish, serve and hold tokens under its own keys, only the coordinator publishes plans,
  acks, the report and aborts, only the sensors serve readings, the rendezvous only the faults
  and the clock it publishes itself. Every process enforces it on what arrives over each of
  its links, so a forged message is dropped by every process it reaches, and each drop is
  counted there (`AccessWatch`, from Zenoh's own log).

Names: `rendezvous` (`qlacs run`'s session, `qlacs router`), `relay` (the rendezvous of the
routed topology, whose robots are its clients: it forwards everyone's messages, so it may put
on every key), `coordinator`, `sensors`, `operator` (the console commands: status, fault),
and one per robot id.

Permissions are checked as ssh checks its keys: a directory or a private key others may
write, or a private key others may read, is refused before any session opens.
"""

from __future__ import annotations

import fcntl
import json
import logging
import os
import re
import stat
import sys
import threading
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from qlacs_kernel.errors import ConfigError
from qlacs_kernel.keys import check_id

log = logging.getLogger(__name__)

CA_CERT = "ca.pem"
CA_KEY = "ca.key"  # stays with whoever issues certificates; no process reads it
FLEET = "fleet.json"
SERVICES = ("rendezvous", "relay", "coordinator", "sensors", "operator")
#: Zenoh's log target for access-control decisions, which `AccessWatch` reads.
ACL_LOG_TARGET = "zenoh::net::routing::interceptor::access_control"

_ALL_MESSAGES = ["put", "delete", "declare_subscriber", "query", "reply", "declare_queryable",
                 "liveliness_token", "liveliness_query", "declare_liveliness_subscriber"]
_READ = ["declare_subscriber", "query", "liveliness_query", "declare_liveliness_subscriber"]
_PUBLISH = ["put", "delete"]
_SERVE = ["declare_queryable", "reply"]


def cert_path(directory: Path, name: str) -> Path:
    return directory / f"{name}.pem"


def key_path(directory: Path, name: str) -> Path:
    return directory / f"{name}.key"


@dataclass(frozen=True, slots=True)
class Identity:
    """Who a process is in a secure mission: its name and the security directory."""

    directory: Path
    name: str

    def files(self) -> dict[str, Path]:
        return {"CA certificate": self.directory / CA_CERT,
                "certificate": cert_path(self.directory, self.name),
                "private key": key_path(self.directory, self.name),
                "fleet list": self.directory / FLEET}

    def check(self) -> None:
        """Raise ConfigError naming the first missing file (and how to make it), or the first
        file whose permissions let others change it or read the key."""
        if not self.directory.is_dir():
            raise ConfigError(f"--secure {self.directory}: no such directory (make one with "
                              f"qlacs certs init {self.directory})")
        for what, path in self.files().items():
            if not path.is_file():
                hint = (f"qlacs certs init {self.directory} --name {self.name}"
                        if what in ("certificate", "private key")
                        else f"qlacs certs init {self.directory}")
                raise ConfigError(f"--secure {self.directory}: {what} {path.name} for "
                                  f"{self.name!r} is missing (make it with: {hint})")
        check_permissions(self.directory, [p for w, p in self.files().items()
                                           if w != "private key"],
                          [key_path(self.directory, self.name)])

    def settings(self) -> list[tuple[str, Any]]:
        """The Zenoh settings for this process (to insert into its config)."""
        self.check()
        names = read_fleet(self.directory)
        files = self.files()
        ca, cert, key = (str(files[k].resolve()) for k in
                         ("CA certificate", "certificate", "private key"))
        return [
            ("transport/link/protocols", ["tls"]),
            ("transport/link/tls/root_ca_certificate", ca),
            ("transport/link/tls/listen_certificate", cert),
            ("transport/link/tls/listen_private_key", key),
            ("transport/link/tls/connect_certificate", cert),
            ("transport/link/tls/connect_private_key", key),
            ("transport/link/tls/enable_mtls", True),
            # Hosts are addressed by IP and move; identity is the CA-signed common name, which
            # the access control below checks, not the address a certificate was made for.
            ("transport/link/tls/verify_name_on_connect", False),
            # Two peers that learn of each other both connect; only the peer with the greater
            # id does, so there is one link per pair (with user/password on, Zenoh 1.10
            # refused the second link of a pair, eclipse-zenoh/zenoh#2577, and at times
            # neither survived; one link per pair is kept without it).
            ("scouting/gossip/autoconnect_strategy",
             {"peer": {"to_router": "always", "to_peer": "greater-zid"}}),
            ("access_control", acl(names)),
        ]


def check_permissions(directory: Path, public: list[Path], keys: list[Path]) -> None:
    """Refuse (ConfigError) a directory or file others may write, or a key others may read."""
    for path in (directory, *public, *keys):
        mode = stat.S_IMODE(path.stat().st_mode)
        if mode & 0o022:
            what = "directory" if path == directory else "file"
            raise ConfigError(f"--secure {directory}: {what} {path} is writable by others "
                              f"(mode {mode:04o}): chmod go-w {path}")
    for key in keys:
        mode = stat.S_IMODE(key.stat().st_mode)
        if mode & 0o077:
            raise ConfigError(f"--secure {directory}: private key {key} is open to others "
                              f"(mode {mode:04o}): chmod 600 {key}")


def read_fleet(directory: Path) -> list[str]:
    """The names of `fleet.json` (every process the ACL knows), checked."""
    path = directory / FLEET
    try:
        names = json.loads(path.read_text())["names"]
    except (OSError, ValueError, KeyError, TypeError) as exc:
        raise ConfigError(f"{path}: not a fleet list written by qlacs certs init ({exc})") from None
    if not isinstance(names, list) or not all(isinstance(n, str) for n in names):
        raise ConfigError(f"{path}: 'names' must be a list of names")
    for name in names:
        check_id(name, f"{path}: name")
    return names


def check_name(name: str) -> str:
    """A process name usable as a certificate name and a robot id."""
    return check_id(name, "certificate name")


def _rule(rid: str, messages: list[str], keys: list[str]) -> dict[str, Any]:
    return {"id": rid, "messages": messages, "flows": ["ingress"], "permission": "allow",
            "key_exprs": keys}


def acl(names: list[str]) -> dict[str, Any]:
    """The access control every process enforces on what it receives (see the module doc).

    Rules are by certificate common name, so they hold whichever host a process runs on, and
    are the same in every process. Keys have the mission as a wildcard: a certificate is for a
    process name, not one mission."""
    m = "qlacs/*"
    rules = [
        _rule("read", _READ, ["qlacs/**"]),
        # What a process sends is checked by whoever receives it: egress is open.
        {"id": "send", "messages": _ALL_MESSAGES, "flows": ["egress"], "permission": "allow",
         "key_exprs": ["**"]},
        _rule("everything", _ALL_MESSAGES, ["qlacs/**"]),
        _rule("coordinator-publish", _PUBLISH, [f"{m}/plan", f"{m}/ack/*", f"{m}/control",
                                                f"{m}/report"]),
        _rule("coordinator-serve", _SERVE, [f"{m}/plan", f"{m}/snapshot"]),
        _rule("coordinator-token", ["liveliness_token"], [f"{m}/alive/coordinator/*"]),
        _rule("sensors-serve", _SERVE, [f"{m}/sensor/*/*"]),
        _rule("sensors-token", ["liveliness_token"], [f"{m}/alive/sensors/*"]),
        _rule("operator-faults", _PUBLISH, [f"{m}/fault/**"]),
        # What `qlacs run`'s own session publishes: the faults it injects, the simulated clock.
        _rule("rendezvous-publish", _PUBLISH, [f"{m}/fault/**", f"{m}/clock/tick"]),
    ]
    # One subject per certificate name, so each message a process receives is judged by
    # exactly one subject: Zenoh then logs one decision per message, which `AccessWatch`
    # counts (with overlapping subjects it logs one line per subject tried).
    own = {"rendezvous": ["rendezvous-publish"], "relay": ["everything"],
           "coordinator": ["coordinator-publish", "coordinator-serve", "coordinator-token"],
           "sensors": ["sensors-serve", "sensors-token"], "operator": ["operator-faults"]}
    for name in names:
        if name in SERVICES:
            continue
        mine = [f"{m}/robot/{name}/*", f"{m}/clock/wait/{name}"]
        rules += [_rule(f"robot-{name}-publish", _PUBLISH, mine),
                  _rule(f"robot-{name}-serve", _SERVE, [f"{m}/robot/{name}/plan"]),
                  _rule(f"robot-{name}-token", ["liveliness_token"],
                        [f"{m}/alive/robot/{name}"])]
        own[name] = [f"robot-{name}-publish", f"robot-{name}-serve", f"robot-{name}-token"]
    subjects = [{"id": name, "cert_common_names": [name]} for name in own]
    policies = [{"id": name, "subjects": [name], "rules": ["read", "send", *rules_of]}
                for name, rules_of in own.items()]
    return {"enabled": True, "default_permission": "deny", "rules": rules,
            "subjects": subjects, "policies": policies}


_DECISION = re.compile(r"CertCommonName\((?P<cn>[^)]*)\).*? is (?P<verdict>un)?authorized to "
                       r"(?P<action>.+?) \((?P<flow>ingress|egress)\) on (?P<key>\S+)")
_FILL = re.compile(r"ACL \((?P<flow>ingress|egress)\): caching permissions for `(?P<key>[^`]*)`")
_THREAD = re.compile(r"ThreadId\(\d+\)")
_ANSI = re.compile(r"\x1b\[[0-9;]*m")
#: A pipe this large holds thousands of log lines: Zenoh's threads, which write them, never
#: wait on the Python thread that reads them (see ZENOH.md: a blocked Rust thread is a lease
#: that runs out).
PIPE_BYTES = 1 << 20


class AccessWatch:
    """Counts the messages Zenoh's access control refused in this process, from Zenoh's log.

    Zenoh logs each decision at trace level and has no counter Python can read. Its log goes
    to the process's standard output (file descriptor 1), so fd 1 becomes a pipe: a thread
    reads it, counts the refusals (one line per refused message: see `acl`), logs the first
    refusal of each kind, drops the decisions that allowed a message, and passes everything
    else on to the real standard output (or drops it: `passthrough` False, for console
    commands, whose output is for the user). Python's `sys.stdout` keeps writing to the
    real standard output."""

    _started: AccessWatch | None = None

    def __init__(self, passthrough: bool) -> None:
        self.passthrough = passthrough
        self.refused: dict[str, int] = {}
        self._lock = threading.Lock()
        self._filling: dict[str, tuple[str, str]] = {}  # thread -> (flow, key) being cached
        sys.stdout.flush()
        self._real = os.dup(1)
        read, write = os.pipe()
        try:
            fcntl.fcntl(write, getattr(fcntl, "F_SETPIPE_SZ", 1031), PIPE_BYTES)
        except OSError:  # not Linux, or above the system's limit: the default size
            pass
        os.dup2(write, 1)
        os.close(write)
        sys.stdout = os.fdopen(os.dup(self._real), "w", buffering=1)
        self._thread = threading.Thread(target=self._pump, args=(read,), name="access watch",
                                        daemon=True)
        self._thread.start()

    @classmethod
    def start(cls, passthrough: bool) -> AccessWatch:
        """Start watching (once per process); Zenoh's log must be initialised after this."""
        if cls._started is None:
            cls._started = cls(passthrough)
        return cls._started

    @classmethod
    def counts(cls) -> dict[str, int]:
        """Refused messages per kind of message ("access-denied put", ...); empty if off."""
        watch = cls._started
        if watch is None:
            return {}
        with watch._lock:
            return dict(watch.refused)

    def _pump(self, fd: int) -> None:
        with os.fdopen(fd, "rb", buffering=0) as pipe:
            pending = b""
            while chunk := pipe.read(65536):
                pending += chunk
                *lines, pending = pending.split(b"\n")
                out = [line for line in lines if self._keep(line)]
                if out and self.passthrough:
                    os.write(self._real, b"\n".join(out) + b"\n")

    def _keep(self, raw: bytes) -> bool:
        line = _ANSI.sub("", raw.decode(errors="replace"))
        if "access_control" not in line:
            return True
        thread = _THREAD.search(line)
        tid = thread[0] if thread else ""
        fill = _FILL.search(line)
        if fill is not None:
            # What follows on this thread is the cache being filled for one key: Zenoh
            # judges every kind of message on it once, whether or not one was sent.
            self._filling[tid] = (fill["flow"], fill["key"])
            return False
        m = _DECISION.search(line)
        if m is None:
            self._filling.pop(tid, None)
            return "TRACE" not in line
        if self._filling.get(tid) == (m["flow"], m["key"]) and "Using cached" not in line:
            return False
        self._filling.pop(tid, None)
        if not m["verdict"] or m["flow"] != "ingress":
            return False
        kind = f"access-denied {m['action'].lower()}"
        with self._lock:
            n = self.refused.get(kind, 0) + 1
            self.refused[kind] = n
        if n == 1:
            log.warning("access control refused a %s on %s from %s (further refusals of this "
                        "kind are counted, not logged)", m["action"].lower(), m["key"], m["cn"])
        return True
