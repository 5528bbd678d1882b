"""Fault specs: what to break, when, for how long, parsed from the command line or a scenario.

Text form (one spec per ``--fault``, also the argument of ``qlacs fault``)::

    ACTION:TARGET[:k=v,...]
    sensor:ROOM:KIND:MODE[:k=v,...]
    robot-sensor:ROBOT:KIND:MODE[:k=v,...]

| action | target                         | settings                                 |
|--------|--------------------------------|------------------------------------------|
| kill   | robot id, coordinator, sensors | at=S, or after=N (a robot)               |
| pause  | robot id                       | for=S (needed); at=S or after=N          |
| drop   | robot id                       | for=S (needed); at=S or after=N          |
| delay  | robot id                       | by=S and for=S (needed); at=S or after=N |
| sensor | (the sensors)                  | ROOM:KIND:MODE[:k=v,...], optional at=S  |
| robot-sensor | (the sensors)            | ROBOT:KIND:MODE[:k=v,...], optional at=S |

- ``at=S``: S seconds after the plan is published (``qlacs fault``: S seconds from now).
  With neither ``at`` nor ``after`` a fault fires when the plan is published; a sensor fault
  without ``at`` is active from the start (it goes on the sensors' command line).
- ``after=N``: right after the target robot reports its N-th inspection (``qlacs run`` only).
- ``for=S``: how long a pause lasts (SIGSTOP, then SIGCONT), or how long the robot sends
  nothing (drop) or sends every message ``by=S`` seconds late (delay).
- The target ``any-robot`` is drawn with the seed (the scenario's, else ``--seed``; ``qlacs
  fault`` picks an active robot); so is ``at = [lo, hi]`` in a scenario.
- kill and pause act by signal (``qlacs fault``: on a robot of this host); drop, delay and
  sensor faults are `protocol.Fault` messages the target applies to itself.
- A sensor fault is ``ROOM:KIND:MODE[:k=v,...]`` as in ``qlacs sensors --fault``: ROOM a room or
  ``*``, KIND rc, tg or ``*``, MODE and its settings as `qlacs_kernel.sensor_faults` defines.
  ``robot-sensor:R2:tg:low:factor=0.1`` is R2's own gas sensor, in every room R2 reads it
  (ROBOT may be ``any-robot``); in a scenario, a sensor table with ``robot = "R2"`` and no room.

Examples: ``kill:R2:after=1``, ``kill:R2:at=1.5``, ``pause:R3:at=1,for=2``,
``kill:coordinator:at=1``, ``kill:sensors:at=0.5``, ``drop:R2:at=1,for=2``,
``delay:R2:by=0.3,at=0,for=5``, ``sensor:E:tg:nan``, ``sensor:*:rc:drift:rate=0.5,at=2``,
``robot-sensor:R2:tg:low:factor=0.1``.

Scenario file (TOML), for scripted experiments: the same file and the same robots always give
the same faults::

    seed = 7                      # draws any-robot and [lo, hi] times (default 1)

    [[fault]]
    action = "kill"
    target = "any-robot"
    at = [1.0, 3.0]               # a time drawn in [1, 3] s

    [[fault]]
    action = "pause"
    target = "R2"
    after = 2
    for = 1.5

    [[fault]]
    action = "sensor"             # room, kind, mode; any other key is a setting of the mode
    room = "*"
    kind = "rc"
    mode = "drift"
    rate = 0.5
    at = 2

Faults of a scenario are drawn first, in file order, then the ``--fault`` ones.
"""

from __future__ import annotations

import math
import random
import tomllib
from collections.abc import Callable, Iterable, Mapping
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

from qlacs_kernel.errors import ConfigError
from qlacs_kernel.sensor_faults import SensorFault, parse_sensor_fault

ANY_ROBOT = "any-robot"
ROBOT_SENSOR = "robot-sensor"
PROCESSES = ("coordinator", "sensors")
SENSORS = "sensors"
#: Settings each action accepts (besides the sensor fault's own, for `sensor`).
SETTINGS: dict[str, tuple[str, ...]] = {
    "kill": ("at", "after"),
    "pause": ("at", "after", "for"),
    "drop": ("at", "after", "for"),
    "delay": ("at", "after", "for", "by"),
    "sensor": ("at",),
}
#: Settings an action cannot go without.
NEEDED: dict[str, tuple[str, ...]] = {"pause": ("for",), "drop": ("for",),
                                      "delay": ("by", "for")}


