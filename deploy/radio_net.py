"""The radio network of a real-process mission under ``--comms visibility``, as pure decisions:
where every radio lives (a network namespace, a bridge port, an address) and which bridge
ports may not talk to each other for given robot positions. No I/O: `deploy.radio_ns` does
the ``ip``/``nft`` calls, `deploy.radio_run` follows the robots and applies what this says.

Layout (one mission): the bridge in a namespace of its own; the base station's namespace
(the base router, the coordinator) on one port; each robot's namespace (its router, and the
sensors process that stands for its instruments) on one port each. Addresses are a private
/24 that exists only inside these namespaces, so no address of the machine is ever a target.
Who hears whom is `qlacs_kernel.comms.Radios.components`: two ports are cut (both directions
dropped at the bridge) exactly when their radios are in different mesh components, so a chain
of robots in range carries the traffic, each robot's router forwarding for the others; and
each namespace's guard resets its own TCP towards the radios it cannot reach (`unreachable`).
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field

from qlacs_kernel.comms import BASE, Radios
from qlacs_kernel.errors import ConfigError
from qlacs_kernel.fading import Fading
from qlacs_kernel.keys import natural_key

#: Each radio namespace's one interface, its port on the bridge (the radio).
RADIO_IF = "eth0"
#: The port every router listens on inside its own namespace (each has its own port space).
ROUTER_PORT = 7447
#: A /24 holds the base station and this many robots (.1 is the base, .2 and on the robots).
MAX_ROBOTS = 250
#: At most this many relays a robot (a namespace suffix, as a bridge port's name, is short).
MAX_RELAYS = 9
#: A radio pair whose frames fade less often than this has no fading rule on the bridge.
MIN_LOSS = 1e-6


@dataclass(frozen=True, slots=True)
class Radio:
    """One radio's place: its namespace, its port on the bridge, its address, and the unix
    socket its router also listens on (for the processes beside it, and for the launcher's
    watchers: a socket is a file, it never crosses the bridge)."""

    name: str
    netns: str
    port: str
    address: str
    socket: str

    @property
    def endpoint(self) -> str:
        return f"tcp/{self.address}:{ROUTER_PORT}"

    @property
    def local(self) -> str:
        return f"unixsock-stream/{self.socket}"


@dataclass(frozen=True, slots=True)
class NetPlan:
    """Every namespace, port and address of one mission's radios."""

    tag: str
    switch: str  # the bridge's namespace
    base: Radio
    robots: dict[str, Radio]
    #: The relay radios robots may drop (`--comms visibility:relays=K`): K per robot, named
    #: ``R1.relay1``..; each a router of its own in its own namespace, started at the drop.
    relays: dict[str, Radio] = field(default_factory=dict)

    @property
    def radios(self) -> list[Radio]:
        return [self.base, *self.robots.values(), *self.relays.values()]

    def relays_of(self, rid: str) -> list[str]:
        """Robot `rid`'s relays, in the order it drops them."""
        return [name for name in self.relays if name.split(".")[0] == rid]

    def relay_connects(self, name: str) -> tuple[str, ...]:
        """Whom relay `name`'s router dials: the base station, every robot, and every relay
        before it (the robots do not dial relays: each pair once, dialled again as the robots'
        are whenever the link comes back)."""
        order = list(self.relays)
        return (self.base.endpoint, *(r.endpoint for r in self.robots.values()),
                *(self.relays[x].endpoint for x in order[:order.index(name)]))

    def connects(self, rid: str) -> tuple[str, ...]:
        """Whom robot `rid`'s router dials: the base station and every robot before it (each
        pair once: Zenoh dials again, as configured, whenever the link comes back)."""
        order = list(self.robots)
        return (self.base.endpoint, *(self.robots[r].endpoint
                                      for r in order[:order.index(rid)]))


def dropped_relay(plan: NetPlan, rid: str, left: int) -> str | None:
    """The relay robot `rid` puts on the air by a drop that leaves it `left` (its first
    drop leaves K - 1: its first relay); None for a count it cannot have."""
    mine = plan.relays_of(rid)
    return mine[len(mine) - 1 - left] if 0 <= left < len(mine) else None


def plan_net(tag: str, net: tuple[int, int], robots: list[str], socket_dir: str,
             relays: int = 0) -> NetPlan:
    """The layout for `robots`, each carrying `relays` relay radios, under name `tag` (a
    few letters, unique on this machine) in the private network 10.`net[0]`.`net[1]`.0/24;
    unix sockets in `socket_dir` (short: a socket path is at most 107 bytes)."""
    if not tag.isalnum() or len(tag) > 6:
        raise ConfigError(f"radio tag {tag!r}: use at most 6 letters or digits")
    if len(robots) * (1 + relays) > MAX_ROBOTS or relays > MAX_RELAYS:
        raise ConfigError(f"--comms visibility with real processes: at most {MAX_ROBOTS} "
                          f"robots and relays (one private /24) and {MAX_RELAYS} relays a "
                          f"robot, not {len(robots)} robot(s) with {relays} relay(s) each")
    a, b = net
    if not (0 <= a <= 255 and 0 <= b <= 255):
        raise ConfigError(f"radio network 10.{a}.{b}.0/24 is not an address")
    longest = f"{socket_dir}/{max(robots, key=len, default='base')}.sock"
    if len(longest.encode()) > 107:
        raise ConfigError(f"radio socket directory {socket_dir}: too long for a unix socket")

    def radio(name: str, i: int, suffix: str) -> Radio:
        return Radio(name=name, netns=f"q{tag}{suffix}", port=f"q{tag}p{suffix}",
                     address=f"10.{a}.{b}.{i + 1}", socket=f"{socket_dir}/{name}.sock")

    n = len(robots)
    return NetPlan(tag=tag, switch=f"q{tag}sw", base=radio(BASE, 0, "b"),
                   robots={rid: radio(rid, i + 1, str(i + 1)) for i, rid in enumerate(robots)},
                   relays={f"{rid}.relay{k + 1}": radio(f"{rid}.relay{k + 1}",
                                                        n + 1 + i * relays + k, f"{i + 1}r{k + 1}")
                           for i, rid in enumerate(robots) for k in range(relays)})


