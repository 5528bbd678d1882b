"""The bus tools of `qlacs`: `status` (watch a running mission), `fault` (inject one fault into
it) and `router` (a rendezvous of its own)."""

from __future__ import annotations

import json
import sys
from pathlib import Path
from typing import Annotated, Optional

import typer

from deploy import consoles, injector, router, status
from deploy.entry_view import live_entry
from qlacs_kernel import defaults
from qlacs_kernel.errors import ConfigError, QlacsError
from qlacs_kernel.io.bus import BusSettings, StopFlag, close_session, open_session
from qlacs_kernel.io.cli_options import (
    Connect,
    LeaseMs,
    Listen,
    Mission,
    Secure,
    Verbose,
    ZenohConfig,
    bus_settings,
    die_with_launcher,
    exit_with,
    fail,
    setup_logging,
)
from qlacs_kernel.io.security import Identity
from qlacs_kernel.io.signing import boot_nonce, process_auth
from qlacs_kernel.keys import Keys, check_id


def status_cmd(
    connect: Annotated[list[str], typer.Option(
        "--connect", "-c", metavar="ENDPOINT", help="Endpoint of the "
                                               "mission's rendezvous, e.g. tcp/127.0.0.1:7447.")],
    mission: Annotated[str, typer.Option("--mission", "-m", help="Mission id.")],
    once: Annotated[bool, typer.Option("--once", help="Print one snapshot and exit.")] = False,
    as_json: Annotated[bool, typer.Option("--json", help="With --once: the snapshot as JSON.")
                       ] = False,
    listen: Listen = None,
    lease_ms: LeaseMs = defaults.LEASE_MS,
    zenoh_config: ZenohConfig = None,
    secure: Secure = None,
) -> None:
    """Watch a running mission (read-only): robots and rooms, live or --once.

    Live: header, progress, robots, rooms and the last events, redrawn as they change; it
    ends when the mission does (exit 0), or on Ctrl-C (exit 0)."""
    # Live: Ctrl-C is a clean stop from the start (no traceback while the session opens).
    stop = None if once else StopFlag().install()
    setup_logging(0, "qlacs", secure=secure is not None)
    try:
        keys = Keys(check_id(mission, "mission id"))
        session = open_session(bus_settings(connect, listen, lease_ms, zenoh_config,
                                            secure=secure))
    except QlacsError as err:
        raise fail(err) from None
    console = consoles.console()
    try:
        if once:
            identity = Identity(secure.resolve(), "operator") if secure else None
            snap = status.fetch_snapshot(session, keys, timeout=3.0, auth=process_auth(
                keys.mission, identity, boot_nonce()))
            if snap is None:
                raise fail(ConfigError(f"no coordinator of mission {mission} answered at "
                                       f"{', '.join(connect)}: {_running_hint(secure)}"), 1)
            if as_json:
                entry = live_entry(snap)  # what status decides, as the report says it
                snap |= {"entry_decision": entry["decision"], "entry": entry}
                sys.stdout.write(json.dumps(snap, indent=2) + "\n")
            else:
                console.print(status.view(snap))
            return
        identity = Identity(secure.resolve(), "operator") if secure else None
        code = status.live(session, keys, console, stop or StopFlag().install(),
                           auth=process_auth(keys.mission, identity, boot_nonce()))
        if code:
            raise fail(ConfigError(f"no coordinator of mission {mission} answered at "
                                   f"{', '.join(connect)}: {_running_hint(secure)}"), 1)
    finally:
        close_session(session)


def _running_hint(secure: Path | None) -> str:
    return "is the mission running?" + ("" if secure else " (a mission run with --secure "
                                        "needs --secure DIR and its tls/ endpoint)")


def fault_cmd(
    spec: Annotated[str, typer.Argument(metavar="SPEC", help="The fault, e.g. kill:R2, "
                                        "pause:R3:for=2, drop:R2:for=2, sensor:E:tg:nan or "
                                        "robot-sensor:R2:tg:low:factor=0.1.")],
    mission: Mission,
    connect: Connect = None,
    listen: Listen = None,
    lease_ms: LeaseMs = defaults.LEASE_MS,
    zenoh_config: ZenohConfig = None,
    secure: Secure = None,
) -> None:
    """Inject one fault into a running mission (grammar as `qlacs run --fault`).

    kill and pause signal a robot running on this host; drop, delay and sensor faults, and a
    kill of the coordinator or the sensors, are sent over the bus. at=S waits S seconds first.
    """
    console = consoles.console()
    try:
        if not connect:
            raise ConfigError("give --connect ENDPOINT: the mission's rendezvous, e.g. "
                              "tcp/127.0.0.1:7447")
        keys = Keys(check_id(mission, "mission id"))
        setup_logging(0, "qlacs", secure=secure is not None)
        session = open_session(bus_settings(connect, listen, lease_ms, zenoh_config,
                                            secure=secure))
    except QlacsError as err:
        raise fail(err) from None
    try:
        identity = Identity(secure.resolve(), "operator") if secure else None
        code = injector.inject_live(spec, session, keys, ", ".join(connect),
                                    lambda line: console.print(line, markup=False),
                                    StopFlag().install(),
                                    process_auth(keys.mission, identity, boot_nonce()))
    except QlacsError as err:
        raise fail(err) from None
    finally:
        close_session(session)
    raise typer.Exit(code)


def router_cmd(
    listen: Annotated[Optional[list[str]], typer.Option(
        "--listen", "-l", metavar="ENDPOINT",
        help="Endpoint(s) to listen on (default: tcp/127.0.0.1:7447, or tls/127.0.0.1:7447 "
        "with --secure).")
    ] = None,
    connect: Connect = None,
    lease_ms: LeaseMs = defaults.LEASE_MS,
    zenoh_config: ZenohConfig = None,
    secure: Secure = None,
    verbose: Verbose = 1,
) -> None:
    """Run a rendezvous (a Zenoh router; no daemon to install) until stopped."""
    die_with_launcher()  # one `qlacs run` started (the radio's base router) ends with it
    setup_logging(verbose, "router", zenoh=secure is not None, secure=secure is not None)
    default = "tls/127.0.0.1:7447" if secure else "tcp/127.0.0.1:7447"
    exit_with(lambda: router.run(BusSettings(
        mode="router", listen=tuple(listen or [default]), connect=tuple(connect or ()),
        lease_ms=lease_ms, config_file=zenoh_config,
        identity=bus_settings(None, None, lease_ms, None, secure=secure,
                              name="rendezvous").identity)))
