"""Who goes where: the robot ids of a launched fleet, their entrances, the planner names.

Light on purpose (no numpy, no planner): the launcher and the command line use it before
anything is planned, and importing it costs a robot or a `qlacs run` nothing.
"""

from __future__ import annotations

from qlacs_kernel.errors import ConfigError
from qlacs_kernel.keys import natural_key
from qlacs_kernel.mine import Mine

PLANNERS = ("minmax", "paper")


def default_entrances(mine: Mine, robots: list[str]) -> dict[str, str]:
    """Robots take the mine's exits in turn (2EE: C, F, C, F, ... in exit order)."""
    exits = list(mine.exits)
    return {r: exits[i % len(exits)] for i, r in enumerate(sorted(robots, key=natural_key))}


def check_entrances(mine: Mine, entrances: dict[str, str]) -> None:
    for robot, room in entrances.items():
        if room not in mine.rooms:
            raise ConfigError(f"robot {robot}: entrance {room!r} is not a room of mine "
                              f"{mine.name} (exits: {', '.join(mine.exits)})")


def robot_ids(n: int) -> list[str]:
    """The ids `qlacs run` and `qlacs plan` give their robots: R1 ... Rn."""
    if n < 1:
        raise ConfigError(f"--robots {n}: at least 1 robot is needed")
    return [f"R{i + 1}" for i in range(n)]


def resolve_entrances(mine: Mine, robots: list[str], given: tuple[str, ...] = ()
                      ) -> dict[str, str]:
    """Start room per robot: the `--entrances` list in robot order, or the exits in turn."""
    if not given:
        return default_entrances(mine, robots)
    if len(given) != len(robots):
        raise ConfigError(f"--entrances gives {len(given)} room(s) for {len(robots)} robot(s)")
    entrances = dict(zip(robots, given))
    check_entrances(mine, entrances)
    return entrances
