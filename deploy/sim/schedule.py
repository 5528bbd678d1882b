"""Fault schedules for `qlacs sim`: the faults of `qlacs run` (kill, pause, drop, delay,
sensor: `qlacs_kernel.fault_specs`) plus two only a simulated network can apply:

- ``cut:R1+R2[:at=S,for=S]``: those processes lose every link to the others (a partition),
  healed after ``for`` seconds (0: never);
- ``loss:net:p=P[,at=S,for=S]``: every message is lost with probability P meanwhile;
- ``byzantine:R2[:at=S]``: from then on an attacker holding R2's identity (while the real R2
  goes on) puts forgeries drawn from the run's seed (`deploy.sim.byzantine`);
- ``restart:R2[:at=S]``: the robot's process crashes and is started again a second later, in
  the room it was in, with what its durable store holds (`robot_agent.durable`). Never in a
  random schedule (`qlacs run` restarts no robot);
- ``hang:R2[:at=S,for=S]``: the robot's loop hangs while its session keeps its token up
  (alive but stuck: counted overdue past its due time, `qlacs_kernel.overdue.stuck`), for
  ``for`` seconds or, without it, until the mission ends. Never in a random schedule.

A random schedule is drawn from the run's seed alone (its own generator, apart from the
network's): up to three faults, at most one robot fewer than the fleet killed or frozen, every
cut healed, now and then a stolen identity. Half the sensor faults are a robot's own sensor
(``robot-sensor:R2:tg:MODE``), the silent ``low`` among their modes, with a factor from far
off (caught by the bump test) to nearly 1 (passing it: the margins must cover it). Each fault
keeps the text it parses back from, so a schedule (a shrunk one too) is replayed exactly with
``--fault TEXT`` options.
"""

from __future__ import annotations

import random
from pathlib import Path

from qlacs_kernel.errors import ConfigError
from qlacs_kernel.fault_specs import PROCESSES, ROBOT_SENSOR, SETTINGS, FaultSpec, parse_fault
from qlacs_kernel.keys import SENSOR_KINDS

SIM_ACTIONS = ("cut", "loss", "byzantine", "restart", "hang")
#: Modes a random sensor fault may take (each is caught by the robot's checks or is harmless).
RANDOM_SENSOR_MODES = ("stuck", "dropout", "nan", "range", "spike", "flap", "slow")
#: Modes a random fault of a robot's own sensor may take.
RANDOM_ROBOT_SENSOR_MODES = ("low", "low", "stuck", "nan", "spike", "dropout")


def parse(text: str) -> FaultSpec:
    """One fault of a schedule, in its text form."""
    label = text.strip()
    action, _, rest = label.partition(":")
    if action not in SIM_ACTIONS:
        if action not in SETTINGS and action != ROBOT_SENSOR:
            raise ConfigError(f"fault {label!r}: unknown action {action!r}: use "
                              f"{', '.join((*SETTINGS, ROBOT_SENSOR, *SIM_ACTIONS))} (e.g. "
                              "kill:R2:at=1.5)")
        return parse_fault(label)
    target, _, tail = rest.partition(":")
    settings: dict[str, float] = {}
    for part in filter(None, tail.split(",")):
        key, _, raw = part.partition("=")
        try:
            settings[key.strip()] = float(raw)
        except ValueError:
            raise ConfigError(f"fault {label!r}: {key} needs a number, got {raw!r}") from None
    allowed = {"cut": {"at", "for"}, "loss": {"at", "for", "p"}, "byzantine": {"at"},
               "restart": {"at"}, "hang": {"at", "for"}}[action]
    extra = set(settings) - allowed
    if extra:
        raise ConfigError(f"fault {label!r}: {action} takes {', '.join(sorted(allowed))}, not "
                          f"{', '.join(sorted(extra))}")
    if action == "cut" and not target:
        raise ConfigError(f"fault {label!r}: name the processes to cut off, e.g. cut:R1+R2")
    if action in ("byzantine", "restart", "hang") and not target:
        raise ConfigError(f"fault {label!r}: name the robot, e.g. {action}:R2:at=1")
    if action == "loss" and not 0 <= settings.get("p", 1.0) <= 1:
        raise ConfigError(f"fault {label!r}: p must be between 0 and 1")
    return FaultSpec(action=action, target=target, at=settings.get("at"),
                     duration=settings.get("for"), params={"p": settings.get("p", 1.0)},
                     label=label)


