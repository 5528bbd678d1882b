"""The simulated network between the cores of `qlacs sim`: who hears whom, how late, and what
gets lost, with the liveliness rules Zenoh applies. Pure: one seeded `random.Random`, no clock.

- Every message between two nodes takes a latency drawn per message (`Profile`): a base, a
  uniform jitter, and rarely a tail ten times the jitter. Links keep order (Zenoh over TCP),
  unless `reorder` lets a message overtake; `loss` drops and `dup` repeats a message, beyond
  what Zenoh itself would do, to stress the protocol.
- Partitions cut every link between a set of nodes and the rest until they heal.
- Under ``--comms visibility`` a node hears another only while their radios share a mesh
  component (`deploy.sim.radio`); its breaks and heals follow the liveliness rules of a cut.
  With ``fading=`` on, each message is also lost with SubT's fading probability for its size
  and its link (`fade`, `qlacs_kernel.fading`): one more uniform draw, counted in `faded`.
- Liveliness (see ../shared/ZENOH.md): a crashed process's tokens vanish for the others after
  a latency (its TCP links reset); a frozen or cut-off one's after its lease, at 76-95 % of it
  as measured. The side of a cut without the coordinator notices late, each token after a lease
  plus up to `cut_lag_s` more (its links close one by one). Back in contact, tokens reappear
  after 0.2-0.65 s.

Only uniform draws are used (no logarithms), so the same seed gives the same numbers on any
machine.
"""

from __future__ import annotations

import functools
import random
from collections.abc import Callable
from dataclasses import dataclass

from qlacs_kernel.errors import ConfigError

CRASH_NOTICE_S = (0.0012, 0.004)  # SIGKILL on one host: the DELETE after 1.2-3.9 ms
LEASE_NOTICE = (0.76, 0.95)  # a silent peer is noticed after this share of its lease
RELINK_S = (0.2, 0.65)  # after a heal, tokens come back within this


@dataclass(frozen=True, slots=True)
class Profile:
    """How the simulated links behave (`--net`: ``latency=MS,jitter=MS,loss=P,dup=P,
    reorder=P,lease=MS,cut-lag=S``)."""

    latency_s: float = 0.0002  # loopback: about 0.2 ms one way
    jitter_s: float = 0.0002
    loss: float = 0.0
    dup: float = 0.0
    reorder: float = 0.0
    lease_s: float = 1.0
    cut_lag_s: float = 10.0

    @classmethod
    def parse(cls, text: str | None) -> Profile:
        if not text:
            return cls()
        values = {}
        for part in text.split(","):
            key, _, raw = part.partition("=")
            key = key.strip()
            if key not in _NAMES:
                raise ConfigError(f"--net {text!r}: unknown setting {key!r} (use "
                                  f"{', '.join(_NAMES)})")
            try:
                value = float(raw)
            except ValueError:
                raise ConfigError(f"--net {text!r}: {key} needs a number, got {raw!r}") from None
            field, unit = _NAMES[key]
            if not value >= 0 or (unit == 1.0 and key in ("loss", "dup", "reorder")
                                  and value > 1):
                raise ConfigError(f"--net {text!r}: {key} {raw} is out of range")
            values[field] = value * unit
        if values.get("lease_s", 1.0) <= 0:
            raise ConfigError(f"--net {text!r}: lease must be positive")
        return cls(**values)

    @property
    def label(self) -> str:
        """The `--net` text that parses back to this profile ("" for the default)."""
        default = Profile()
        return ",".join(f"{key}={getattr(self, name) / unit:.12g}"
                        for key, (name, unit) in _NAMES.items()
                        if getattr(self, name) != getattr(default, name))


#: A loaded host's loopback (`--net latency=1.5,jitter=2`): a message takes about as long as a
#: SIGKILL's notice, so a dead robot's last result may reach one process before its death and
#: another after; on the default 0.2 ms it never does (CI found what the simulator had not).
LOADED = Profile(latency_s=0.0015, jitter_s=0.002)

#: `--net` settings: name -> (Profile field, its unit in seconds or 1).
_NAMES = {"latency": ("latency_s", 1e-3), "jitter": ("jitter_s", 1e-3), "loss": ("loss", 1.0),
          "dup": ("dup", 1.0), "reorder": ("reorder", 1.0), "lease": ("lease_s", 1e-3),
          "cut-lag": ("cut_lag_s", 1.0)}


