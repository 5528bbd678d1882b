"""SubT's log-normal fading: the chance that one message between two radios in contact is
lost, from their range, the visibility cost between them and the message's size. Pure (no
I/O, no clock, no draw: the caller draws against the probability).

The model, from osrf/subt (citations by file and the commit read):

- ``subt_ign/src/VisibilityRfModel.cc`` (0551bdaf8a46231c0f5bf714addf298482f982ec),
  ``VisibilityModel::ComputeReceivedPower``: no link above ``comms_cost_max`` (the rule
  `qlacs_kernel.comms` already applies); within it the fading exponent grows by
  ``visibility_cost_to_fading_exponent`` per unit of the route's visibility cost, and the range
  is the straight distance between the radios, or through breadcrumbs the greatest distance of
  a single hop of the route, with the number of breadcrumbs crossed.
- ``subt-communication/subt_rf_interface/src/subt_rf_model.cpp``
  (402d01339053b560128826dd6e2fb4a7a451b78f), ``log_normal_v2_received_power``: nothing
  beyond ``max_range``; else the mean received power is ``tx_power - (L0 + 10 * exponent *
  log10(scaling_factor * (range + hops * range_per_hop)))``, returned with ``sigma`` as the
  second field, which ``rf_power`` (``subt_rf_interface.h``) names the *variance*.
- ``subt-communication/subt_communication_model/src/subt_communication_model.cpp``
  (03f9ed9252ceeda2c18a609cb13a158dff7c77fa), ``attempt_send``: the received power is drawn
  from a normal law of that mean and standard deviation ``sqrt(variance)`` (so SubT's "sigma"
  of 10 fades by sqrt(10) = 3.16 dB, not 10 dB), BER = erfc(sqrt(P/N)) for QPSK (P, N in
  watts), and the packet is dropped with probability 1 - (1 - BER)^bytes (bytes, not bits, as
  SubT wrote it).
- The values: ``subt_ign/launch/world_common_defs.rb``
  (e585b56ac004e036ed4bc680377440c26ab9179f), the comms block every competition launch file
  includes: tx_power 20 dBm, noise_floor -90 dBm, L0 40, sigma 10, max_range 500 m,
  visibility_cost_to_fading_exponent 0.2, comms_cost_max 10; fading_exponent 2.5,
  scaling_factor 1.0, range_per_hop 2.0 for tunnel and urban worlds (cave worlds: 1.5, 0.55,
  2.0; not used here: only mines with coordinates fade, and no SubT cave map has any).

Here SubT's two draws (a normal one for the power, a uniform one for the drop) are one: the
probability that a message is lost is the drop probability averaged over the normal law
(`drop_probability`, a fixed rule of 121 points over +-6 standard deviations), and the caller
draws one uniform number against it. The same law per message, and no logarithm of a random
number, so the same seed draws the same on any machine (`deploy.sim.network`). SubT's own
draw, ``(rand() % 1000) / 1000.0 > p``, also drops one packet in a thousand whatever the power
(a draw of 0.0 is never above p); that quirk is not copied.

A radio sits in a room; the range is the Euclidean distance between the rooms' coordinates
times the metres one unit of the mine's coordinates stands for (`--comms ...,fading=M`;
``fading=on``: `defaults.FADING_METRES`). SubT's ``.dot`` maps give no positions (their labels
are ids, tile types and names: `qlacs_kernel.mine_io`), so a mine without coordinates for every
room and the outside cannot fade (`check_mine`, one line).
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from functools import lru_cache
from typing import TYPE_CHECKING

from qlacs_kernel.errors import ConfigError

if TYPE_CHECKING:
    from qlacs_kernel.comms import Radios
    from qlacs_kernel.mine import Mine

TX_POWER_DBM = 20.0
NOISE_FLOOR_DBM = -90.0
L0_DB = 40.0
FADING_EXPONENT = 2.5  # tunnel and urban worlds
SCALING_FACTOR = 1.0
RANGE_PER_HOP_M = 2.0
SIGMA = 10.0  # SubT's "sigma": the variance of the received power (dB squared)
COST_TO_EXPONENT = 0.2
MAX_RANGE_M = 500.0

# The normal law of the fading, as points z (standard deviations) and weights summing to 1.
_STEP = 0.1
_RAW = [(k * _STEP, math.exp(-0.5 * (k * _STEP) ** 2)) for k in range(-60, 61)]
_NODES = tuple((z, w / sum(x for _, x in _RAW)) for z, w in _RAW)


def received_dbm(range_m: float, cost: float, hops: int = 0) -> float:
    """SubT's mean received power (dBm) over `range_m` metres, at visibility cost `cost`,
    through `hops` radios in between (``log_normal_v2_received_power``)."""
    if range_m > MAX_RANGE_M:
        return -math.inf
    exponent = FADING_EXPONENT + COST_TO_EXPONENT * cost
    adjusted = SCALING_FACTOR * (range_m + hops * RANGE_PER_HOP_M)
    if adjusted <= 0.0:
        return math.inf  # one spot: log10(0) is minus infinity in C, no loss at all
    return TX_POWER_DBM - (L0_DB + 10.0 * exponent * math.log10(adjusted))


def packet_drop(rx_dbm: float, nbytes: int) -> float:
    """``attempt_send``'s drop probability of an `nbytes` message received at `rx_dbm`."""
    if nbytes <= 0:
        return 0.0
    return -math.expm1(nbytes * _log_keep(rx_dbm))


