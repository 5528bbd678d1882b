"""`qlacs status`: join a running mission read-only and show it (once, or live).

The live view is what the coordinator's snapshot queryable says (asked twice a second, in a
thread of its own), brought up to date by what the bus says in between: the robots' decisions,
their liveliness tokens (a robot is LOST when its token vanished and no shutdown of it
follows: `deploy.lost`, the rule progress lines follow), plans, faults and aborts. It ends
when the coordinator puts its report, when the coordinator stops answering, or on Ctrl-C; it
never writes on the bus. What it knows is kept by `deploy.monitor.Watch`; this module asks
the coordinator, feeds the watch and draws it.
"""

from __future__ import annotations

import logging
import queue
import threading
import time
from collections.abc import Callable
from typing import Any

from rich.console import Console, Group
from rich.live import Live

from deploy.entry_view import short
from deploy.monitor import Watch
from deploy.monitor import from_report as from_report  # re-exported: an entry point of status
from deploy.render_live import LIVE_EVENTS, live_view
from qlacs_kernel import protocol as p
from qlacs_kernel.auth import Auth
from qlacs_kernel.errors import ProtocolError
from qlacs_kernel.io.bus import Inbox, StopFlag
from qlacs_kernel.keys import Keys

log = logging.getLogger(__name__)

FRAME_S = 0.25  # at most four frames a second
POLL_S = 0.5  # how often the coordinator is asked for its snapshot
START_S = 3.0  # how long to wait for a first answer ...
START_SEEN_S = 30.0  # ... or, while processes of the mission are seen starting, this long
GONE_S = 3.0  # no answer for this long, and no robot alive: the coordinator is gone
GONE_WITH_ROBOTS_S = 15.0  # the same while robots are alive (a coordinator restart takes s)
REPORT_GRACE_S = 1.0  # a snapshot says finished: wait this long for the full report


def fetch_snapshot(session, keys: Keys, timeout: float = 3.0, auth: Auth | None = None
                   ) -> dict[str, Any] | None:
    """Ask the coordinator for the mission as it stands; None if none answered in `timeout`.
    `auth`: a secure mission's, so that only a snapshot the coordinator signed is believed.

    Asks again until the deadline: a session that has just opened may not yet have learnt
    where the coordinator's queryable is."""
    deadline = time.monotonic() + timeout
    while True:
        left = deadline - time.monotonic()
        for reply in session.get(keys.snapshot, timeout=max(0.1, min(1.0, left))):
            if reply.ok is None:
                continue
            try:
                snap = (auth or Auth(keys.mission)).open(
                    str(reply.ok.key_expr), reply.ok.payload.to_bytes(), expect=p.Snapshot,
                    fresh=False).msg
            except ProtocolError:
                continue
            return {"mission": snap.mission, "phase": snap.phase, **snap.state}
        if time.monotonic() >= deadline:
            return None
        time.sleep(0.1)


def view(snap: dict[str, Any]) -> Group:
    """`qlacs status --once`: the live view's frame of one snapshot, the same columns (before,
    another table: pid, from, room lists, none of the live view's alive, doing or Q), without
    the events (one snapshot has none)."""
    watch = Watch(Keys(snap["mission"]))
    watch.on_snapshot(snap)
    return live_view(watch.frame(), events=0)


class _Poller:
    """Asks the coordinator for its snapshot every `period_s`, in a thread of its own, so that
    a slow or missing coordinator (a query waits up to a second) never holds up the view."""

    def __init__(self, session, keys: Keys, wake: Callable[[], None], period_s: float,
                 auth: Auth) -> None:
        self._auth = auth
        self.results: queue.SimpleQueue[tuple[float, dict[str, Any] | None]] = (
            queue.SimpleQueue())
        self._quit = threading.Event()
        self._thread = threading.Thread(target=self._run, args=(session, keys, wake, period_s),
                                        name="status snapshot", daemon=True)
        self._thread.start()

    def _run(self, session, keys: Keys, wake: Callable[[], None], period_s: float) -> None:
        while not self._quit.is_set():
            try:
                snap = fetch_snapshot(session, keys, timeout=1.0, auth=self._auth)
            except Exception as exc:  # the session closing under it: we are stopping
                log.debug("snapshot query: %s", exc)
                snap = None
            if self._quit.is_set():
                return
            self.results.put((time.monotonic(), snap))
            wake()
            self._quit.wait(period_s)

    def take(self) -> list[tuple[float, dict[str, Any] | None]]:
        out = []
        while True:
            try:
                out.append(self.results.get_nowait())
            except queue.Empty:
                return out

    def stop(self, timeout_s: float = 2.0) -> None:
        self._quit.set()
        self._thread.join(timeout_s)


def fit(console: Console, frame: dict[str, Any]) -> Group:
    """The fullest view that fits the terminal's height: a row per room, then a summary of
    the rooms, then fewer events (the robots always stay). A frame taller than the terminal
    would scroll on every redraw; off a terminal, everything is shown."""
    if not console.is_terminal:
        return live_view(frame)
    height = console.size.height - 1
    view = live_view(frame)
    for rooms_full, events in ((True, LIVE_EVENTS), (False, LIVE_EVENTS), (False, 5),
                               (False, 3)):
        view = live_view(frame, rooms_full=rooms_full, events=events)
        if len(console.render_lines(view, console.options, pad=False)) <= height:
            break
    return view


