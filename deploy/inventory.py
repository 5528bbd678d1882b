"""The inventory of `qlacs launch` (hosts.toml): the hosts, which host runs each role and each
robot, and the mission's options, read into one `MissionSpec` (the one `qlacs run` uses)."""

from __future__ import annotations

import tomllib
from collections import Counter
from dataclasses import dataclass
from pathlib import Path

from deploy.spec import MissionSpec, SpecError
from qlacs_kernel import defaults
from qlacs_kernel.comms import parse_comms
from qlacs_kernel.errors import ConfigError
from qlacs_kernel.keys import check_id

ROLES = ("rendezvous", "coordinator", "sensors")
RENDEZVOUS_PORT = 7447
#: The keys of [mission]: a mission option each (a field of MissionSpec, and how to read it),
#: and workdir, a place.
MISSION_KEYS = {"mine": str, "planner": str, "seed": int, "time_scale": float,
                "lease_ms": int, "secure": lambda value: Path(str(value)), "comms": str}


@dataclass(frozen=True)
class Host:
    name: str
    ssh: str  # what `ssh` takes: user@address, or a Host of ~/.ssh/config
    address: str  # where the other hosts reach this one
    python: str = "python3"  # a Python with qlacs-fleet installed, on that host


@dataclass(frozen=True)
class Inventory:
    hosts: dict[str, Host]
    roles: dict[str, str]  # role -> host name
    robots: dict[str, tuple[str, str | None]]  # robot id -> (host name, entrance)
    #: The mission's options ([mission]; robots: how many, the most on one host).
    spec: MissionSpec = MissionSpec()
    workdir: str = "qlacs-runs"  # on each host, relative to the login's home
    rendezvous_port: int = RENDEZVOUS_PORT
    ssh_options: tuple[str, ...] = ()
    source: str = ""
    #: The hosts that run a rendezvous (one per site; the first is roles["rendezvous"]).
    #: Each connects to those before it; every process connects to all of them.
    sites: tuple[str, ...] = ()

    @property
    def secure(self) -> str | None:
        """The certificate directory, the same path on every host."""
        return str(self.spec.secure) if self.spec.secure is not None else None

    def scheme(self) -> str:
        return "tls" if self.secure else "tcp"

    def rendezvous(self, host: str | None = None) -> str:
        return f"{self.scheme()}/{self.hosts[host or self.roles['rendezvous']].address}:" \
               f"{self.rendezvous_port}"

    def rendezvous_all(self) -> list[str]:
        return [self.rendezvous(site) for site in self.sites or (self.roles["rendezvous"],)]

    def listen(self, host: str) -> str:
        return f"{self.scheme()}/{self.hosts[host].address}:0"


