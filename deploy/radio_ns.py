"""The ``ip`` and ``nft`` calls behind `deploy.radio_net`'s layout: make the namespaces, the
bridge and its ports, load the bridge filter, replace its set of cut port pairs, and delete
everything again. Each call is one short command; what they do is decided in `radio_net`.

The filter (nftables, bridge family, in the bridge's namespace): a set of (ingress port,
egress port) pairs and one rule dropping every frame whose pair is in it, ARP included, so a
cut pair cannot even find each other. A new cut set replaces the old one in one transaction.
And in each radio's namespace a guard (inet family): TCP towards the addresses it cannot
reach now is reset at once, locally (`radio_net.unreachable` says why).
"""

from __future__ import annotations

import logging
import os
import re
import shutil
import subprocess
from collections.abc import Iterable, Mapping

from deploy.radio_net import RADIO_IF, NetPlan
from qlacs_kernel.errors import ConfigError

log = logging.getLogger(__name__)

TABLE = "qlacs"  # the nft table (bridge family) in the bridge's namespace
SMALL_FRAME = 256  # bytes: frames up to this size fade as small ones (acks, keep-alives)
FADE_SCALE = 1_000_000  # a frame's chance of loss, in parts of this
_RULES = f"""table bridge {TABLE} {{
  set cut {{
    type ifname . ifname
  }}
  chain radio {{
    type filter hook forward priority 0; policy accept;
    meta iifname . meta oifname @cut drop
  }}
  counter faded {{ }}
  chain fade {{
    type filter hook forward priority 1; policy accept;
  }}
}}
"""


#: Each radio namespace's guard (inet family): TCP to an address in `cut` is reset here.
_GUARD = f"""table inet {TABLE} {{
  set cut {{
    type ipv4_addr
  }}
  chain out {{
    type filter hook output priority 0; policy accept;
    ip daddr @cut meta l4proto tcp reject with tcp reset
  }}
}}
"""


def missing() -> str | None:
    """What `qlacs run --comms visibility` needs and this machine lacks, or None."""
    if os.geteuid() != 0:
        return "root (it makes network namespaces and a bridge filter)"
    for tool, package in (("ip", "iproute2"), ("nft", "nftables")):
        if shutil.which(tool) is None:
            return f"the {tool} command (apt-get install {package})"
    return None


def _run(*argv: str, stdin: str | None = None) -> None:
    done = subprocess.run(argv, input=stdin, capture_output=True, text=True)
    if done.returncode != 0:
        raise ConfigError(f"{' '.join(argv[:6])}: {done.stderr.strip() or 'failed'}")


