"""Who hears whom underground: the `--comms` model of a mission. Pure (no I/O, no clock).

``--comms full`` (the default): every process hears every other, as the fleet has always
assumed. ``--comms visibility[:max=C,relays=K,fading=F,policy=P]``: the DARPA SubT simulator's
visibility model (osrf/subt at 083c6a8acb0c25aa1a35e34517e628cd3b52ae77):

- ``subt_ign/src/VisibilityRfModel.cc``, ``VisibilityModel::ComputeReceivedPower``: the
  received power is minus infinity (no link at all) when the visibility cost between the two
  radios is above ``commsCostMax``; at or below it the link exists, with a log-normal fading
  that grows with the range and the cost: off by default, ``fading=on`` (or ``fading=M``, the
  metres a unit of the mine's coordinates stands for) loses each message with SubT's
  probability (`qlacs_kernel.fading`; in `qlacs sim` only, `deploy.sim.radio`).
  ``subt_ign/launch/competition.ign`` and ``cloudsim_sim.ign`` set ``comms_cost_max`` to 10
  (the header's default is 15), hence `defaults.COMMS_COST_MAX`.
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
`drop_relay`'s rule. SubT's log-normal fading: behind ``fading=``, above.

The policy says what the cores make of the model: ``carry`` (the default, issue 15) keeps a
robot out of contact working and suspects it only once overdue (`qlacs_kernel.overdue`);
``recall`` is the fleet's policy before issue 15 (a vanished token is a death: the robot cut
off stops, is recalled, its rooms re-planned), kept as the comparator of experiments: the
cores then run exactly as under ``full`` while the radio model still applies.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Iterable, Mapping
from dataclasses import dataclass

from qlacs_kernel import defaults
from qlacs_kernel.errors import ConfigError
from qlacs_kernel.mine import Mine

FULL, VISIBILITY = "full", "visibility"
MODES = (FULL, VISIBILITY)
CARRY, RECALL = "carry", "recall"
POLICIES = (CARRY, RECALL)
_SETTINGS = "max=C, relays=K, fading=on|off|M, policy=carry|recall"
#: The name of the base station's radio among the radios `Radios.components` is given.
BASE = "base"


class CommsError(ConfigError):
    """A ``--comms`` text that does not parse; `why` is the problem alone (without the text)."""

    def __init__(self, text: str, why: str) -> None:
        self.why = why
        super().__init__(f"--comms {text!r}: {why}")


@dataclass(frozen=True, slots=True, kw_only=True)
class CommsSpec:
    """A parsed ``--comms``: the mode, and for visibility the cost limit, relays per robot, the
    fading (metres per unit of the mine's coordinates; 0: off) and the policy of the cores."""

    mode: str = defaults.COMMS
    max_cost: float = defaults.COMMS_COST_MAX
    relays: int = defaults.COMMS_RELAYS
    fading: float = 0.0
    policy: str = defaults.COMMS_POLICY

    @property
    def full(self) -> bool:
        return self.mode == FULL

    @property
    def carries(self) -> bool:
        """Whether the cores keep working out of contact (visibility, policy carry); False:
        they run as under full (a vanished token is a death), the radio model or not."""
        return not self.full and self.policy == CARRY

    @property
    def label(self) -> str:
        """The text that parses back to this spec (for replay commands); the fading and the
        policy only when not the default (the label's text before them is unchanged)."""
        if self.full:
            return FULL
        fade = "" if not self.fading else (",fading=on" if self.fading == defaults.FADING_METRES
                                           else f",fading={self.fading!r}")
        tail = "" if self.policy == defaults.COMMS_POLICY else f",policy={self.policy}"
        return f"{VISIBILITY}:max={self.max_cost:g},relays={self.relays}{fade}{tail}"


def parse_comms(text: str | None) -> CommsSpec:
    """``full`` (or nothing) or ``visibility[:max=C,relays=K,fading=on|off|M,policy=P]``
    (P: carry or recall); anything else is a one-line CommsError (a ConfigError) naming the
    problem."""
    raw = (text if text is not None else defaults.COMMS).strip()
    mode, _, tail = raw.partition(":")
    what = raw
    if mode not in MODES:
        raise CommsError(what, f"unknown mode {mode!r} (use full, or visibility[:{_SETTINGS}])")
    if mode == FULL:
        if tail:
            raise CommsError(what, "full takes no settings")
        return CommsSpec(mode=FULL)
    values: dict[str, float | int | str] = {}
    for part in tail.split(",") if tail else ():
        key, eq, value = (x.strip() for x in part.partition("="))
        if key not in ("max", "relays", "fading", "policy"):
            raise CommsError(what, f"unknown setting {part.strip()!r} (use {_SETTINGS})")
        if not eq:
            raise CommsError(what, f"{key} needs a value, e.g. {key}="
                              + {"max": "10", "relays": "2", "fading": "on",
                                 "policy": RECALL}[key])
        if key in values:
            raise CommsError(what, f"{key} is given twice")
        values[key] = (_policy(what, value) if key == "policy" else _fading(what, value)
                       if key == "fading" else _number(what, key, value))
    return CommsSpec(mode=VISIBILITY,
                     max_cost=float(values.get("max", defaults.COMMS_COST_MAX)),
                     relays=int(values.get("relays", defaults.COMMS_RELAYS)),
                     fading=float(values.get("fading", 0.0)),
                     policy=str(values.get("policy", defaults.COMMS_POLICY)))


def _policy(what: str, value: str) -> str:
    if value not in POLICIES:
        raise CommsError(what, f"policy {value!r} is not one (use carry: keep working out of "
                          "contact, or recall: stop when cut off and be recalled)")
    return value


def _fading(what: str, value: str) -> float:
    """``on`` (`defaults.FADING_METRES` a unit), ``off`` (0), or the metres per unit."""
    if value in ("on", "off"):
        return defaults.FADING_METRES if value == "on" else 0.0
    try:
        metres = float(value)
    except ValueError:
        metres = math.nan
    if not 0 < metres < math.inf:
        raise CommsError(what, f"fading needs on, off, or the metres one unit of the mine's "
                          f"coordinates stands for (more than 0), got {value!r}")
    return metres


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

    def components(self, radios: Mapping[str, str],
                   holds: Callable[[str, str], bool] | None = None) -> dict[str, str]:
        """Radio name -> the label of its mesh component (the first of its radios in the
        order given): two radios share a label when a chain of radios, each hop in range,
        joins them. `radios` maps each radio's name to its room; `holds(room, room)`, when
        given, must also allow a hop (SubT's fading: `qlacs_kernel.fading.Fading.holds`)."""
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
                if dist[at[i], at[j]] <= self.max_cost and (
                        holds is None or holds(radios[names[i]], radios[names[j]])):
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


def parse_comms_list(text: str) -> list[tuple[str, CommsSpec]]:
    """A comma-separated list of ``--comms`` texts, as an experiment's axis takes it:
    ``full,visibility:max=20,visibility:max=10,policy=recall``. A part that is a setting
    (``key=value``, not starting with a mode) belongs to the model before it; any other part
    begins a new model. Each (its text, its spec); a bad part is a one-line CommsError
    naming it."""
    items: list[str] = []
    for part in (x.strip() for x in text.split(",")):
        if part.partition(":")[0] in MODES or "=" not in part or not items:
            items.append(part)
        else:
            items[-1] += ("," if ":" in items[-1] else ":") + part
    out = [(item, parse_comms(item)) for item in items]
    seen: set[CommsSpec] = set()
    for item, spec in out:
        if spec in seen:
            raise CommsError(text, f"{item!r} is given twice")
        seen.add(spec)
    return out
