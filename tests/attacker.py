"""The attack harness (tests only, not shipped): a Zenoh session opened with one process's
stolen credentials (its certificate and key, from the mission's own security directory), as a
robot lost in the mine or a compromised host would open it, publishing only where the access
rules let that name publish. Used by tests/test_attacks.py against real `--secure` missions."""

from __future__ import annotations

import threading
import time
from pathlib import Path

import msgpack
import zenoh
from conftest import wait_for

from qlacs_kernel import protocol as p
from qlacs_kernel.io.bus import BusSettings, close_session, open_session
from qlacs_kernel.io.security import Identity
from qlacs_kernel.io.signing import boot_nonce, process_auth
from qlacs_kernel.keys import Keys


class Stolen:
    """A session as `name`, connected to a mission's rendezvous. It signs with the stolen key,
    so its envelopes are `name`'s by every signature check; one stamped as another sender
    carries `name`'s signature, which is all the stolen key can give it."""

    def __init__(self, certs: Path, name: str, endpoint: str, mission: str) -> None:
        self.name = name
        self.keys = Keys(mission)
        self.session = open_session(BusSettings(connect=(endpoint,), listen=("tls/127.0.0.1:0",),
                                                identity=Identity(certs, name)))
        self._identity = Identity(certs, name)
        self._auth = None
        self._encoders: dict[str, p.Encoder] = {}
        self._stop = threading.Event()
        self._threads: list[threading.Thread] = []
        self.sent = 0

    def links(self) -> int:
        info = self.session.info
        return len(list(info.peers_zid())) + len(list(info.routers_zid()))

    def wait_links(self, n: int, timeout: float = 15.0) -> None:
        wait_for(lambda: self.links() >= n, timeout, lambda: f"{self.name}'s links "
                 f"({self.links()} of {n})")

    def wait_plan(self, timeout: float = 60.0) -> p.Plan:
        """The mission's first plan, asked of the coordinator's queryable until it has one
        (the stolen name may read every key)."""
        def asked() -> p.Plan | None:
            for reply in self.session.get(self.keys.plan, timeout=1.0):
                if reply.ok is not None:
                    return p.decode(reply.ok.payload.to_bytes(), expect=p.Plan).msg
            return None

        return wait_for(asked, timeout, "the mission's plan", every=0.02)

    def encode(self, msg: p.Message, key: str, sender: str | None = None) -> bytes:
        """`msg` for `key` (what the signature covers), stamped as `sender`."""
        if self._auth is None:  # its incarnation: the attack's start, after the robot's own
            self._auth = process_auth(self.keys.mission, self._identity, boot_nonce())
        who = sender or self.name
        return self._encoders.setdefault(who, self._auth.encoder(who)).encode(msg, key=key)

    def put(self, key: str, payload: bytes) -> None:
        self.session.put(key, payload, congestion_control=zenoh.CongestionControl.BLOCK)
        self.sent += 1

    def flood(self, key: str, payload: bytes, per_s: float) -> None:
        """Put `payload` on `key` `per_s` times a second, from a thread, until `close`."""
        def run() -> None:
            period, t = 1.0 / per_s, time.monotonic()
            while not self._stop.is_set():
                self.put(key, payload)
                t += period
                self._stop.wait(max(0.0, t - time.monotonic()))

        thread = threading.Thread(target=run, name=f"flood {key}", daemon=True)
        thread.start()
        self._threads.append(thread)

    def close(self) -> None:
        self._stop.set()
        for t in self._threads:
            t.join(timeout=5)
        close_session(self.session)


def junk_state(robot: str, size: int) -> bytes:
    """A message of about `size` bytes on a robot's state key that costs a receiver a whole
    msgpack decode (a well-formed envelope, a body of the wrong shape): the flood of issue 17
    without a forged claim in it."""
    body = {"robot": robot, "pad": [0.5] * (size // 9)}
    return msgpack.packb({"v": 1, "t": "robot.state", "from": robot, "seq": 1,
                          "ts": time.time(), "b": body})