class RadioNamespaces:
    """The namespaces of one `NetPlan`, made by `build` and all deleted by `close` (also
    after a failed build: it deletes what it made)."""

    def __init__(self, plan: NetPlan) -> None:
        self.plan = plan
        self._made: list[str] = []
        self.cut: frozenset[tuple[str, str]] = frozenset()
        self.guards: dict[str, frozenset[str]] = {}  # netns -> addresses it resets
        self.losses: dict[tuple[str, str], tuple[float, float]] = {}  # the fading's rules

    def build(self) -> None:
        p = self.plan
        try:
            self._netns(p.switch)
            _run("ip", "-n", p.switch, "link", "add", "br0", "type", "bridge")
            _run("ip", "-n", p.switch, "link", "set", "br0", "up")
            for radio in p.radios:
                self._netns(radio.netns)
                _run("ip", "link", "add", radio.port, "type", "veth", "peer", "name", RADIO_IF,
                     "netns", radio.netns)
                _run("ip", "link", "set", radio.port, "netns", p.switch)
                _run("ip", "-n", p.switch, "link", "set", radio.port, "master", "br0", "up")
                _run("ip", "-n", radio.netns, "addr", "add", f"{radio.address}/24", "dev", RADIO_IF)
                _run("ip", "-n", radio.netns, "link", "set", RADIO_IF, "up")
                _run("ip", "-n", radio.netns, "link", "set", "lo", "up")
                _run("ip", "netns", "exec", radio.netns, "nft", "-f", "-", stdin=_GUARD)
            _run("ip", "netns", "exec", p.switch, "nft", "-f", "-", stdin=_RULES)
        except BaseException:
            self.close()
            raise

    def _netns(self, name: str) -> None:
        _run("ip", "netns", "add", name)
        self._made.append(name)

    def prefix(self, netns: str) -> list[str]:
        """The command prefix that runs a program in namespace `netns`."""
        return ["ip", "netns", "exec", netns]

    def apply(self, cut: Iterable[tuple[str, str]],
              guards: Mapping[str, frozenset[str]]) -> int:
        """Make `cut` the set of dropped (ingress, egress) pairs, both directions of a link
        each, and `guards` (netns -> addresses) what each namespace resets; the bridge
        first, then the guards. Returns how many links changed (broken or healed)."""
        new = frozenset(cut)
        changed = len({frozenset(pair) for pair in new ^ self.cut})
        if changed:
            pairs = ", ".join(f'"{a}" . "{b}"' for a, b in sorted(new))
            self._set(self.plan.switch, "bridge", pairs)
            self.cut = new
        for netns, addresses in guards.items():
            if addresses != self.guards.get(netns, frozenset()):
                self._set(netns, "inet", ", ".join(sorted(addresses)))
                self.guards[netns] = addresses
        return changed

    def fade(self, losses: Mapping[tuple[str, str], tuple[float, float]]) -> None:
        """Make `losses` ((ingress, egress) port pair -> chance a small frame, and a full
        one, is dropped: `radio_net.fade_losses`) the fading chain's rules, in one
        transaction: a uniform draw per frame (nft's `numgen random`) against the pair's
        chance for its size."""
        losses = dict(losses)
        if losses == self.losses:
            return
        body = f"flush chain bridge {TABLE} fade\n"
        for (a, b), (small, full) in sorted(losses.items()):
            for size, p in ((f"meta length <= {SMALL_FRAME}", small),
                            (f"meta length > {SMALL_FRAME}", full)):
                n = round(p * FADE_SCALE)
                if n > 0:
                    body += (f'add rule bridge {TABLE} fade meta iifname "{a}" meta oifname '
                             f'"{b}" {size} numgen random mod {FADE_SCALE} < {n} '
                             'counter name "faded" drop\n')
        _run("ip", "netns", "exec", self.plan.switch, "nft", "-f", "-", stdin=body)
        self.losses = losses

    def faded(self) -> int:
        """Frames the fading chain dropped so far (its named counter: it outlives the rules
        each move replaces)."""
        out = subprocess.run(["ip", "netns", "exec", self.plan.switch, "nft", "list", "counter",
                              "bridge", TABLE, "faded"], capture_output=True, text=True)
        got = re.search(r"packets (\d+)", out.stdout)
        return int(got.group(1)) if got else 0

    def _set(self, netns: str, family: str, elements: str) -> None:
        """Replace the `cut` set of the table of `family` in `netns`, in one transaction."""
        body = f"flush set {family} {TABLE} cut\n"
        if elements:
            body += f"add element {family} {TABLE} cut {{ {elements} }}\n"
        _run("ip", "netns", "exec", netns, "nft", "-f", "-", stdin=body)

    def pids(self) -> list[int]:
        """Processes still running in any of these namespaces."""
        found: list[int] = []
        for ns in self._made:
            out = subprocess.run(["ip", "netns", "pids", ns], capture_output=True, text=True)
            found += [int(x) for x in out.stdout.split()]
        return found

    def close(self) -> None:
        """Delete every namespace made (their veth ports and the filter go with them)."""
        for ns in reversed(self._made):
            done = subprocess.run(["ip", "netns", "del", ns], capture_output=True, text=True)
            if done.returncode != 0:
                log.warning("ip netns del %s: %s", ns, done.stderr.strip())
        self._made.clear()
