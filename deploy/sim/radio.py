"""The radios of a `qlacs sim` mission under ``--comms visibility`` (`qlacs_kernel.comms`):
where each radio is, which processes share a mesh component, and what their liveliness views
make of contact breaking and healing.

Where a radio is: the coordinator's and any other process's (an attacker of a ``byzantine``
fault) at the base station, in the mine's outside; the sensors process has none (`UNWIRED`); a
robot's in the room its core last reached (`run.path`, or its entrance before it moved), while
its process is up or frozen (a killed robot's radio is gone, an exited one is at base or idle);
relays where robots dropped them: the robot's core decides (`robot_agent.relays`, by
`comms.drop_relay`'s rule) and announces it (`RelayDropped`), and the relay is there from that
put on. Components are computed again whenever one of these changes.

`network.Links.connected` then holds only within a component: a message is sent, and arrives,
only while its two ends share one. Liveliness follows the rules of a cut (`deploy.sim.network`):
when two processes fall apart, each sees the other's tokens vanish after a lease notice (the
side without the base station up to `cut_lag_s` later), unless contact came back meanwhile;
back in contact, the tokens reappear after a relink delay.

With ``fading=`` on (`qlacs_kernel.fading`), `fade` gives `network.Links` the chance that one
message from a node to another in its component is lost. Per (sender, receiver) pair, once per
message and receiver: the simulator joins radios into components but does not route a message
over one chain of them, so there is no hop-by-hop path to apply a drop to; SubT's own model
does the same (``ComputeReceivedPower`` is one power per pair, over the route of the smallest
biggest hop: its cost, its longest hop as the range, the radios crossed: `Fading.link`).
Processes at base share the base station's radio (no fading between them); the sensors have
no radio. A hop whose mean power is below the noise floor is no link at all (`Fading.holds`):
the components leave it out, so such a link breaks as a cut does, tokens and all. Fading
drops messages (puts) only, as ``--net loss`` does: not liveliness tokens, whose declarations
ride Zenoh's reliable transport (a lost packet is sent again by it, and a link too faded to
carry its keep-alives closes: the cut above), nor query replies.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

from qlacs_kernel import protocol as p
from qlacs_kernel.comms import BASE, Radios
from qlacs_kernel.fading import Fading

#: Roles with no radio of their own, heard by everyone: the sensors process answers each robot
#: with what its own instruments read in its room (ground truth, noise and that robot's sensor
#: faults), so a robot reads its sensors wherever it is; only results travel by radio.
UNWIRED = ("sensors",)

if TYPE_CHECKING:
    from deploy.sim.world import Node, World


class Air:
    """The radio state of one simulated mission; `place` after a node acted or changed state."""

    def __init__(self, world: World, radios: Radios, fading: float = 0.0) -> None:
        self.world = world
        self.radios = radios
        self._fading = Fading(radios, fading) if fading else None
        self._rooms: dict[str, str] = {}  # radio -> its room, as the components were computed
        self._links: dict[tuple[str, str], tuple[float, float, int]] = {}  # of those rooms
        if self._fading is not None:
            world.links.fade = self.fade
        self.at: dict[str, str] = {}  # robot -> the room its radio is in
        self.relays: list[tuple[str, str, float]] = []  # (robot, room, time) dropped
        self._dropped = False  # a relay dropped since the components were computed
        world.observers.append(self._saw)
        self._apart: dict[tuple[str, str], float] = {}  # (watcher, owner) -> apart since
        self._away: dict[str, float] = {}  # robot -> out of contact with base since
        self.out_of_contact_s: dict[str, float] = {}  # robot -> time apart from base so far
        self._parts = ""

    def place(self, node: Node) -> None:
        """Note where `node`'s radio is now; on a change (or a relay dropped), work out the
        components again."""
        if node.role != "robot":
            return
        room = None
        if node.state in ("up", "frozen") and node.core is not None:
            path = node.core.run.path
            room = path[-1] if path else node.core.entrance
        old = self.at.get(node.name)
        if room == old and not self._dropped:
            return
        if room is None:
            self.at.pop(node.name, None)
        else:
            self.at[node.name] = room
        self._dropped = False
        self._recompute()

    def _saw(self, what: str, node: str, key: str, payload: bytes, now: float) -> None:
        """A robot's own put announcing a relay it dropped: the relay is in that room now."""
        w = self.world
        if (what != "put" or b"robot.relay-dropped" not in payload or w.nodes[node].role != "robot"
                or key != w.keys.robot_event(node)):
            return
        msg = p.decode(payload).msg
        if isinstance(msg, p.RelayDropped) and msg.robot == node:
            self.relays.append((node, msg.room, now))
            self._dropped = True
            w.record(f"{node} drops a relay in {msg.room}")

    def _recompute(self) -> None:
        w = self.world
        radios = {BASE: self.radios.base_room,
                  **{f"relay{k}": room for k, (_, room, _) in enumerate(self.relays)},
                  **self.at}
        comps = self.radios.components(
            radios, None if self._fading is None else self._fading.holds)
        self._rooms, self._links = radios, {}
        labels = {n.name: comps[n.name] if n.role == "robot" else comps[BASE]
                  for n in w.nodes.values()
                  if n.role not in UNWIRED and (n.role != "robot" or n.name in self.at)}
        old, w.links.radio = w.links.radio or {}, labels
        parts = " | ".join(sorted("+".join(sorted(n for n, c in labels.items() if c == label))
                                  for label in set(labels.values())))
        if parts != self._parts:
            self._parts = parts
            w.record(f"radio {parts}")
        self._contact(labels, comps[BASE])
        for watcher in w.nodes.values():
            for owner in w.nodes.values():
                if watcher is owner:
                    continue
                pair = (watcher.name, owner.name)
                was, now = _apart(old, *pair), _apart(labels, *pair)
                if now and not was:
                    self._apart[pair] = w.now
                    lag = w.links.lease_notice()
                    if labels.get(watcher.name) != comps[BASE]:
                        lag += w.links.cut_lag()  # the side without the base station: late
                    w.at(w.now + lag, self._vanish, pair, w.now)
                elif was and not now:
                    self._apart.pop(pair, None)
                    w.at(w.now + w.links.relink(), self._rejoin, pair)

    def _contact(self, labels: dict[str, str], base: str | None) -> None:
        """Per robot, the time spent out of contact with the base station."""
        now = self.world.now
        for rid in sorted(set(self.at) | set(self._away)):
            away = rid in self.at and labels.get(rid) != base
            if away and rid not in self._away:
                self._away[rid] = now
            elif not away and rid in self._away:
                since = self._away.pop(rid)
                self.out_of_contact_s[rid] = self.out_of_contact_s.get(rid, 0.0) + now - since

    def fade(self, src: str, dst: str, size: int) -> float:
        """The chance a `size`-byte message from node `src` to node `dst` (in one component)
        is lost to SubT's fading."""
        a, b = self._radio(src), self._radio(dst)
        if a is None or b is None or a == b:
            return 0.0
        link = self._links.get((a, b))
        if link is None:
            link = self._links[(a, b)] = self._fading.link(self._rooms, a, b)
        return self._fading.drop_link(link, size)

    def _radio(self, name: str) -> str | None:
        """The radio a node speaks through, as the components were computed (a node that was
        not there then, as an attacker started since, is on no radio: `Links.connected`)."""
        if name not in (self.world.links.radio or {}):
            return None
        return name if self.world.nodes[name].role == "robot" else BASE

    def finish(self) -> dict:
        """What the radios did in the mission (for the outcome); under fading, how many
        deliveries it dropped."""
        self._contact({}, None)
        out = {"relays": [list(x) for x in self.relays],
               "out_of_contact_s": {r: round(t, 6) for r, t in
                                    sorted(self.out_of_contact_s.items())}}
        if self._fading is not None:
            out["faded"] = self.world.links.faded
        return out

    def _vanish(self, pair: tuple[str, str], since: float) -> None:
        if self._apart.get(pair) != since:
            return  # back in contact meanwhile (perhaps apart again since)
        watcher, owner = pair
        for key in list(self.world.nodes[owner].tokens):
            self.world._see(watcher, key, False)

    def _rejoin(self, pair: tuple[str, str]) -> None:
        w = self.world
        watcher, owner = pair
        node = w.nodes[owner]
        if pair in self._apart or node.state not in ("up", "frozen"):
            return
        if w.links.connected(owner, watcher):
            for key in list(node.tokens):
                w._see(watcher, key, True)


def _apart(labels: dict[str, str], a: str, b: str) -> bool:
    la, lb = labels.get(a), labels.get(b)
    return la is not None and lb is not None and la != lb
