"""One mission specification for `qlacs run` and `qlacs launch`: every mission option, its
defaults (from `qlacs_kernel.defaults`) and its checks written once, the lease policy, and the
`python -m PACKAGE` arguments of every role's process.

Where the processes run is not part of it: `qlacs run` puts them all on this machine
(`deploy.launcher.RunSettings` adds the loopback details), `qlacs launch` on the hosts of an
inventory (`deploy.inventory`). Both hand a `Placement` of each process to `role_args`.
"""

from __future__ import annotations

import os
from dataclasses import dataclass, replace
from pathlib import Path

from deploy.injector import check_sim_faults, sensor_args
from qlacs_kernel import defaults
from qlacs_kernel.comms import CommsError, parse_comms
from qlacs_kernel.errors import ConfigError
from qlacs_kernel.fleet import PLANNERS, resolve_entrances, robot_ids
from qlacs_kernel.keys import check_id, new_mission_id
from qlacs_kernel.mine import Mine
from qlacs_kernel.simclock import CLOCKS

#: role -> the package its process runs as `python -m PACKAGE`.
MODULES = {"rendezvous": "deploy", "coordinator": "coordinator", "sensors": "sensor_sim",
           "robot": "robot_agent"}
#: A spec field -> the `qlacs run` option that sets it (errors name the option).
OPTIONS = {"robots": "--robots", "planner": "--planner", "time_scale": "--time-scale",
           "clock": "--clock", "lease_ms": "--lease-ms", "timeout_s": "--timeout",
           "join_timeout_s": "--join-timeout", "robots_per_host": "robots per host",
           "topology": "--topology", "force": "--force", "comms": "--comms"}


class SpecError(ConfigError):
    """A mission option that cannot be used; `label` maps the field to the name the user
    wrote it under (an option of `qlacs run`, a key of an inventory)."""

    def __init__(self, field: str, shown: str, why: str) -> None:
        self.field, self.shown, self.why = field, shown, why
        super().__init__(self.text(OPTIONS.get(field, field)))

    def text(self, label: str) -> str:
        return f"{label} {self.shown}: {self.why}"


