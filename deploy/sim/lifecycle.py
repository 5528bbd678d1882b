"""What happens to the simulated processes and links (`deploy.sim.world`): crashes and
restarts, freezes and thaws, cuts and heals, and what each node sees of the others' liveliness
tokens, by Zenoh's rules (`deploy.sim.network`)."""

from __future__ import annotations

from typing import TYPE_CHECKING

from deploy.sim.network import intersects
from qlacs_kernel import effects as fx

if TYPE_CHECKING:
    from deploy.sim.world import Node

RESTART_S = 1.0  # a killed coordinator or sensors process is running again after this


class Lifecycle:
    """Process and link faults of `World` (a mixin: it shares the world's state)."""

    def crash(self, name: str, restart: bool) -> None:
        node = self.nodes[name]
        if node.state in ("crashed", "exited", "down", "restarting"):
            return
        self.record(f"{name} crash")
        node.state = "crashed"
        self._gone(node, crash=True)
        if self.air is not None:
            self.air.place(node)  # a killed robot's radio is gone
        if restart and not self.stopping:
            node.state = "restarting"
            self.at(self.now + RESTART_S, self.start, name)
        else:
            self.running -= 1

    def freeze(self, name: str, span: float) -> None:
        node = self.nodes[name]
        if node.state != "up":
            return
        self.record(f"{name} freeze {span!r}")
        node.state, node.frozen_at = "frozen", self.now
        lease = self.profile.lease_s
        if span > lease * 0.76:
            # Its links time out after its lease: from then on nothing reaches it, and the
            # others see its tokens vanish.
            self.at(self.now + self.links.lease_notice(lease), self._isolate, name,
                    node.frozen_at)
        self.at(self.now + span, self.thaw, name, node.frozen_at)

    def hang(self, name: str, span: float | None) -> None:
        """The robot's loop hangs while its Zenoh session lives on (whose own threads keep
        its lease): it takes in, decides and sends nothing, and its tokens stay up. Thawed
        after `span` (None: never, until the mission ends)."""
        node = self.nodes[name]
        if node.state != "up":
            return
        self.record(f"{name} hang {span!r}")
        node.state, node.frozen_at = "frozen", self.now
        if span:
            self.at(self.now + span, self.thaw, name, node.frozen_at)

    def _isolate(self, name: str, since: float) -> None:
        node = self.nodes[name]
        if node.state != "frozen" or node.frozen_at != since:
            return
        self.links.cut.append(frozenset({name}))
        for other in self.nodes.values():
            if other.name != name:
                for key in node.tokens:
                    self._see(other.name, key, False)

    def thaw(self, name: str, since: float) -> None:
        node = self.nodes[name]
        if node.state != "frozen" or node.frozen_at != since:
            return
        self.record(f"{name} thaw")
        node.state = "up"
        queued, node.queued = node.queued, []
        isolated = frozenset({name}) in self.links.cut
        self.deliver(name, fx.Resumed(round(self.now - since, 9)))
        if isolated:
            # Our own side of the timed-out links: every other token vanishes, then comes
            # back once the links are up again.
            for other in self.nodes.values():
                if other.name != name:
                    for key in other.tokens:
                        self._see(name, key, False)
            self.at(self.now + self.links.relink(), self._relink, name)
        for event in queued:
            self.deliver(name, event)

    def _relink(self, name: str) -> None:
        cut = frozenset({name})
        if cut in self.links.cut:
            self.links.cut.remove(cut)
        self._refresh_tokens()

    def cut(self, group: frozenset[str], span: float) -> None:
        self.record(f"cut {'+'.join(sorted(group))} {span!r}")
        self.links.cut.append(group)
        with_coordinator = "coordinator" in group
        for watcher in self.nodes.values():
            for owner in self.nodes.values():
                if (watcher.name in group) == (owner.name in group):
                    continue
                lag = self.links.lease_notice()
                if (watcher.name in group) != with_coordinator:
                    lag += self.links.cut_lag()  # the side without the coordinator: late
                for key in owner.tokens:
                    self.at(self.now + lag, self._cut_notice, watcher.name, key, group)
        if span > 0:
            self.at(self.now + span, self.heal, group)

    def _cut_notice(self, watcher: str, key: str, group: frozenset[str]) -> None:
        if group in self.links.cut:
            self._see(watcher, key, False)

    def heal(self, group: frozenset[str]) -> None:
        if group in self.links.cut:
            self.record(f"heal {'+'.join(sorted(group))}")
            self.links.cut.remove(group)
            self.at(self.now + self.links.relink(), self._refresh_tokens)

    def _refresh_tokens(self) -> None:
        """Tokens that are there and reachable become visible again."""
        for owner in self.nodes.values():
            if owner.state in ("up", "frozen"):
                for key in owner.tokens:
                    for watcher in self.nodes.values():
                        if self.links.connected(owner.name, watcher.name):
                            self._see(watcher.name, key, True)

    def _gone(self, node: Node, crash: bool) -> None:
        """A process ended: its tokens vanish for everyone, its queries end."""
        for key in node.tokens:
            for watcher in self.nodes.values():
                delay = self.links.crash_notice() if crash else self.links.latency()
                self.notice(watcher.name, key, False, delay)
        self._drop_tokens(node)
        node.wake_token += 1  # its pending wake-up is void
        node.wake_pending = None
        self._visible.pop(node.name, None)  # what it saw dies with it
        for run in node.queries:
            run.done = True
        node.queries = []

    def _drop_tokens(self, node: Node) -> None:
        """The process holds no token any more (only processes up or frozen hold any)."""
        for key in node.tokens:
            self._holders[key] -= 1
        node.tokens = []

    def notice(self, watcher: str, key: str, alive: bool, delay: float) -> None:
        """`watcher` learns of token `key`'s coming or going `delay` from now, never before it
        learns of what that token did earlier: Zenoh sends a token's declaration and its
        withdrawal down one link, in order. (Drawn apart, a crash's notice overtook a late
        declaration: the coordinator saw neither, and counted a dead robot alive for ever.)"""
        last = self._noticed.get((watcher, key), 0.0)
        t = max(self.now + delay, last + 1e-7)
        self._noticed[(watcher, key)] = t
        self.at(t, self._see, watcher, key, alive, True)

    def _see(self, watcher: str, key: str, alive: bool, in_order: bool = False) -> None:
        """(`in_order`: a notice of `notice`, which its token's withdrawal, if any, follows.)"""
        w = self.nodes[watcher]
        if w.state in ("crashed", "exited", "down", "restarting"):
            return  # (restarting: found by the campaign, a token seen then was never told)
        if alive and not in_order and not self._holders.get(key):
            return  # withdrawn meanwhile
        if not any(intersects(expr, key) for expr in w.watches):
            return
        seen = self._visible.setdefault(watcher, {})
        if seen.get(key, False) == alive:
            return
        seen[key] = alive
        self.record(f"{watcher} sees {key} {'up' if alive else 'down'}")
        self.deliver(watcher, fx.Liveliness(key, alive))
