"""`qlacs run --comms visibility` with real processes: every radio in a network namespace of
this machine, and the bridge filter following the robots (`deploy.radio_net` decides,
`deploy.radio_ns` makes the namespaces and loads the filter).

Who runs where (docs/comms.md, "Where it applies"): the base station's namespace holds the
base router (the rendezvous, listening on its bridge address and on a unix socket) and the
coordinator, a Zenoh client of it; each robot's namespace holds the robot, a Zenoh router (so
messages hop over robots in range, the way Zenoh 1.x routes: routers forward, peers and
clients do not), and the sensors process that stands for that robot's instruments, a client of
the robot over its unix socket (it never crosses the bridge, so no radio cut reaches it, and a
client routes nothing, so it is no path between robots). The launcher's own session is a
client of the base router, over its socket: it hears what base hears.

The filter follows the robots' positions: one watcher session per robot, a client of that
robot's router over its unix socket (outside the radio, as the simulator knows where its
robots are), takes the robot's own state messages (the room it last reached, as the
simulator's radio does); on every change of rooms the components are worked out again and
the bridge's cut set replaced.
"""

from __future__ import annotations

import json
import logging
import os
import random
import shutil
import signal
import tempfile
import time
import uuid
from collections.abc import Callable
from pathlib import Path

from deploy.radio_net import (
    ContactClock,
    components,
    cut_ports,
    dropped_relay,
    fade_losses,
    parts,
    plan_net,
    unreachable,
)
from deploy.radio_ns import SMALL_FRAME, RadioNamespaces, missing
from deploy.spec import MissionSpec, Placement, role_args
from qlacs_kernel import codec
from qlacs_kernel import protocol as p
from qlacs_kernel.comms import Radios, parse_comms
from qlacs_kernel.errors import ConfigError, ProtocolError
from qlacs_kernel.fading import Fading
from qlacs_kernel.io.bus import BusSettings, Inbox, close_session, open_session
from qlacs_kernel.keys import Keys
from qlacs_kernel.mine import Mine

log = logging.getLogger(__name__)

#: Every process of a radio mission reads this Zenoh configuration (`--zenoh-config`): no
#: gossip (a robot must never learn another's unix socket and dial it round the radio);
#: links dialled again within a second once the filter lets them (Zenoh's default waits up
#: to 4 s); a client waits for its router to come up rather than failing at once. And the
#: sensors are off the air: no sensor query, reply or queryable crosses a radio link (TCP,
#: over each namespace's one port on the bridge; the sensors reach their robot over a unix
#: socket). Zenoh routes a query to the best
#: complete queryable of each of a router's regions: without this rule a robot's query
#: went to its own sensors (its clients' region) and also to another robot's over the
#: radio (the routers' region), and a link breaking under it left the query waiting for
#: that second answer.

ZENOH = {"scouting": {"gossip": {"enabled": False}},
         # A router's put or forward towards a link the radio just cut gives up after 20 ms
         # (the link is closed, and dialled again): with the lease's 1 s, a router forwarding
         # others' messages stalled the links of its own sensors for seconds (every sensor
         # reading of every robot failed for 9 s after the fleet split up). Results are
         # re-sent until acknowledged.
         "transport": {"link": {"tx": {"queue": {"congestion_control": {
             "block": {"wait_before_close": 20_000}}}}}},
         "connect": {"timeout_ms": {"router": -1, "peer": -1, "client": 20000},
                     "retry": {"period_init_ms": 250, "period_max_ms": 1000,
                               "period_increase_factor": 2}},
         "access_control": {
             "enabled": True, "default_permission": "allow",
             "rules": [{"id": "sensors-off-air", "permission": "deny",
                        "flows": ["egress", "ingress"],
                        "messages": ["query", "reply", "declare_queryable"],
                        "key_exprs": ["qlacs/*/sensor/**"]}],
             "subjects": [{"id": "radio", "link_protocols": ["tcp"]}],
             "policies": [{"rules": ["sensors-off-air"], "subjects": ["radio"]}]}}
BASE_UP_S = 20.0  # how long the base router may take to listen
FULL_FRAME = 1514  # bytes: a full Ethernet frame on a radio's veth (MTU 1500)