@dataclass(frozen=True)
class FaultSpec:
    """One fault. `at` counts seconds from the plan's publication, `after` the target robot's
    inspections; `at_range` is a scenario's ``[lo, hi]`` until `resolve` draws `at` from it.
    `params` is what goes on the wire: the sensor fault's `to_params()` for `sensor`."""

    action: str
    target: str
    at: float | None = None
    after: int | None = None
    duration: float | None = None
    params: dict = field(default_factory=dict)
    at_range: tuple[float, float] | None = None
    #: How the user wrote it (the text, or "FILE fault #N"): errors name the spec by it.
    label: str = field(default="", compare=False)

    @property
    def on_robot(self) -> bool:
        return self.action != "sensor" and self.target not in PROCESSES

    @property
    def at_start(self) -> bool:
        """A sensor fault active from the start: it goes on the sensors' command line."""
        return self.action == "sensor" and self.at is None and self.at_range is None

    def when(self) -> str:
        """When it fires, for progress lines: "at 1.5 s", "after its 2nd inspection"."""
        if self.after is not None:
            return f"after its {ordinal(self.after)} inspection"
        return f"at {self.at or 0:g} s"


def ordinal(n: int) -> str:
    suffix = "th" if 10 <= n % 100 <= 20 else {1: "st", 2: "nd", 3: "rd"}.get(n % 10, "th")
    return f"{n}{suffix}"


# ---------------------------------------------------------------------------------------------
# Text form

def parse_fault(text: str) -> FaultSpec:
    """Parse ``ACTION:TARGET[:k=v,...]``; raises ConfigError naming the spec."""
    label = text.strip()
    action, _, rest = label.partition(":")
    if action == ROBOT_SENSOR:
        return _parse_robot_sensor(rest, label)
    if action not in SETTINGS:
        raise _error(label, f"unknown action {action!r}: use {', '.join(SETTINGS)} or "
                     f"{ROBOT_SENSOR} (e.g. kill:R2:at=1.5)")
    if action == "sensor":
        return _parse_sensor(rest, label)
    target, _, tail = rest.partition(":")
    if not target:
        raise _error(label, f"no target: write {action}:TARGET[:k=v,...], e.g. {action}:R2")
    if ":" in tail:
        raise _error(label, "too many ':': settings are comma-separated, e.g. at=1,for=2")
    return build(action, target, _settings(tail, label), label)


def _parse_sensor(rest: str, label: str) -> FaultSpec:
    """``ROOM:KIND:MODE[:k=v,...]`` with an optional ``at=``, which is ours, not the sensor's.
    The settings are the last part (a room name may itself hold ``:``; no mode holds ``=``)."""
    parts = rest.split(":")
    least = 5 if parts[0] == ROBOT_SENSOR else 4  # with the settings as the last part
    settings = _settings(parts.pop(), label) if len(parts) >= least and "=" in parts[-1] else {}
    at = settings.pop("at", None)
    extra = ",".join(f"{k}={v}" for k, v in settings.items())
    sensor = _sensor(parse_sensor_fault, ":".join(parts + ([extra] if extra else [])), label)
    return build("sensor", SENSORS, {} if at is None else {"at": at}, label, sensor)


def _parse_robot_sensor(rest: str, label: str) -> FaultSpec:
    """``ROBOT:KIND:MODE[:k=v,...]``: a robot's own sensor (ROBOT may be any-robot, drawn by
    `resolve`), with an optional ``at=`` as for a room's sensor."""
    robot, _, tail = rest.partition(":")
    if not robot or tail.count(":") < 1:
        raise _error(label, f"write {ROBOT_SENSOR}:ROBOT:KIND:MODE[:k=v,...], e.g. "
                     f"{ROBOT_SENSOR}:R2:tg:low:factor=0.1")
    spec = _parse_sensor(f"{ROBOT_SENSOR}:{robot}:{tail}", label)
    return spec