def load_inventory(path: Path) -> Inventory:
    """Read and check an inventory file; ConfigError names the first problem."""
    where = str(path)
    try:
        data = tomllib.loads(path.read_text())
    except OSError as exc:
        raise ConfigError(f"inventory {where}: {exc.strerror or exc}") from None
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as exc:
        raise ConfigError(f"inventory {where}: not valid TOML ({exc})") from None
    known = {"mission", "ssh", "hosts", "roles", "robots"}
    for key in data:
        if key not in known:
            raise ConfigError(f"inventory {where}: unknown section [{key}] (use "
                              f"{', '.join(sorted(known))})")
    hosts: dict[str, Host] = {}
    for name, h in _table(data, "hosts", where).items():
        if not isinstance(h, dict):
            raise ConfigError(f"inventory {where}: [hosts.{name}] must be a table")
        _only(h, {"ssh", "address", "python"}, f"[hosts.{name}]", where)
        address = _text(h, "address", f"[hosts.{name}]", where)
        hosts[name] = Host(name, str(h.get("ssh") or address), address,
                           str(h.get("python") or "python3"))
    if not hosts:
        raise ConfigError(f"inventory {where}: no [hosts.NAME] table")
    roles = _table(data, "roles", where)
    _only(roles, set(ROLES) | {"rendezvous_port"}, "[roles]", where)
    sites = roles.get("rendezvous")
    if sites is None:
        raise ConfigError(f"inventory {where}: [roles] needs rendezvous = \"HOST\" (one of "
                          f"{', '.join(hosts)})")
    sites = sites if isinstance(sites, list) and sites else [sites]
    if len(set(map(str, sites))) != len(sites) or not all(site in hosts for site in sites):
        raise ConfigError(f"inventory {where}: [roles] rendezvous = {roles.get('rendezvous')!r}: "
                          f"a host, or a list of different hosts, of {', '.join(hosts)}")
    roles = {**roles, "rendezvous": sites[0]}
    for role in ROLES:
        if roles.get(role) not in hosts:
            raise ConfigError(f"inventory {where}: [roles] {role} = {roles.get(role)!r} is not "
                              f"one of the hosts ({', '.join(hosts)})")
    robots: dict[str, tuple[str, str | None]] = {}
    for rid, spec in _table(data, "robots", where).items():
        check_id(rid, f"inventory {where}: robot id")
        host, entrance = (spec, None) if isinstance(spec, str) else (
            (spec.get("host"), spec.get("entrance")) if isinstance(spec, dict) else (None, None))
        if host not in hosts:
            raise ConfigError(f"inventory {where}: robot {rid}: host {host!r} is not one of the "
                              f"hosts ({', '.join(hosts)})")
        robots[rid] = (host, entrance)
    if not robots:
        raise ConfigError(f"inventory {where}: no robot in [robots] (e.g. R1 = \"shaft-a\")")
    m = _table(data, "mission", where)
    _only(m, set(MISSION_KEYS) | {"workdir"}, "[mission]", where)
    ssh = _table(data, "ssh", where)
    _only(ssh, {"options"}, "[ssh]", where)
    options = ssh.get("options", [])
    if not isinstance(options, list) or not all(isinstance(o, str) for o in options):
        raise ConfigError(f"inventory {where}: [ssh] options must be a list of strings")
    try:
        given = {key: read(m[key]) for key, read in MISSION_KEYS.items()
                 if key in m and (key != "secure" or m[key])}
        spec = MissionSpec(**given, robots=len(robots), robots_per_host=max(
            Counter(host for host, _ in robots.values()).values()))
        inv = Inventory(
            hosts=hosts, roles={r: roles[r] for r in ROLES}, robots=robots, spec=spec,
            workdir=str(m.get("workdir", "qlacs-runs")),
            rendezvous_port=int(roles.get("rendezvous_port", RENDEZVOUS_PORT)),
            sites=tuple(sites),
            ssh_options=tuple(options), source=where)
    except SpecError as err:
        raise ConfigError(f"inventory {where}: {err.text(err.field)}") from None
    except (TypeError, ValueError) as exc:
        raise ConfigError(f"inventory {where}: [mission]: {exc}") from None
    if inv.spec.comms != defaults.COMMS and not parse_comms(inv.spec.comms).full:
        raise ConfigError(f"inventory {where}: comms {inv.spec.comms!r}: not built for qlacs "
                          "launch (real hosts would need radios between them); qlacs run "
                          "--comms applies it on one machine, in network namespaces")
    if not 1 <= inv.rendezvous_port <= 65535:
        raise ConfigError(f"inventory {where}: rendezvous_port {inv.rendezvous_port}")
    return inv


def _table(data: dict, key: str, where: str) -> dict:
    value = data.get(key, {})
    if not isinstance(value, dict):
        raise ConfigError(f"inventory {where}: [{key}] must be a table")
    return value


def _only(table: dict, allowed: set[str], what: str, where: str) -> None:
    for key in table:
        if key not in allowed:
            raise ConfigError(f"inventory {where}: {what}: unknown key {key!r} (use "
                              f"{', '.join(sorted(allowed))})")


def _text(table: dict, key: str, what: str, where: str) -> str:
    value = table.get(key)
    if not isinstance(value, str) or not value:
        raise ConfigError(f"inventory {where}: {what} needs {key} = \"...\"")
    return value