class Links:
    """Link state and draws: partitions, per-link order, latency, loss."""

    def __init__(self, profile: Profile, rng: random.Random) -> None:
        self.p = profile
        self.rng = rng
        self.cut: list[frozenset[str]] = []  # each: nodes cut off from all the others
        self._last: dict[tuple[str, str], float] = {}  # (src, dst) -> last delivery time
        self.extra_loss = 0.0  # a loss burst from the fault schedule
        #: Under ``--comms visibility`` (`deploy.sim.radio`): node -> its mesh component.
        self.radio: dict[str, str] | None = None
        #: Under ``fading=`` (`deploy.sim.radio.Air.fade`): (src, dst, bytes) -> the chance a
        #: message is lost on that link; None: no fading, and no draw.
        self.fade: Callable[[str, str, int], float] | None = None
        self.faded = 0  # deliveries the fading dropped

    def connected(self, a: str, b: str) -> bool:
        radio = self.radio
        if radio is not None and a != b:  # --comms visibility: one mesh component only
            ra, rb = radio.get(a), radio.get(b)
            if ra is not None and rb is not None and ra != rb:
                return False
        return not self.cut or a == b or not any((a in c) != (b in c) for c in self.cut)

    def latency(self) -> float:
        r = self.rng.random()
        tail = 10.0 if r < 0.01 else 1.0
        return self.p.latency_s + self.p.jitter_s * tail * self.rng.random()

    def deliveries(self, src: str, dst: str, now: float, size: int = 0) -> list[float]:
        """When a message of `size` bytes sent now from src reaches dst: [] lost, two times
        duplicated."""
        if src == dst:
            return [now]
        if not self.connected(src, dst):
            return []
        loss = self.p.loss + self.extra_loss
        if loss and self.rng.random() < loss:
            return []
        if self.fade is not None:
            fade = self.fade(src, dst, size)
            if fade and self.rng.random() < fade:
                self.faded += 1
                return []
        times = []
        for _ in range(2 if self.p.dup and self.rng.random() < self.p.dup else 1):
            t = now + self.latency()
            if not (self.p.reorder and self.rng.random() < self.p.reorder):
                t = max(t, self._last.get((src, dst), 0.0) + 1e-7)  # FIFO per link
                self._last[(src, dst)] = t
            times.append(t)
        return times

    def crash_notice(self) -> float:
        return self.rng.uniform(*CRASH_NOTICE_S)

    def lease_notice(self, lease_s: float | None = None) -> float:
        return (lease_s or self.p.lease_s) * self.rng.uniform(*LEASE_NOTICE)

    def relink(self) -> float:
        return self.rng.uniform(*RELINK_S)

    def cut_lag(self) -> float:
        return self.rng.uniform(0.0, self.p.cut_lag_s)


@functools.lru_cache(maxsize=1 << 16)
def intersects(a: str, b: str) -> bool:
    """Whether key expressions `a` and `b` (``*`` one chunk, ``**`` any) have a key in
    common, as Zenoh routes a query to a queryable or a put to a subscription (cached: a
    mission routes the same few keys all the time)."""
    return _inter(a.split("/"), b.split("/"))


def _inter(a: list[str], b: list[str]) -> bool:
    if not a or not b:
        return (not a or a == ["**"]) and (not b or b == ["**"])
    if a[0] == "**":
        return _inter(a[1:], b) or _inter(a, b[1:])
    if b[0] == "**":
        return _inter(a, b[1:]) or _inter(a[1:], b)
    return (a[0] == b[0] or a[0] == "*" or b[0] == "*") and _inter(a[1:], b[1:])


def allowed(identity: str, role: str, key: str, prefix: str) -> bool:
    """Whether `identity` may put on `key`, as the secure profile's access rules say (a robot:
    only under ``robot/<its id>/`` and ``clock/wait/<its id>``; the other roles: their own
    keys, not modelled here). What it may not is dropped and counted, as Zenoh's ACL does."""
    if role not in ("robot", "attacker"):
        return True
    rest = key[len(prefix) + 1:] if key.startswith(prefix + "/") else ""
    return rest.startswith(f"robot/{identity}/") or rest == f"clock/wait/{identity}"