def _sensor(make: Callable[[Any], SensorFault], given: Any, label: str) -> SensorFault:
    try:
        return make(given)
    except ConfigError as err:
        raise _error(label, str(err)) from None


def _settings(text: str, label: str) -> dict[str, str]:
    out: dict[str, str] = {}
    for item in filter(None, (x.strip() for x in text.split(","))):
        key, eq, value = item.partition("=")
        if not eq or not key or not value:
            raise _error(label, f"setting {item!r}: write key=value, e.g. at=1.5")
        if key in out:
            raise _error(label, f"setting {key!r} given twice")
        out[key] = value
    return out


# ---------------------------------------------------------------------------------------------
# Building and checking one spec (both the text and the scenario end here)

def build(action: str, target: str, settings: Mapping[str, Any], label: str,
          sensor: SensorFault | None = None) -> FaultSpec:
    """A checked FaultSpec from an action, a target and its settings (strings or numbers);
    `sensor` is the sensor fault of a sensor spec."""
    unknown = [k for k in settings if k not in SETTINGS[action]]
    if unknown:
        raise _error(label, f"{action} takes no setting {unknown[0]!r} (use "
                     f"{', '.join(SETTINGS[action])})")
    missing = [k for k in NEEDED.get(action, ()) if k not in settings]
    if missing:
        raise _error(label, f"{action} needs {missing[0]}=, e.g. {action}:R2:at=1,"
                     f"{'by=0.3,' if action == 'delay' else ''}for=2")
    if "at" in settings and "after" in settings:
        raise _error(label, "give at= or after=, not both")
    at, at_range = _at(settings.get("at"), label)
    spec = FaultSpec(
        action=action, target=target, at=at, at_range=at_range,
        after=_count(settings["after"], label) if "after" in settings else None,
        duration=_seconds(settings["for"], "for", label) if "for" in settings else None,
        params=sensor.to_params() if sensor else _params(action, settings, label), label=label)
    if spec.after is not None and not spec.on_robot:
        raise _error(label, "after= counts a robot's inspections: the target must be a robot")
    if action in ("pause", "drop", "delay") and target in PROCESSES:
        raise _error(label, f"{action} applies to a robot, not the {target}")
    return spec


def _params(action: str, settings: Mapping[str, Any], label: str) -> dict[str, Any]:
    """What a robot gets in its Fault message (drop, delay)."""
    if action == "delay":
        return {"by": _seconds(settings["by"], "by", label),
                "for": _seconds(settings["for"], "for", label)}
    if action == "drop":
        return {"for": _seconds(settings["for"], "for", label)}
    return {}


def sensor_text(spec: FaultSpec) -> str:
    """A sensor spec's fault in the sensors' ``--fault`` form, e.g. ``*:rc:drift:rate=0.5``."""
    return str(SensorFault.from_params(spec.params))


def _number(value: Any, key: str, label: str) -> float:
    try:
        if isinstance(value, bool):
            raise ValueError
        x = float(value)
    except (TypeError, ValueError):
        raise _error(label, f"{key}={value!r}: not a number") from None
    if not math.isfinite(x) or x < 0:
        raise _error(label, f"{key}={value!r}: must be a finite number of seconds, 0 or more")
    return x


def _seconds(value: Any, key: str, label: str) -> float:
    x = _number(value, key, label)
    if x <= 0:
        raise _error(label, f"{key}={value!r}: must be more than 0 seconds")
    return x


def _count(value: Any, label: str) -> int:
    try:
        n = int(value) if not isinstance(value, (bool, float)) else None
    except (TypeError, ValueError):
        n = None
    if n is None or n < 1:
        raise _error(label, f"after={value!r}: must be a whole number of inspections, 1 or more")
    return n


def _at(value: Any, label: str) -> tuple[float | None, tuple[float, float] | None]:
    """`at` as a time, or (scenario only) a ``[lo, hi]`` range to draw from."""
    if value is None:
        return None, None
    if isinstance(value, list):
        if len(value) != 2:
            raise _error(label, f"at={value!r}: a range is [lo, hi]")
        lo, hi = (_number(v, "at", label) for v in value)
        if lo > hi:
            raise _error(label, f"at={value!r}: lo is above hi")
        return None, (lo, hi)
    return _number(value, "at", label), None


