"""What signing and checking envelopes costs (`qlacs_kernel.auth`), per message and per 2EE
mission: ``python -m deploy.bench_auth CERTS_DIR`` (a directory `qlacs certs init DIR` made).

Per message: encoding and signing one `RoomInspected`, and decoding, checking its signature and
its sequence number, for a plain mission, the simulator's keyed hash and ECDSA P-256 with the
certificates. Per mission: how many envelopes a simulated 2EE mission signs and checks (the
same cores, counted), times the ECDSA figures."""

from __future__ import annotations

import sys
import timeit
from pathlib import Path

from qlacs_kernel import auth
from qlacs_kernel import protocol as p
from qlacs_kernel.io.security import Identity
from qlacs_kernel.io.signing import process_auth
from qlacs_kernel.keys import Keys

N = 2000
RESULT = p.RoomInspected(robot="R1", room="E", epoch=1, step=2, cost=1.5, verdict="unsafe",
                         reasons=["methane CH4 2 % >= 1.5 % (unsafe)"],
                         readings={"ch4": 2.0, "o2": 20.9}, q=50.0)


def per_message(tx: auth.Auth, rx: auth.Auth) -> tuple[float, float, int]:
    """Seconds to encode and sign, seconds to open (decode, check, window), bytes."""
    key = Keys("m").robot_event("R1")
    enc = tx.encoder("R1")
    t_sign = timeit.timeit(lambda: enc.encode(RESULT, 0.0, key), number=N) / N
    sent = iter([enc.encode(RESULT, 0.0, key) for _ in range(N)])
    t_open = timeit.timeit(lambda: rx.open(key, next(sent)), number=N) / N
    return t_sign, t_open, len(enc.encode(RESULT, 0.0, key))


def per_mission(robots: int) -> tuple[int, int]:
    """Signatures made and checked in one simulated 2EE mission of `robots` robots."""
    from deploy.sim.mission import SimSpec, simulate
    from qlacs_kernel.mine_io import load_mine

    n = {"sign": 0, "verify": 0}
    sign, verify = auth.KeyedHash.sign, auth.HashKeyring.verify

    def counted_sign(self, data):
        n["sign"] += 1
        return sign(self, data)

    def counted_verify(self, who, data, sig):
        n["verify"] += 1
        return verify(self, who, data, sig)

    auth.KeyedHash.sign, auth.HashKeyring.verify = counted_sign, counted_verify
    try:
        simulate(SimSpec(mine=load_mine("2ee"), robots=robots), [], seed=1)
    finally:
        auth.KeyedHash.sign, auth.HashKeyring.verify = sign, verify
    return n["sign"], n["verify"]


def main(certs: Path) -> None:
    ring = auth.HashKeyring(1)
    rows = {
        "plain": (auth.Auth("m"), auth.Auth("m")),
        "keyed hash (sim)": (auth.Auth("m", ring.signer("R1"), ring),
                             auth.Auth("m", ring.signer("coordinator"), ring)),
        "ECDSA P-256 (--secure)": (process_auth("m", Identity(certs, "R1"), 1),
                                   process_auth("m", Identity(certs, "coordinator"), 1)),
    }
    ecdsa = (0.0, 0.0)
    for name, (tx, rx) in rows.items():
        t_sign, t_open, size = per_message(tx, rx)
        print(f"{name:24} encode+sign {t_sign * 1e6:6.1f} us   open {t_open * 1e6:6.1f} us   "
              f"{size} bytes")
        ecdsa = (t_sign, t_open)
    plain = per_message(auth.Auth("m"), auth.Auth("m"))
    for robots in (2, 4):
        signs, checks = per_mission(robots)
        extra = signs * (ecdsa[0] - plain[0]) + checks * (ecdsa[1] - plain[1])
        print(f"2EE, {robots} robots: {signs} envelopes signed, {checks} checked: "
              f"{extra * 1e3:.0f} ms of CPU more than plain, over all processes")


if __name__ == "__main__":
    main(Path(sys.argv[1]))