def _log_keep(rx_dbm: float) -> float:
    """log(1 - BER) of one byte received at `rx_dbm` (SubT: BER per byte, QPSK)."""
    if rx_dbm == math.inf:
        return 0.0
    if rx_dbm == -math.inf:
        return -math.inf
    ber = math.erfc(math.sqrt(10.0 ** ((rx_dbm - NOISE_FLOOR_DBM) / 10.0)))
    return -math.inf if ber >= 1.0 else math.log1p(-ber)


@lru_cache(maxsize=1 << 12)
def _fades(range_m: float, cost: float, hops: int) -> tuple[tuple[float, float], ...]:
    """(weight, log(1 - BER)) at each point of the normal law of the received power."""
    mean = received_dbm(range_m, cost, hops)
    if math.isinf(mean):
        return ((1.0, _log_keep(mean)),)
    std = math.sqrt(SIGMA)
    return tuple((w, _log_keep(mean + std * z)) for z, w in _NODES)


@lru_cache(maxsize=1 << 14)
def drop_probability(range_m: float, cost: float, hops: int, nbytes: int) -> float:
    """The chance an `nbytes` message is lost over that link, the fading included."""
    if nbytes <= 0:
        return 0.0
    fades = _fades(range_m, cost, hops)
    return min(1.0, sum((-w * math.expm1(nbytes * keep) for w, keep in fades if keep), 0.0))


def check_mine(mine: Mine) -> None:
    """A mine fades only when every room and the outside has coordinates (one line if not)."""
    missing = [r for r in (mine.outside, *mine.rooms) if r not in mine.coords]
    if missing:
        raise ConfigError(f"--comms ...,fading: mine {mine.name} has no coordinates for "
                          f"{len(missing)} of its {len(mine.rooms) + 1} rooms and outside "
                          f"(e.g. {missing[0]!r}; a SubT .dot map gives none), so no range")


class Fading:
    """SubT's fading over the radios of one mine: `link` and `drop` for two radios in one
    mesh component, given where every radio is."""

    def __init__(self, radios: Radios, metres: float) -> None:
        check_mine(radios.mine)
        self.radios = radios
        self.metres = metres
        self.xy = radios.mine.coords

    def distance_m(self, a: str, b: str) -> float:
        (xa, ya), (xb, yb) = self.xy[a], self.xy[b]
        return self.metres * math.hypot(xa - xb, ya - yb)

    def holds(self, a: str, b: str) -> bool:
        """Whether a link between radios in rooms `a` and `b` stays up under the fading: in
        range (`Radios.hears`) and its mean received power at or above the noise floor. Below
        it a byte is lost more often than erfc(1) = 16 %: a message of a few hundred bytes
        all but never passes, nor do most keep-alives of a few bytes, so Zenoh's link
        would miss its lease and close (a cut, as `deploy.sim.radio` models one), not stay
        up with its tokens while everything sent on it is lost."""
        if not self.radios.hears(a, b):
            return False
        return received_dbm(self.distance_m(a, b), self.radios.cost(a, b)) >= NOISE_FLOOR_DBM

    def link(self, rooms: Mapping[str, str], a: str, b: str) -> tuple[float, float, int]:
        """(range in metres, cost, radios crossed) of the route SubT's table would take from
        radio `a` to radio `b` (`rooms`: each radio's room): the route of the smallest biggest
        hop cost, and of those the fewest hops (``PopulateVisibilityInfoHelper``: the direct
        link wins a tie), over hops that `holds`; its range is its longest hop. Raises
        ValueError when there is none."""
        names = list(rooms)
        cost = self.radios.cost
        limit = self.radios.max_cost
        hop = {(u, v): cost(rooms[u], rooms[v]) for u in names for v in names
               if u != v and self.holds(rooms[u], rooms[v])}
        for bound in sorted({c for c in hop.values() if c <= limit}):
            path = _fewest_hops(names, a, b, lambda u, v, t=bound: hop.get((u, v), t + 1) <= t)
            if path is not None:
                steps = list(zip(path, path[1:]))
                return (max(self.distance_m(rooms[u], rooms[v]) for u, v in steps),
                        max(hop[s] for s in steps), len(path) - 2)
        raise ValueError(f"radios {a} and {b} are not in range of each other")

    def drop(self, rooms: Mapping[str, str], a: str, b: str, nbytes: int) -> float:
        """The chance an `nbytes` message from radio `a` to radio `b` is lost."""
        return self.drop_link(self.link(rooms, a, b), nbytes)

    @staticmethod
    def drop_link(link: tuple[float, float, int], nbytes: int) -> float:
        return drop_probability(*link, nbytes)


def _fewest_hops(names: list[str], a: str, b: str, ok) -> list[str] | None:
    """The path of fewest hops from `a` to `b` over the pairs `ok` allows (breadth first, in
    the order of `names`: deterministic), or None."""
    before: dict[str, str | None] = {a: None}
    frontier = [a]
    while frontier and b not in before:
        nxt = []
        for u in frontier:
            for v in names:
                if v not in before and v != u and ok(u, v):
                    before[v] = u
                    nxt.append(v)
        frontier = nxt
    if b not in before:
        return None
    path = [b]
    while (prev := before[path[-1]]) is not None:
        path.append(prev)
    return path[::-1]