def _error(label: str, problem: str) -> ConfigError:
    return ConfigError(f"fault {label!r}: {problem}")


# ---------------------------------------------------------------------------------------------
# Scenario files

def load_scenario(path: str | Path) -> tuple[int, list[FaultSpec]]:
    """Read a scenario: its seed and its faults (any-robot and ranges still to `resolve`)."""
    path = Path(path)
    try:
        data = tomllib.loads(path.read_text())
    except OSError as err:
        raise ConfigError(f"scenario {path}: {err.strerror or err}") from None
    except tomllib.TOMLDecodeError as err:
        raise ConfigError(f"scenario {path}: not valid TOML: {err}") from None
    unknown = sorted(set(data) - {"seed", "fault"})
    if unknown:
        raise ConfigError(f"scenario {path}: unknown key {unknown[0]!r} (use seed and "
                          "[[fault]] tables)")
    seed = data.get("seed", 1)
    if not isinstance(seed, int) or isinstance(seed, bool):
        raise ConfigError(f"scenario {path}: seed = {seed!r}: must be a whole number")
    tables = data.get("fault")
    if not isinstance(tables, list) or not tables:
        raise ConfigError(f"scenario {path}: no faults: add [[fault]] tables")
    return seed, [_table(t, f"{path} fault #{i}") for i, t in enumerate(tables, 1)]


def _table(table: dict[str, Any], label: str) -> FaultSpec:
    settings = dict(table)
    action = settings.pop("action", None)
    if action not in SETTINGS:
        raise _error(label, f"action = {action!r}: use {', '.join(SETTINGS)}")
    if action == "sensor":  # room, kind, mode and the mode's settings; at is ours
        at = settings.pop("at", None)
        sensor = _sensor(SensorFault.from_params, settings, label)
        return build("sensor", SENSORS, {} if at is None else {"at": at}, label, sensor)
    target = settings.pop("target", None)
    if not isinstance(target, str) or not target:
        raise _error(label, 'no target: add target = "R1" (a robot id, any-robot, '
                     "coordinator or sensors)")
    return build(action, target, settings, label)


# ---------------------------------------------------------------------------------------------
# Resolution against the robots of a mission

def resolve(specs: Iterable[FaultSpec], robots: list[str], seed: int) -> list[FaultSpec]:
    """Concrete faults: any-robot drawn from `robots`, `[lo, hi]` times drawn, targets checked.
    Deterministic: the same specs, robots and seed give the same faults."""
    rng = random.Random(seed)
    out = []
    for spec in specs:
        if spec.target == ANY_ROBOT:
            if not robots:
                raise _error(spec.label, "any-robot, but the mission has no robots")
            spec = replace(spec, target=rng.choice(robots))
        carrier = spec.params.get("robot") if spec.action == "sensor" else None
        if carrier == ANY_ROBOT:
            if not robots:
                raise _error(spec.label, "any-robot, but the mission has no robots")
            spec = replace(spec, params={**spec.params, "robot": rng.choice(robots)})
        elif carrier is not None and carrier not in robots:
            raise _error(spec.label, f"unknown robot {carrier!r}: use one of "
                         f"{', '.join(robots)} or any-robot")
        if spec.at_range is not None:
            spec = replace(spec, at=round(rng.uniform(*spec.at_range), 3), at_range=None)
        if spec.on_robot and spec.target not in robots:
            raise _error(spec.label, f"unknown robot {spec.target!r}: use one of "
                         f"{', '.join(robots)}, any-robot, coordinator or sensors")
        out.append(spec)
    return out


def collect(texts: Iterable[str], scenario: str | Path | None, robots: list[str],
            seed: int) -> tuple[FaultSpec, ...]:
    """The faults of a run: the scenario's (drawn with its seed) then the ``--fault`` texts
    (drawn with `seed`, the run's), resolved against `robots`."""
    specs: list[FaultSpec] = []
    if scenario is not None:
        scenario_seed, listed = load_scenario(scenario)
        specs += resolve(listed, robots, scenario_seed)
    return tuple(specs + resolve([parse_fault(t) for t in texts], robots, seed))
