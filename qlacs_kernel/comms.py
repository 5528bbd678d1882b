"""Who hears whom underground: the `--comms` model of a mission. Pure (no I/O, no clock).

``--comms full`` (the default): every process hears every other, as the fleet has always
assumed. ``--comms visibility[:max=C,relays=K]``: the DARPA SubT simulator's visibility model
(osrf/subt at 083c6a8acb0c25aa1a35e34517e628cd3b52ae77):

- ``subt_ign/src/VisibilityRfModel.cc``, ``VisibilityModel::ComputeReceivedPower``: the
  received power is minus infinity (no link at all) when the visibility cost between the two
  radios is above ``commsCostMax``; at or below it the link exists (with a fading that grows
  with the cost, not modelled here). ``subt_ign/launch/competition.ign`` and
  ``cloudsim_sim.ign`` set ``comms_cost_max`` to 10 (the header's default is 15), hence
  `defaults.COMMS_COST_MAX`.
- ``subt_ign/src/VisibilityTable.cc``: the cost between two tiles is Dijkstra's over the
  visibility graph, whose edge costs are exactly the labels of the worlds' ``.dot`` files
  (`qlacs_kernel.mine_io` loads them as door costs; for other mines the door cost stands in).
  Here a radio is in a room and the cost is the mine's shortest-path cost between the rooms
  (`Mine.closure`, computed once per mine); two radios in one room cost 0.
- ``VisibilityTable::PopulateVisibilityInfoHelper``: through breadcrumbs (relays) "the cost of
  a route is the cost of its biggest hop", so a message passes when some chain of radios has
  every hop within the limit. SubT relays only through breadcrumbs; here, as a mesh radio
  would, messages also hop through robots. So who hears whom is the connected components of
  the graph "cost at most C" over every radio (`Radios.components`).

Radios: every robot (in the room it last reached), the base station at the mine's outside
(the portal: the coordinator's uplink; a SubT world's base station is its outside, `mine_io`),
and relays robots drop. The sensors process has none: it stands for each robot's own
instruments (`deploy.sim.radio`). A robot carries K relays and drops one by
`drop_relay`'s rule. Not modelled: SubT's log-normal fading and range loss.
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping
from dataclasses import dataclass

from qlacs_kernel import defaults
from qlacs_kernel.errors import ConfigError
from qlacs_kernel.mine import Mine

FULL, VISIBILITY = "full", "visibility"
MODES = (FULL, VISIBILITY)
#: The name of the base station's radio among the radios `Radios.components` is given.
BASE = "base"


class CommsError(ConfigError):
    """A ``--comms`` text that does not parse; `why` is the problem alone (without the text)."""

    def __init__(self, text: str, why: str) -> None:
        self.why = why
        super().__init__(f"--comms {text!r}: {why}")


@dataclass(frozen=True, slots=True, kw_only=True)
class CommsSpec:
    """A parsed ``--comms``: the mode, and for visibility the cost limit and relays per robot."""

    mode: str = defaults.COMMS
    max_cost: float = defaults.COMMS_COST_MAX
    relays: int = defaults.COMMS_RELAYS

    @property
    def full(self) -> bool:
        return self.mode == FULL

    @property
    def label(self) -> str:
        """The text that parses back to this spec (for replay commands)."""
        if self.full:
            return FULL
        return f"{VISIBILITY}:max={self.max_cost:g},relays={self.relays}"


def parse_comms(text: str | None) -> CommsSpec:
    """``full`` (or nothing) or ``visibility[:max=C,relays=K]``; anything else is a one-line
    CommsError (a ConfigError) naming the problem."""
    raw = (text if text is not None else defaults.COMMS).strip()
    mode, _, tail = raw.partition(":")
    what = raw
    if mode not in MODES:
        raise CommsError(what, f"unknown mode {mode!r} (use full, or visibility[:max=C,"
                          "relays=K])")
    if mode == FULL:
        if tail:
            raise CommsError(what, "full takes no settings")
        return CommsSpec(mode=FULL)
    values: dict[str, float | int] = {}
    for part in tail.split(",") if tail else ():
        key, eq, value = (x.strip() for x in part.partition("="))
        if key not in ("max", "relays"):
            raise CommsError(what, f"unknown setting {part.strip()!r} (use max=C, relays=K)")
        if not eq:
            raise CommsError(what, f"{key} needs a value, e.g. {key}="
                              f"{'10' if key == 'max' else '2'}")
        if key in values:
            raise CommsError(what, f"{key} is given twice")
        values[key] = _number(what, key, value)
    return CommsSpec(mode=VISIBILITY,
                     max_cost=float(values.get("max", defaults.COMMS_COST_MAX)),
                     relays=int(values.get("relays", defaults.COMMS_RELAYS)))


def _number(what: str, key: str, value: str) -> float | int:
    try:
        number = int(value) if key == "relays" else float(value)
    except ValueError:
        kind = "a whole number" if key == "relays" else "a number"
        raise CommsError(what, f"{key} needs {kind}, got {value!r}") from None
    if key == "max" and not 0 <= number < float("inf"):
        raise CommsError(what, f"max must be a finite cost of 0 or more, got {value!r}")
    if key == "relays" and number < 0:
        raise CommsError(what, f"relays must be 0 or more, got {value!r}")
    return number


class Radios:
    """The visibility model over one mine: which rooms hear each other, and the mesh
    components of a set of radios."""

    def __init__(self, mine: Mine, max_cost: float) -> None:
        self.mine = mine
        self.max_cost = max_cost
        self.base_room = mine.outside
        self._closure = mine.closure()  # all-pairs costs, once per mine (kept by the Mine)

    def cost(self, a: str, b: str) -> float:
        return self._closure.cost(a, b)

    def hears(self, a: str, b: str) -> bool:
        """Whether radios in rooms `a` and `b` hear each other directly."""
        return self._closure.cost(a, b) <= self.max_cost

    def components(self, radios: Mapping[str, str]) -> dict[str, str]:
        """Radio name -> the label of its mesh component (the first of its radios in the
        order given): two radios share a label when a chain of radios, each hop in range,
        joins them. `radios` maps each radio's name to its room."""
        names = list(radios)
        index = self._closure.index
        at = [index[radios[n]] for n in names]
        dist = self._closure.dist
        parent = list(range(len(names)))

        def root(i: int) -> int:
            while parent[i] != i:
                parent[i] = parent[parent[i]]
                i = parent[i]
            return i

        for i in range(len(names)):
            for j in range(i + 1, len(names)):
                if dist[at[i], at[j]] <= self.max_cost:
                    a, b = root(i), root(j)
                    if a != b:
                        parent[max(a, b)] = min(a, b)  # the first radio names the component
        return {n: names[root(i)] for i, n in enumerate(names)}

    def reaches_base(self, room: str, fixed: Iterable[str]) -> bool:
        """Whether a radio in `room` is in contact with the base station through the fixed
        radios alone (the base station and the relays in rooms `fixed`)."""
        radios = {BASE: self.base_room, **{f"relay{k}": r for k, r in enumerate(fixed)},
                  "here": room}
        labels = self.components(radios)
        return labels["here"] == labels[BASE]


def drop_relay(radios: Radios, fixed: Iterable[str], here: str, there: str, left: int) -> bool:
    """Whether a robot that goes from room `here` to the next room `there` drops a relay in
    `here` first: it has one `left`, `here` is in contact with base through the fixed radios
    (the base station and the relays in rooms `fixed`), `there` is not, and a relay in `here`
    would put `there` in contact (`there` hears `here`).

    Only fixed radios count: other robots move away, a relay stays. A relay that could not
    bridge the next door (a door costlier than the limit) is kept for a later one."""
    if left <= 0 or here == there:
        return False
    fixed = list(fixed)
    return (radios.reaches_base(here, fixed) and not radios.reaches_base(there, fixed)
            and radios.hears(here, there))