def _pump(inbox: Inbox, watch: Watch, timeout: float) -> None:
    first = inbox.get(timeout)
    for d in ([first] if first is not None else []) + inbox.drain():
        watch.on_delivery(d)
    watch.tick()


def live(session, keys: Keys, console: Console, stop: StopFlag, period_s: float = POLL_S,
         auth: Auth | None = None) -> int:
    """Show the mission live until it ends (its report arrives), the coordinator goes away,
    or Ctrl-C (SIGINT or SIGTERM, through `stop`); returns 1 if no coordinator answered at
    all, else 0.

    One `rich.live.Live`, refreshed by hand: only when something changed or the clock's
    second did, and at most every FRAME_S. It hides the cursor while it runs and shows it
    again however the view ends."""
    watch = Watch(keys)
    watch.auth = auth or watch.auth  # a secure mission's: what it shows is signed
    inbox = Inbox(session, stop)
    for key, channel in ((keys.report, "report"), (keys.robot_events, "event"),
                         (keys.plan, "plan"), (keys.control, "control"),
                         (keys.fault("*"), "fault")):
        inbox.subscribe(key, channel)
    inbox.watch_liveliness(keys.alive_all("*"), "alive")
    poller = _Poller(session, keys, inbox.wake, period_s, watch.auth)
    try:
        if not _first_answer(watch, inbox, poller, console, stop):
            return 0 if stop.is_set() else 1
        outcome = _follow(watch, inbox, poller, console, stop)
        if not console.is_terminal:
            console.print()  # a non-terminal Live leaves its last line open
        console.print(_last_line(watch, outcome), highlight=False)
        return 0
    finally:
        poller.stop()
        inbox.close()


def _first_answer(watch: Watch, inbox: Inbox, poller: _Poller, console: Console,
                  stop: StopFlag) -> bool:
    """Wait for the coordinator's first snapshot (or its report): START_S, or START_SEEN_S
    while processes of the mission are seen (a mission that is starting)."""
    t0 = time.monotonic()
    told = False
    while not stop.is_set():
        _pump(inbox, watch, 0.1)
        for _, snap in poller.take():
            if snap is not None:
                watch.on_snapshot(snap)
        if watch.snap is not None or watch.final is not None:
            return True
        waited = time.monotonic() - t0
        if waited > (START_SEEN_S if watch.seen_mission() else START_S):
            return False
        if waited > 1.0 and watch.seen_mission() and not told:
            console.print(f"waiting for the coordinator of mission {watch.keys.mission} ...",
                          style="dim", highlight=False)
            told = True
    return False


def _follow(watch: Watch, inbox: Inbox, poller: _Poller, console: Console,
            stop: StopFlag) -> str:
    """The live loop; returns why it ended: over, gone or stopped."""
    last_answer = time.monotonic()
    over_since: float | None = None
    outcome = "over"
    with Live(fit(console, watch.frame()), console=console, auto_refresh=False) as screen:
        drawn_at, drawn = time.monotonic(), watch.clock_text()
        watch.changed = False
        while True:
            if stop.is_set():
                outcome = "stopped"
                break
            _pump(inbox, watch, 0.1)
            now = time.monotonic()
            for at, snap in poller.take():
                if snap is not None:
                    last_answer = at
                    watch.on_snapshot(snap)
            if watch.final is not None:
                break
            if watch.over():  # a snapshot said so: its report is on the way
                over_since = over_since or now
                if now - over_since > REPORT_GRACE_S:
                    break
            silent = now - last_answer
            if silent > (GONE_WITH_ROBOTS_S if watch.robots_alive() else GONE_S):
                outcome = "gone"
                watch.set_note("the coordinator stopped answering")
                break
            watch.set_note(f"the coordinator has not answered for {silent:.0f} s"
                           if silent >= 2.0 else None)
            if (watch.changed or watch.clock_text() != drawn) and now - drawn_at >= FRAME_S:
                screen.update(fit(console, watch.frame()), refresh=True)
                drawn_at, drawn, watch.changed = now, watch.clock_text(), False
        # The final state, in full (a row per room, every event kept): Live draws it once
        # more as it stops, and it stays on the screen above the last line.
        screen.update(live_view(watch.frame()))
    return outcome


def _last_line(watch: Watch, outcome: str) -> str:
    mission = watch.keys.mission
    if outcome == "stopped":
        return f"stopped watching mission {mission} ({watch.phase()} when left)"
    if outcome == "gone":
        return ("the coordinator stopped answering: the mission has ended or the coordinator "
                "is down")
    frame = watch.frame()
    done = sum(1 for r in frame["rooms"] if r[1] == "inspected")
    snap = watch.final or watch.snap or {}
    reason = snap.get("aborted") or watch.aborted
    return (f"mission {mission} {frame['phase']}: entry {short(frame['entry'])}; "
            f"{'complete' if frame.get('complete') else 'NOT complete'}, {done}/"
            f"{len(frame['rooms'])} rooms inspected" + (f" ({reason})" if reason and
                                                        frame["phase"] == "aborted" else ""))