def fleet_lease_ms(robots: int, cores: int | None = None) -> int:
    """The lease for `robots` robot processes on one host: 1 s up to 4 robot processes per core,
    then 1 s more per 4 robots per core. With 32-64 robots busy on 2 cores, Zenoh's link
    threads went unscheduled for over a second and healthy links expired (at 8 per core, 64
    robots on the 1,000-room grid still lost one in two runs, and the false death cascaded; at
    4, none in the runs of issue 16); a frozen robot is then noticed a little later (a killed
    one still at once: its TCP link closes), and robots repeat themselves less often
    (`robot_agent.state.RobotSettings.repeat_scale`)."""
    per = defaults.ROBOTS_PER_LEASE * max(1, cores or os.cpu_count() or 1)
    return defaults.LEASE_MS * max(1, -(-robots // per))


@dataclass(frozen=True)
class MissionSpec:
    """Every option of a mission, checked when it is made (a bad value raises SpecError)."""

    mine: str = defaults.MINE
    robots: int = defaults.ROBOTS
    #: Start room per robot, in id order (empty: the exits in turn, or the inventory's).
    entrances: tuple[str, ...] = ()
    planner: str = defaults.PLANNER
    time_scale: float = defaults.TIME_SCALE
    seed: int = defaults.SEED
    #: None: a new id when the mission starts (`with_mission`).
    mission: str | None = None
    skip_unreachable: bool = False
    #: None: the lease policy (`lease`).
    lease_ms: int | None = None
    timeout_s: float = defaults.MISSION_TIMEOUT_S
    join_timeout_s: float = defaults.JOIN_TIMEOUT_S
    #: Faults to inject (`--fault` specs and the faults of a `--scenario` file, parsed).
    faults: tuple = ()
    #: wall: robots travel in real time (`time_scale` seconds per unit of cost); sim: on a
    #: discrete-event clock shared over Zenoh (the same seed gives the same run).
    clock: str = defaults.CLOCK
    #: The secure profile's directory (`qlacs certs init`): every process then uses mutual
    #: TLS and access control.
    secure: Path | None = None
    #: The most robot processes one host runs (None: every robot, on one machine).
    robots_per_host: int | None = None
    #: Start a fleet `check_fleet` refuses (more robots than rooms, or beyond the memory).
    force: bool = False
    #: The processes' log level: 0 or 1 INFO, 2 DEBUG (`-v`, `-vv`).
    verbose: int = 0
    #: The radio model (`qlacs_kernel.comms`): visibility runs each radio in a network
    #: namespace of this machine (`deploy.radio_run`), so `qlacs launch` refuses it.
    comms: str = defaults.COMMS

    def __post_init__(self) -> None:
        self.check()

    def check(self) -> None:
        """Every check of a mission's options, in one place."""
        if not isinstance(self.robots, int) or self.robots < 1:
            raise SpecError("robots", str(self.robots), "at least 1 robot is needed")
        if self.planner not in PLANNERS:
            raise SpecError("planner", repr(self.planner), f"use one of {', '.join(PLANNERS)}")
        if not self.time_scale >= 0:
            raise SpecError("time_scale", str(self.time_scale), "must be 0 or more")
        if self.clock not in CLOCKS:
            raise SpecError("clock", repr(self.clock), f"use one of {', '.join(CLOCKS)}")
        low, high = defaults.LEASE_MIN_MS, defaults.LEASE_MAX_MS
        if self.lease_ms is not None and not low <= self.lease_ms <= high:
            raise SpecError("lease_ms", str(self.lease_ms), f"use {low} to {high} milliseconds")
        for name in ("timeout_s", "join_timeout_s"):
            if not getattr(self, name) > 0:
                raise SpecError(name, str(getattr(self, name)), "must be more than 0 seconds")
        if self.robots_per_host is not None and not 1 <= self.robots_per_host <= self.robots:
            raise SpecError("robots_per_host", str(self.robots_per_host),
                            f"use 1 to {self.robots}")
        if self.mission is not None:
            check_id(self.mission, "mission id")
        if self.clock == "sim":
            check_sim_faults(self.faults)
        try:
            comms = parse_comms(self.comms)
        except CommsError as err:
            raise SpecError("comms", repr(self.comms), err.why) from None
        if not comms.full and (self.clock == "sim" or self.secure is not None):
            what = "--clock sim" if self.clock == "sim" else "--secure"
            raise SpecError("comms", repr(self.comms), f"not built with {what} for real "
                            "processes (docs/comms.md)")

    def check_mine(self, mine: Mine) -> dict[str, str]:
        """The checks that need the mine loaded here (`qlacs run` and `qlacs experiment` load
        it; a launch's may be on the coordinator's host only): every sensor fault's room is
        one of the mine's, and so is every entrance; a fading radio needs the mine's
        coordinates. Returns each robot's start room."""
        if parse_comms(self.comms).fading:
            from qlacs_kernel.fading import check_mine

            check_mine(mine)
        for spec in self.faults:
            room = spec.params.get("room") if spec.action == "sensor" else None
            if room not in (None, "*") and room not in mine.rooms:
                raise ConfigError(f"fault {spec.label!r}: room {room!r} is not in mine "
                                  f"{mine.name}")
        return resolve_entrances(mine, robot_ids(self.robots), self.entrances)

    def check_fleet(self, rooms: int | None, memory_bytes: int | None) -> None:
        """Refuse, before anything starts, a fleet with more robots than the mine's `rooms`,
        or whose robots (on the busiest host) will not fit in `memory_bytes` (the host's
        available memory; None: not known here), unless `force`. The estimate is measured
        figures (`defaults.ROBOT_RSS_MB` per robot, `defaults.MISSION_RSS_MB` for the rest).
        Before, `qlacs run --robots 1000` started ~200 processes and 4 GB before anything
        said no."""
        if self.force:
            return
        if rooms is not None and self.robots > rooms:
            raise SpecError("robots", str(self.robots), f"more robots than the mine's {rooms} "
                            "room(s): the extra robots would have nothing to inspect (--force "
                            "starts them anyway)")
        if memory_bytes is None:
            return
        per_host = self.robots_per_host or self.robots
        need = (per_host * defaults.ROBOT_RSS_MB + defaults.MISSION_RSS_MB) * 1_000_000
        if need > memory_bytes:
            fits = max(0, (memory_bytes // 1_000_000 - defaults.MISSION_RSS_MB)
                       // defaults.ROBOT_RSS_MB)
            raise SpecError("robots", str(self.robots), f"needs about {need / 1e9:.1f} GB "
                            f"({defaults.ROBOT_RSS_MB} MB per robot process) and this machine "
                            f"has {memory_bytes / 1e9:.1f} GB available: at most {fits} "
                            "robots fit (--force starts them anyway)")

    def with_mission(self) -> MissionSpec:
        """This spec with its mission id: the given one, else a new one."""
        return self if self.mission is not None else replace(self, mission=new_mission_id())

    def lease(self) -> int:
        """The lease of every process of the mission, in ms: the one given, else
        `fleet_lease_ms` for the robots of the busiest host."""
        if self.lease_ms is not None:
            return self.lease_ms
        return fleet_lease_ms(self.robots_per_host or self.robots)


@dataclass(frozen=True)
class Placement:
    """Where one process runs and how it joins the bus."""

    connect: tuple[str, ...]
    #: Its --listen endpoint (None: the default, a free loopback port).
    listen: str | None = None
    #: Join as a Zenoh client of the rendezvous (robots: the routed topology; under --comms
    #: visibility the coordinator and the sensors, which then route nothing).
    client: bool = False
    #: Robots under --comms visibility: a Zenoh router, so that messages hop over it.
    router: bool = False
    #: Sensors under --comms visibility: the one robot whose instruments they stand for.
    serves: str | None = None
    #: Robots: the robot's id and its start room (None: the coordinator assigns an exit).
    robot: str | None = None
    entrance: str | None = None
    #: Robots: the file of its durable store (None: kept in memory).
    store: str | None = None
    #: Coordinator: where it writes the report, on its host.
    report: str = "report.json"


def role_args(spec: MissionSpec, role: str, where: Placement) -> tuple[str, list[str]]:
    """The package and the `python -m PACKAGE` arguments of one `role` of the mission
    (rendezvous, coordinator, sensors, robot) placed `where`."""
    if spec.mission is None:
        raise ValueError("role_args needs a mission id (MissionSpec.with_mission)")
    lease = ["--lease-ms", str(spec.lease())]
    secure = ["--secure", str(spec.secure)] if spec.secure is not None else []
    connect = [x for endpoint in where.connect for x in ("--connect", endpoint)]
    listen = ["--listen", where.listen] if where.listen else []
    debug = ["-vv"] if spec.verbose >= 2 else []
    if role == "rendezvous":
        return MODULES[role], ["router", *listen, *lease, *connect, *secure, *debug]
    common = [*connect, *listen, "--mission", spec.mission, *lease, "--clock", spec.clock,
              *secure, *debug]
    mine = ["--mine", spec.mine] + (["--skip-unreachable"] if spec.skip_unreachable else [])
    join = ["--join-timeout", str(spec.join_timeout_s)]
    comms = [] if spec.comms == defaults.COMMS else ["--comms", spec.comms]
    client = ["--client"] if where.client else []
    if role == "coordinator":
        args = [*common, *mine, "--robots", str(spec.robots), "--planner", spec.planner,
                "--seed", str(spec.seed), "--report", where.report, "--timeout",
                str(spec.timeout_s), *join, *client, *comms,
                *(["--time-scale", str(spec.time_scale)] if comms else [])]
    elif role == "sensors":
        args = [*common, *mine, "--seed", str(spec.seed), *sensor_args(spec.faults), *client,
                *(["--robot", where.serves] if where.serves else [])]
    elif role == "robot":
        if where.robot is None:
            raise ValueError("a robot's placement needs its id")
        args = [*common, *client, *(["--router"] if where.router else []), "--id", where.robot,
                *(["--entrance", where.entrance] if where.entrance else []),
                *(["--store", where.store] if where.store else []),
                "--time-scale", str(spec.time_scale), *join, *comms]
    else:
        raise ValueError(f"role {role!r}: use one of {', '.join(MODULES)}")
    return MODULES[role], args