def components(radios: Radios, at: Mapping[str, str], fading: Fading | None = None
               ) -> dict[str, str]:
    """Radio name -> its mesh component's label, for the base station and the robots in
    rooms `at` (robot -> the room it last reached); under `fading`, over the hops that hold."""
    return radios.components({BASE: radios.base_room, **at},
                             None if fading is None else fading.holds)


def fade_losses(plan: NetPlan, fading: Fading, at: Mapping[str, str],
                labels: Mapping[str, str], small: int, full: int
                ) -> dict[tuple[str, str], tuple[float, float]]:
    """SubT's fading on the bridge: per (ingress, egress) port pair of two radios in one
    component, the chance a frame of `small` and of `full` bytes is lost between them, as
    the simulator's radio takes it per message (`Fading.drop`: the route of the smallest
    biggest hop between the two). Pairs that lose less than `MIN_LOSS` are left out."""
    rooms = {BASE: fading.radios.base_room, **at}
    ports = {r.name: r.port for r in plan.radios}
    names = [n for n in ports if n in labels and n in rooms]
    out = {}
    for a in names:
        for b in names:
            if a == b or labels[a] != labels[b]:
                continue
            link = fading.link(rooms, a, b)
            p = (fading.drop_link(link, small), fading.drop_link(link, full))
            if max(p) >= MIN_LOSS:
                out[(ports[a], ports[b])] = p
    return out


def cut_ports(plan: NetPlan, labels: Mapping[str, str]) -> frozenset[tuple[str, str]]:
    """The (ingress, egress) bridge port pairs to drop: both directions between every two
    radios of `labels` (from `components`) in different components. A radio not in `labels`
    (a robot not yet placed or exited, a relay not dropped) is cut from nobody: nothing of it
    is on the air."""
    ports = {r.name: r.port for r in plan.radios}
    names = [n for n in ports if n in labels]
    cut = set()
    for i, x in enumerate(names):
        for y in names[i + 1:]:
            if labels[x] != labels[y]:
                cut |= {(ports[x], ports[y]), (ports[y], ports[x])}
    return frozenset(cut)


def unreachable(plan: NetPlan, labels: Mapping[str, str]) -> dict[str, frozenset[str]]:
    """Per radio namespace, the addresses it cannot reach now (in another component): its
    guard resets TCP to them at once, so both ends of a cut notice it, and closing a link
    never waits on data the radio swallowed (Zenoh sets a 10 s TCP linger: a router closing
    a cut link blocked one of its threads, and with it its other links, for seconds)."""
    radios = {r.name: r for r in plan.radios}
    out = {}
    for name, radio in radios.items():
        here = labels.get(name)
        out[radio.netns] = frozenset(
            other.address for n, other in radios.items()
            if here is not None and n in labels and labels[n] != here)
    return out


def parts(labels: Mapping[str, str]) -> str:
    """The components as one line, as the simulator logs them: ``R1+R2+base | R3``."""
    groups: dict[str, list[str]] = {}
    for name, label in labels.items():
        groups.setdefault(label, []).append(name)
    return " | ".join(sorted("+".join(sorted(g, key=natural_key)) for g in groups.values()))


class ContactClock:
    """Per robot, the time spent out of contact with the base station (the radio's truth:
    its robot's component is not the base station's), from the times it is given."""

    def __init__(self) -> None:
        self._away: dict[str, float] = {}  # robot -> out of contact since
        self.total: dict[str, float] = {}  # robot -> time out of contact so far

    def update(self, labels: Mapping[str, str], now: float) -> None:
        """The components at `now` (from `components`; robots missing are off the air)."""
        base = labels.get(BASE)
        for rid in sorted(set(labels) - {BASE} | set(self._away), key=natural_key):
            away = rid in labels and labels[rid] != base
            if away and rid not in self._away:
                self._away[rid] = now
            elif not away and rid in self._away:
                self.total[rid] = self.total.get(rid, 0.0) + now - self._away.pop(rid)

    def away(self) -> list[str]:
        return sorted(self._away, key=natural_key)

    def finish(self, robots: list[str], now: float) -> dict[str, float]:
        """Every robot's time out of contact, those still away counted until `now`."""
        self.update({}, now)
        return {r: round(self.total.get(r, 0.0), 3) for r in robots}