def check(faults: list[FaultSpec], robots: list[str], rooms: list[str]) -> None:
    """Every fault names what this mission has: one line naming the first that does not."""
    for f in faults:
        if f.action == "sensor":
            room, robot = f.params.get("room"), f.params.get("robot")
            if room not in ("*", None) and room not in rooms:
                raise ConfigError(f"fault {f.label!r}: room {room!r} is not in the mine")
            if robot is not None and robot not in robots:
                raise ConfigError(f"fault {f.label!r}: {robot!r} is not a robot of this "
                                  f"mission (use {', '.join(robots)})")
            continue
        if f.action == "loss":
            continue
        allowed = [*robots, *PROCESSES] if f.action in ("kill", "cut") else robots
        if f.action == "byzantine" and len(robots) < 2:
            raise ConfigError(f"fault {f.label!r}: a stolen identity needs another robot to "
                              "attack (use --robots 2 or more)")
        for target in f.target.split("+") if f.action == "cut" else [f.target]:
            if target not in allowed:
                raise ConfigError(f"fault {f.label!r}: {target!r} is not a process of this "
                                  f"mission (use {', '.join(allowed)})")


def read_file(path: Path) -> list[FaultSpec]:
    """A schedule file: one fault per line, ``#`` starts a comment."""
    try:
        lines = path.read_text().splitlines()
    except OSError as err:
        raise ConfigError(f"--faults {path}: cannot be read: {err.strerror}") from None
    out = []
    for n, line in enumerate(lines, 1):
        text = line.split("#", 1)[0].strip()
        if text:
            try:
                out.append(parse(text))
            except ConfigError as err:
                raise ConfigError(f"--faults {path} line {n}: {err}") from None
    return out


def random_schedule(seed: int, robots: list[str], rooms: list[str],
                    horizon_s: float) -> list[FaultSpec]:
    """Up to three faults drawn from `seed` over the first `horizon_s` seconds."""
    rng = random.Random(f"faults:{seed}")
    out: list[FaultSpec] = []
    spared = rng.choice(robots)  # never killed nor frozen: someone finishes
    hit: set[str] = set()
    for _ in range(rng.randint(0, 3)):
        at = round(rng.uniform(0.0, horizon_s), 3)
        kind = rng.choices(("kill", "pause", "cut", "coordinator", "sensors", "sensor", "drop",
                            "loss", "byzantine"), weights=(30, 20, 15, 8, 5, 12, 5, 5, 6))[0]
        victims = [r for r in robots if r != spared and r not in hit]
        if kind in ("kill", "pause", "cut", "drop") and not victims:
            continue
        if kind == "kill":
            robot = rng.choice(victims)
            hit.add(robot)
            text = (f"kill:{robot}:after={rng.randint(1, 3)}" if rng.random() < 0.5
                    else f"kill:{robot}:at={at}")
        elif kind == "pause":
            robot = rng.choice(victims)
            hit.add(robot)
            text = f"pause:{robot}:at={at},for={round(rng.uniform(0.3, 5.0), 3)}"
        elif kind == "cut":
            group = sorted(rng.sample(victims, k=rng.randint(1, min(2, len(victims)))))
            hit.update(group)
            text = f"cut:{'+'.join(group)}:at={at},for={round(rng.uniform(0.5, 8.0), 3)}"
        elif kind in ("coordinator", "sensors"):
            text = f"kill:{kind}:at={at}"
        elif kind == "sensor" and rng.random() < 0.5:
            mode = rng.choice(RANDOM_ROBOT_SENSOR_MODES)
            factor = f":factor={round(rng.uniform(0.05, 0.99), 3)}" if mode == "low" else ""
            text = (f"robot-sensor:{rng.choice(robots)}:{rng.choice(SENSOR_KINDS)}:{mode}"
                    f"{factor}")
        elif kind == "sensor":
            room = rng.choice(rooms)
            text = f"sensor:{room}:{rng.choice(SENSOR_KINDS)}:{rng.choice(RANDOM_SENSOR_MODES)}"
        elif kind == "byzantine":
            if len(robots) < 2 or any(f.action == "byzantine" for f in out):
                continue
            text = f"byzantine:{rng.choice(robots)}:at={at}"
        elif kind == "drop":
            robot = rng.choice(victims)
            text = f"drop:{robot}:at={at},for={round(rng.uniform(0.2, 3.0), 3)}"
        else:
            text = (f"loss:net:p={round(rng.uniform(0.05, 0.5), 3)},at={at},"
                    f"for={round(rng.uniform(0.5, 5.0), 3)}")
        out.append(parse(text))
    return out


def disturbs_sends(schedule: list[FaultSpec]) -> bool:
    """Whether a fault may catch a robot in the middle of sending a result (then a second
    inspection of that room is allowed): a freeze, a cut, lost or dropped messages; or a
    stolen identity, whose forged progress may make the others stop waiting for its visits."""
    return any(f.action in ("pause", "cut", "loss", "drop", "delay", "byzantine", "hang")
               for f in schedule)
