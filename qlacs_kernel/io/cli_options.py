"""The one connection-settings surface every executable shares (typer options), and the logging
set-up entry points call. Libraries only log; entry points configure."""

from __future__ import annotations

import ctypes
import logging
import os
import signal
import sys
from collections.abc import Callable
from pathlib import Path
from typing import Annotated, NoReturn, Optional

import typer

from qlacs_kernel.errors import ConfigError, QlacsError
from qlacs_kernel.io.bus import DEFAULT_LISTEN, SECURE_LISTEN, BusSettings, zenoh_log
from qlacs_kernel.io.security import Identity

Connect = Annotated[Optional[list[str]], typer.Option(
    "--connect", "-c", metavar="ENDPOINT", help="Zenoh endpoint to connect to (the "
    "rendezvous), e.g. tcp/127.0.0.1:7447. Repeatable.", envvar="QLACS_CONNECT")]
Listen = Annotated[Optional[list[str]], typer.Option(
    "--listen", "-l", metavar="ENDPOINT", help=f"Endpoint this process listens on for its "
    f"peers (default: {DEFAULT_LISTEN}, a free loopback port). Repeatable.",
    envvar="QLACS_LISTEN")]
Mission = Annotated[str, typer.Option(
    "--mission", "-m", help="Mission id: every key is under qlacs/MISSION/.",
    envvar="QLACS_MISSION")]
LeaseMs = Annotated[int, typer.Option(
    "--lease-ms", help="Zenoh lease of this process in ms: how soon others notice it froze "
    "or its link was cut.", envvar="QLACS_LEASE_MS")]
ZenohConfig = Annotated[Optional[str], typer.Option(
    "--zenoh-config", help="A Zenoh JSON5 config file to start from (our settings override "
    "mode, multicast, lease and endpoints).", envvar="QLACS_ZENOH_CONFIG")]
MineSpec = Annotated[str, typer.Option(
    "--mine", help="Mine: 2ee (the paper's mine, built in) or a .json, .toml or Graphviz .dot "
    "file.")]
SkipUnreachable = Annotated[bool, typer.Option(
    "--skip-unreachable",
    help="Leave out rooms that cannot be reached (listed as unreachable; the mine is then "
    "never reported cleared).")]
Client = Annotated[bool, typer.Option(
    "--client", help="Join as a Zenoh client of the rendezvous (routed topology, for large "
    "fleets) instead of a peer that meshes with the others.", envvar="QLACS_CLIENT")]
Router = Annotated[bool, typer.Option(
    "--router", help="Join as a Zenoh router: it forwards the messages of others, so that "
    "they hop over it (`qlacs run --comms visibility` makes robots routers: docs/comms.md).",
    envvar="QLACS_ROUTER")]
Clock = Annotated[str, typer.Option(
    help="wall: robots travel in real time (--time-scale seconds per unit of cost); sim: on "
    "the mission's simulated clock, which `qlacs run` serves (the same seed gives the same "
    "run on any machine).")]
Comms = Annotated[str, typer.Option(
    metavar="MODEL", help="full: every process hears every other; visibility[:max=C,relays=K,"
    "policy=P]: the DARPA SubT model, radios hear each other within a path cost of C (default "
    "10) and messages hop over any chain of radios; each robot drops up to K relays (default "
    "0); policy carry (default: keep working out of contact) or recall (the policy before: "
    "a robot cut off is dead). docs/comms.md.")]
Secure = Annotated[Optional[Path], typer.Option(
    "--secure", metavar="DIR", help="Secure profile: mutual TLS and access "
    "control with the certificates in DIR (make them with `qlacs certs init DIR`). Endpoints "
    "are then tls/HOST:PORT; plain TCP is refused.", envvar="QLACS_SECURE")]
Verbose = Annotated[int, typer.Option("--verbose", "-v", count=True,
                                      help="More log output (-v info, -vv debug).")]


def bus_settings(connect: list[str] | None, listen: list[str] | None, lease_ms: int,
                 zenoh_config: str | None, mode: str = "peer", secure: Path | None = None,
                 name: str = "operator") -> BusSettings:
    """A client listens on nothing: everything goes through the router it connects to.
    `secure`: the security directory, in which this process is `name`."""
    if mode == "client":
        if not connect:
            raise ConfigError("--client needs --connect: the router to join")
        listen = None
    default = () if mode == "client" else (SECURE_LISTEN if secure else DEFAULT_LISTEN,)
    identity = Identity(secure, name) if secure else None  # checked with the Zenoh config
    return BusSettings(connect=tuple(connect or ()), listen=tuple(listen or default),
                       mode=mode, lease_ms=lease_ms, config_file=zenoh_config,
                       identity=identity)


def setup_logging(verbose: int, name: str, default: int = logging.WARNING,
                  zenoh: bool = False, secure: bool = False) -> None:
    """Log to stderr with the process's name in every line; zenoh: Zenoh's errors too (for
    the component processes, whose stderr is their log file); secure: count what access
    control refuses (see `AccessWatch`)."""
    if secure:
        zenoh_log(access_watch=True, console=not zenoh)
    level = default if verbose <= 0 else (logging.INFO if verbose == 1 else logging.DEBUG)
    logging.basicConfig(level=level, stream=sys.stderr, force=True,
                        format=f"%(asctime)s.%(msecs)03d {name} %(levelname)s %(message)s",
                        datefmt="%H:%M:%S")
    if zenoh and not secure:
        zenoh_log()


def fail(err: Exception, code: int | None = None) -> typer.Exit:
    """Print a user-facing error on one line (no traceback) and return the Exit to raise:
    `code`, or the error's own exit code (2 for a user mistake)."""
    typer.echo(f"qlacs: error: {err}", err=True)
    return typer.Exit(code if code is not None else getattr(err, "exit_code", 2))


def exit_with(body: Callable[[], int]) -> NoReturn:
    """Run a process's body and exit with its code; a QlacsError becomes one line and exit 2."""
    try:
        code = body()
    except QlacsError as err:
        raise fail(err) from None
    raise typer.Exit(code)


#: Set by `qlacs run` for the processes it starts: its pid.
LAUNCHER_PID_ENV = "QLACS_LAUNCHER_PID"


def die_with_launcher() -> None:
    """A process `qlacs run` started gets SIGTERM when the launcher dies, even by SIGKILL, so
    that nothing is left running (Linux; elsewhere the launcher's own cleanup must do)."""
    want = os.environ.get(LAUNCHER_PID_ENV, "")
    if not want.isdigit() or not sys.platform.startswith("linux"):
        return
    try:
        libc = ctypes.CDLL(None, use_errno=True)
        libc.prctl(1, signal.SIGTERM, 0, 0, 0)  # PR_SET_PDEATHSIG
    except (OSError, AttributeError):
        return
    if os.getppid() != int(want):  # the launcher died before the signal was armed
        sys.exit(3)


def single_command_main(command: Callable[..., None]) -> None:
    """`python -m PACKAGE`: the component's one command as a program of its own."""
    die_with_launcher()
    app = typer.Typer(add_completion=False, pretty_exceptions_enable=False,
                      rich_markup_mode="markdown")
    app.command()(command)
    app()
