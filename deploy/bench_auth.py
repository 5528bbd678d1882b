"""`qlacs bench auth`: what signing and checking envelopes costs (`qlacs_kernel.auth`), per
message and per 2EE mission (certificates from `--certs DIR`, or made for the run).

Per message: encoding and signing one `RoomInspected`, and decoding, checking its signature and
its sequence number, for a plain mission, the simulator's keyed hash and ECDSA P-256 with the
certificates. Per mission: how many envelopes a simulated 2EE mission signs and checks (the
same cores, counted), times the ECDSA figures."""

from __future__ import annotations

import tempfile
import timeit
from pathlib import Path
from typing import Annotated, Optional

import typer
from rich.console import Console
from rich.table import Table

from deploy.bench_options import OutOpt
from deploy.bench_results import TABLE_STYLE, consoles, finish, start
from qlacs_kernel import auth
from qlacs_kernel import protocol as p
from qlacs_kernel.errors import QlacsError
from qlacs_kernel.io.cli_options import fail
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


def bench_auth(
    certs: Annotated[Optional[Path], typer.Option(
        help="A directory `qlacs certs init DIR` made (default: one made for the run).")] = None,
    out: OutOpt = None,
) -> None:
    """What signed envelopes cost: encoding and signing one result, and opening it (decode,
    signature, replay window), plain, with the simulator's keyed hash and with ECDSA P-256;
    and how many envelopes a simulated 2EE mission signs and checks."""
    options = dict(locals())
    console, say = consoles()
    started = start()
    try:
        with tempfile.TemporaryDirectory() as tmp:
            if certs is None:
                from deploy.certs import init
                certs = Path(tmp) / "certs"
                init(certs, 1, [])
            ring = auth.HashKeyring(1)
            pairs = {
                "plain": (auth.Auth("m"), auth.Auth("m")),
                "keyed hash (sim)": (auth.Auth("m", ring.signer("R1"), ring),
                                     auth.Auth("m", ring.signer("coordinator"), ring)),
                "ECDSA P-256 (--secure)": (process_auth("m", Identity(certs, "R1"), 1),
                                           process_auth("m", Identity(certs, "coordinator"), 1)),
            }
            rows, cost = [], {}
            for name, (tx, rx) in pairs.items():
                say(f"per message: {name}")
                cost[name] = per_message(tx, rx)
                rows.append({"name": name, "robots": 1, "sign_us": cost[name][0] * 1e6,
                             "open_us": cost[name][1] * 1e6, "bytes": cost[name][2],
                             "errors": []})
    except QlacsError as err:
        raise fail(err) from None
    (es, eo, _), (ps, po, _) = cost["ECDSA P-256 (--secure)"], cost["plain"]
    for robots in (2, 4):
        say(f"2EE mission, {robots} robots")
        signs, checks = per_mission(robots)
        rows.append({"name": f"2EE mission, {robots} robots", "robots": robots,
                     "signed": signs, "checked": checks,
                     "ecdsa_extra_ms": (signs * (es - ps) + checks * (eo - po)) * 1e3,
                     "errors": []})
    show(console, rows, options)
    finish("auth", options, started, rows, out, console, {})


def show(console: Console, rows: list[dict], options: dict) -> None:
    table = Table(title="auth: signed envelopes", title_justify="left", **TABLE_STYLE)
    for head in ("row", "figure"):
        table.add_column(head, justify="left")
    for r in rows:
        if "sign_us" in r:
            figure = (f"encode+sign {r['sign_us']:.1f} us, open {r['open_us']:.1f} us, "
                      f"{r['bytes']} bytes")
        else:
            figure = (f"{r['signed']} signed, {r['checked']} checked: ECDSA adds "
                      f"{r['ecdsa_extra_ms']:.0f} ms of CPU over all processes")
        table.add_row(r["name"], figure)
    console.print(table)