class RadioRun:
    """The namespaces, filter and watchers of one mission; `close` deletes them all."""

    def __init__(self, s: MissionSpec, mine: Mine, entrances: dict[str, str]) -> None:
        need = missing()
        if need is not None:
            raise ConfigError(f"--comms {s.comms} with real processes needs {need}")
        comms = parse_comms(s.comms)
        self.spec = s
        self.radios = Radios(mine, comms.max_cost)
        # SubT's fading (`fading=`): a mine without coordinates is refused here, in one line.
        self.fading = Fading(self.radios, comms.fading) if comms.fading else None
        self.dir = Path(tempfile.mkdtemp(prefix="qlacs-radio-"))  # short: unix socket paths
        rng = random.SystemRandom()
        self.plan = plan_net(uuid.uuid4().hex[:6], (rng.randint(150, 199), rng.randint(0, 255)),
                             list(entrances), str(self.dir), relays=comms.relays)
        self.config = self.dir / "zenoh.json5"
        self.config.write_text(json.dumps(ZENOH))
        self.ns = RadioNamespaces(self.plan)
        self.at = dict(entrances)  # radio (robot, relay) -> the room it is in (on the air)
        self.dropped: list[tuple[str, str]] = []  # (relay, room), as the robots dropped them
        self.clock = ContactClock()
        self.changes = 0  # radio pairs whose link the filter broke or healed
        self.parts = ""
        self._watch: dict[str, tuple] = {}  # robot -> (session, inbox)
        try:
            self.ns.build()
        except BaseException:
            shutil.rmtree(self.dir, ignore_errors=True)
            raise

    # -- the processes -----------------------------------------------------------------------

    @property
    def endpoint(self) -> str:
        return self.plan.base.local

    def prefix(self, name: str) -> list[str]:
        """How process `name` is started: in its radio's namespace."""
        rid = name.removeprefix("sensors-")
        radio = self.plan.robots.get(rid) or self.plan.relays.get(rid) or self.plan.base
        return self.ns.prefix(radio.netns)

    def base_router(self) -> tuple[str, list[str]]:
        base = self.plan.base
        module, args = role_args(self.spec, "rendezvous", Placement(connect=(),
                                                                    listen=base.endpoint))
        return module, [*args, "--listen", base.local, "--zenoh-config", str(self.config)]

    def commands(self, report: Path) -> dict[str, tuple[str, list[str]]]:
        """The coordinator, then per robot the robot and its sensors (name -> package and
        arguments); the base router is `base_router`."""
        cfg = ["--zenoh-config", str(self.config)]
        here = Placement(connect=(self.plan.base.local,), client=True, report=str(report))
        module, args = role_args(self.spec, "coordinator", here)
        procs = {"coordinator": (module, [*args, *cfg])}
        for rid, radio in self.plan.robots.items():
            # Out of contact, what a robot holds lives in its durable store (a file beside
            # the report: it survives a restart of the robot's process).
            module, args = role_args(self.spec, "robot", Placement(
                connect=self.plan.connects(rid), listen=radio.endpoint, router=True, robot=rid,
                entrance=self.at[rid], store=str(report.with_name(f"{rid}.store.db"))))
            procs[rid] = (module, [*args, "--listen", radio.local, *cfg])
            module, args = role_args(self.spec, "sensors", Placement(
                connect=(radio.local,), client=True, serves=rid))
            procs[f"sensors-{rid}"] = (module, [*args, *cfg])
        return procs

    def open_bus(self, lease_ms: int, stopped: Callable[[], bool]):
        """The launcher's session: a client of the base router, once its socket is there."""
        deadline = time.monotonic() + BASE_UP_S
        sock = Path(self.plan.base.socket)
        while not sock.exists():
            if stopped() or time.monotonic() > deadline:
                raise ConfigError(f"the base router did not listen on {sock} within "
                                  f"{BASE_UP_S:g} s")
            time.sleep(0.05)
        return open_session(self._client(self.plan.base.local, lease_ms))

    def _client(self, endpoint: str, lease_ms: int) -> BusSettings:
        return BusSettings(mode="client", connect=(endpoint,), listen=(), lease_ms=lease_ms,
                           config_file=str(self.config))

    # -- following the robots ----------------------------------------------------------------

    def relay_router(self, name: str) -> tuple[str, list[str]]:
        """How relay `name`'s router is started (in its namespace: `prefix`): it dials every
        other radio (`NetPlan.relay_connects`), and forwards for all, as a robot's does."""
        module, args = role_args(self.spec, "rendezvous", Placement(
            connect=self.plan.relay_connects(name), listen=self.plan.relays[name].endpoint))
        return module, [*args, "--zenoh-config", str(self.config)]

    def tick(self, now: float, say: Callable[[str], None], ended: Callable[[str], bool],
             start: Callable[[str, str, list[str]], object] | None = None) -> None:
        """Take the robots' new positions (a radio whose process `ended` is off the air) and
        the relays they dropped (each relay's router `start`ed), and on a change apply the new
        cut set."""
        moved = False
        for rid in [r for r in self.at if ended(r)]:
            del self.at[rid]
            moved = True
        for rid, radio in self.plan.robots.items():
            if rid not in self._watch and Path(radio.socket).exists():
                self._open_watch(rid, radio.local)
            if rid in self._watch:
                moved |= self._drain(rid, self._watch[rid][1], now, say, start)
        labels = components(self.radios, self.at, self.fading)
        if moved or not self.parts:
            self.changes += self.ns.apply(cut_ports(self.plan, labels),
                                          unreachable(self.plan, labels))
            if self.fading is not None:
                self.ns.fade(fade_losses(self.plan, self.fading, self.at, labels,
                                         SMALL_FRAME, FULL_FRAME))
            self.clock.update({r: x for r, x in labels.items() if r not in self.plan.relays},
                              now)
        line = parts(labels)
        if line != self.parts:
            self.parts = line
            say(f"radio {line}")

    def _open_watch(self, rid: str, endpoint: str) -> None:
        try:
            session = open_session(self._client(endpoint, self.spec.lease()))
        except ConfigError as err:  # the robot's router is not up yet: next tick
            log.debug("watch %s: %s", rid, err)
            return
        inbox = Inbox(session)
        keys = Keys(str(self.spec.mission))
        inbox.subscribe(keys.robot_state(rid), "state")
        if self.plan.relays_of(rid):
            inbox.subscribe(keys.robot_event(rid), "event")  # its relay drops
        self._watch[rid] = (session, inbox)

    def _drain(self, rid: str, inbox: Inbox, now: float, say: Callable[[str], None],
               start: Callable[[str, str, list[str]], object] | None) -> bool:
        moved = False
        for d in inbox.drain():
            if d.channel == "event":
                moved |= self._relay(rid, d.payload, say, start)
                continue
            try:
                msg = codec.decode(d.payload, expect=p.RobotState, sender=rid).msg
            except ProtocolError as err:
                log.warning("radio: %s's state refused: %s", rid, err)
                continue
            room = None if msg.status == "shutdown" else msg.room
            if room != self.at.get(rid):
                moved = True
                if room is None:
                    self.at.pop(rid, None)  # it left the air: its process ends
                else:
                    self.at[rid] = room
        return moved

    def _relay(self, rid: str, payload: bytes, say: Callable[[str], None],
               start: Callable[[str, str, list[str]], object] | None) -> bool:
        """One of `rid`'s events: if it announces a relay dropped, that relay is on the air
        in its room from now, its router started. Whether the radios moved."""
        try:
            msg = codec.decode(payload, sender=rid).msg
        except ProtocolError as err:
            log.warning("radio: %s's event refused: %s", rid, err)
            return False
        name = dropped_relay(self.plan, rid, msg.left) if isinstance(
            msg, p.RelayDropped) else None
        if name is None or any(name == x for x, _ in self.dropped):
            return False  # not a drop, or the same announcement again
        if start is not None:
            start(name, *self.relay_router(name))
        self.at[name] = msg.room
        self.dropped.append((name, msg.room))
        say(f"radio: {rid} dropped relay {name} in {msg.room}")
        return True

    def summary(self, now: float) -> dict:
        """The radio's part of the report."""
        faded = {} if self.fading is None else {"faded_frames": self.ns.faded()}
        return {"mode": parse_comms(self.spec.comms).label, "link_changes": self.changes,
                **faded,
                "out_of_contact_s": self.clock.finish(list(self.plan.robots), now),
                "relays": [{"relay": name, "room": room} for name, room in self.dropped],
                "namespaces": [self.plan.switch, *(r.netns for r in self.plan.radios)]}

    def close(self) -> list[int]:
        """Close the watchers, delete the namespaces; returns pids still in them (killed)."""
        for session, inbox in self._watch.values():
            inbox.close()
            close_session(session, 1.0)
        self._watch.clear()
        left = self.ns.pids()
        for pid in left:
            _kill(pid)
        self.ns.close()
        shutil.rmtree(self.dir, ignore_errors=True)
        return left


def radio_line(summary: dict) -> str:
    """The summary's radio line: link changes, and each robot's time out of contact by the
    radio (base's own view, its tokens gone, is the coordinator's: the report's `contact`)."""
    times = ", ".join(f"{r} {s:.1f} s" for r, s in summary.get("out_of_contact_s", {}).items())
    relays = ", ".join(f"{x['relay']} in {x['room']}" for x in summary.get("relays", ()))
    return (f"Radio ({summary['mode']}, in network namespaces): the filter broke or healed "
            f"{summary['link_changes']} link(s); out of contact with base by the radio "
            f"{times or '-'}" + (f"; relays on the air: {relays}." if relays else "."))


def _kill(pid: int) -> None:
    try:
        os.kill(pid, signal.SIGKILL)
    except ProcessLookupError:
        pass
