"""The key space: every Zenoh key the fleet uses, built in one place.

Every key starts with ``qlacs/<mission>/``. Ids and room names are single key chunks (see
`qlacs_kernel.mine.validate_name`), so a key never contains wildcards by accident.

```
qlacs/<m>/alive/<role>/<id>     liveliness tokens (robot, coordinator, sensors)
qlacs/<m>/plan                  route assignment (publication and queryable), epoch only grows
qlacs/<m>/robot/<id>/state      position, progress, inspected set, Q-values, pid
qlacs/<m>/robot/<id>/event      decisions: claim / inspect / ignore / shutdown, re-plan commits
qlacs/<m>/robot/<id>/plan       queryable on each robot: the plan it follows (for recovery)
qlacs/<m>/ack/<id>              coordinator -> robot: results stored
qlacs/<m>/sensor/<room>/<kind>  queryable: one reading (kind rc or tg)
qlacs/<m>/snapshot              queryable on the coordinator: the mission as it stands
qlacs/<m>/control               coordinator -> all: abort with a reason
qlacs/<m>/fault/<target>        fault injection commands (robot id, sensors); fault/notice: log
qlacs/<m>/report                the final report
qlacs/<m>/clock/tick            simulated clock -> all: the time now (`--clock sim` only)
qlacs/<m>/clock/wait/<id>       robot -> simulated clock: what it waits for
```
"""

from __future__ import annotations

import functools
import re
import time
from dataclasses import dataclass, field

from qlacs_kernel.errors import ConfigError

ROOT = "qlacs"
SENSOR_KINDS = ("rc", "tg")

_CHUNK = re.compile(r"^[A-Za-z0-9][A-Za-z0-9._+\-=:~]{0,63}$")


def check_id(value: str, what: str) -> str:
    """Return `value` if it is a usable id (one key chunk), else raise ConfigError naming it."""
    if not isinstance(value, str) or not _CHUNK.match(value):
        raise ConfigError(
            f"{what} {value!r} is not a valid id: use 1-64 letters, digits or . _ + - = : ~, "
            "starting with a letter or digit"
        )
    return value


def new_mission_id() -> str:
    """A fresh mission id: date, time and a random suffix, so two runs never meet."""
    import secrets  # here: it loads hashlib and OpenSSL's libcrypto (3.6 MB), which a robot,
    # given its mission id, does not otherwise need

    return time.strftime("m-%Y%m%d-%H%M%S-", time.gmtime()) + secrets.token_hex(3)


@dataclass(frozen=True, slots=True)
class Keys:
    """All keys of one mission."""

    mission: str
    #: ``qlacs/<mission>`` and it with a slash: every key starts with it (built once, not
    #: once per key: the cores build keys, and split them, after every event).
    _prefix: str = field(init=False, repr=False, compare=False)
    _head: str = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        check_id(self.mission, "mission id")
        object.__setattr__(self, "_prefix", f"{ROOT}/{self.mission}")
        object.__setattr__(self, "_head", f"{ROOT}/{self.mission}/")

    @property
    def prefix(self) -> str:
        return self._prefix

    def alive(self, role: str, ident: str) -> str:
        return f"{self.prefix}/alive/{role}/{ident}"

    def alive_all(self, role: str) -> str:
        return f"{self.prefix}/alive/{role}/*"

    @property
    def plan(self) -> str:
        return f"{self.prefix}/plan"

    def robot_state(self, robot: str) -> str:
        return f"{self.prefix}/robot/{robot}/state"

    def robot_event(self, robot: str) -> str:
        return f"{self.prefix}/robot/{robot}/event"

    @property
    def robot_states(self) -> str:
        return f"{self.prefix}/robot/*/state"

    @property
    def robot_events(self) -> str:
        return f"{self.prefix}/robot/*/event"

    def robot_plan(self, robot: str) -> str:
        return f"{self.prefix}/robot/{robot}/plan"

    @property
    def robot_plans(self) -> str:
        return f"{self.prefix}/robot/*/plan"

    def fault(self, target: str) -> str:
        return f"{self.prefix}/fault/{target}"

    @property
    def fault_notice(self) -> str:
        return f"{self.prefix}/fault/notice"

    def ack(self, robot: str) -> str:
        return f"{self.prefix}/ack/{robot}"

    @property
    def acks(self) -> str:
        return f"{self.prefix}/ack/*"

    def sensor(self, room: str, kind: str) -> str:
        return f"{self.prefix}/sensor/{room}/{kind}"

    @property
    def sensors_all(self) -> str:
        return f"{self.prefix}/sensor/*/*"

    @property
    def snapshot(self) -> str:
        return f"{self.prefix}/snapshot"

    @property
    def control(self) -> str:
        return f"{self.prefix}/control"

    @property
    def report(self) -> str:
        return f"{self.prefix}/report"

    @property
    def clock_tick(self) -> str:
        return f"{self.prefix}/clock/tick"

    def clock_wait(self, robot: str) -> str:
        return f"{self.prefix}/clock/wait/{robot}"

    @property
    def clock_waits(self) -> str:
        return f"{self.prefix}/clock/wait/*"

    def chunks(self, key: str) -> list[str]:
        """The chunks of `key` after the mission prefix (``robot/R1/state`` -> 3 chunks)."""
        head = self._head
        if not key.startswith(head):
            return []
        return key[len(head):].split("/")



@functools.lru_cache(maxsize=1 << 16)
def natural_key(name: str) -> tuple:
    """Sort key putting "A" before "B", "R2" before "R10" and "2" before "10"; total and
    deterministic (names that compare equal by it are then ordered by themselves). Cached:
    the same robot and room names are sorted again and again."""
    chunks = tuple(
        (0, int(part), part) if part[0].isdecimal() else (1, part.casefold(), part)
        for part in re.findall(r"\d+|\D+", name)
    )
    return (chunks, name)
