"""What the coordinator believes of what a robot says (issue 17, `qlacs_kernel.claims`): the
checks between decoding a robot's message and storing it, so that a robot whose identity was
stolen cannot put a verdict in the report for a room it was not given, speak for a robot that
lives, declare one dead, or hold the mission open.

- A result, an ignore or a claim counts only for a room a plan gives the robot at the step it
  names; one for an epoch the coordinator does not hold yet is neither stored nor acked (the
  robot sends it again until it is), and the robots' plans are fetched.
- A relay only for a robot the coordinator itself saw die (its token vanished, or did not come
  back after a restart; under ``--comms visibility`` for any robot: results travel robot to
  robot, each checked as its own robot's, `intake`); a re-plan commit's deaths likewise. One
  for a death not seen yet is held a while (`Held`: the coordinator may notice a death a
  little after the robots), then refused.
- A plan a robot serves is recorded only if it is what its commits give (`round_plan`), and a
  newer epoch a robot claims holds the mission open only while a plan of that epoch is served.

Every refusal is a `ProtocolError` counted by the core's one tally (`RobotIntake._reject`).

`Claims` is the part of `coordinator.core.CoordinatorCore` that checks claims (a mixin: it
shares the core's state).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import replace

from coordinator.mission import Mission
from qlacs_kernel import claims
from qlacs_kernel import protocol as p
from qlacs_kernel.defaults import CLAIM_HOLD_S, DEFERRED_MAX, UNREPORTED_WAIT_S
from qlacs_kernel.errors import ProtocolError
from qlacs_kernel.round_plan import check_plan, commits_of


class Claims:
    m: Mission
    robot_tokens: set[str]
    _fetch_wanted: bool
    #: `qlacs_kernel.replan.replan` (None), or the simulator's memoised copy of it.
    replan_with: Callable | None = None

    def _claims_init(self) -> None:
        self.seen_dead: set[str] = set()  # robots whose token the coordinator saw vanish
        self.doubtful = claims.Held(CLAIM_HOLD_S)
        self.unbacked: set[str] = set()  # robots that claimed an epoch they did not serve
        self._plan_doubts: dict[tuple[str, int], float] = {}  # (by, epoch) -> first seen
        self._deferred: list[tuple[str, p.Message]] = []  # claims, ignores of epochs to come
        self.unreported_since: float | None = None  # every robot gone, an account unbacked
        self.pending_end: dict[str, p.RobotShutdown] = {}  # shutdowns ahead of their robots
        self.end_due: dict[str, float] = {}  # robot -> when a held end's walk was seen done
        self.decided: dict[str, int] = {}  # robot -> one past its last result or ignore heard

    def retake_deferred(self) -> None:
        """A plan was recorded: take in again what waited for an epoch (in the order it came;
        what is still ahead waits again). Without it, a claim made on a re-plan the
        coordinator had not fetched yet was lost, and the report's claims depended on timing
        (found by test_simclock's same-seed runs under load)."""
        waiting, self._deferred = self._deferred, []
        for rid, msg in waiting:
            self._retake(rid, msg)

    def believed_dead(self) -> set[str]:
        """Robots dead now in the coordinator's own view (seen to die, token not back)."""
        return self.seen_dead - self.robot_tokens

    def saw_die(self, rid: str) -> None:
        self.seen_dead.add(rid)
        for _, rid2, msg in self.doubtful.ready(self.seen_dead):
            self._retake(rid2, msg)

    def _retake(self, rid: str, msg: p.Message) -> None:
        try:
            self._robot_message(rid, False, msg)
        except ProtocolError as err:
            self._reject(err, self.keys.robot_event(rid))

    def doubts(self) -> None:
        """Refuse what was held for deaths that were not seen in time."""
        for rid, unseen, (kind, _, _) in self.doubtful.expired(self.now):
            kind = claims.RELAY_OF_LIVE if kind.startswith("relay") else claims.FALSE_DEATH
            self._reject(ProtocolError(kind, f"{rid} reported "
                                       f"{','.join(sorted(unseen))} dead, which the "
                                       "coordinator did not see"), self.keys.robot_event(rid))

    # -- one robot's word ---------------------------------------------------------------------

    def walks_of(self, rid: str) -> list[list]:
        return [plan.routes[rid] for plan in self.m.plans if rid in plan.routes]

    def planned(self, rid: str, room: str, step: int, epoch: int, what: str,
                msg: p.Message | None = None) -> bool:
        """True if a plan gives `rid` `room` at `step`; False to wait (an epoch to come:
        `msg`, sent only once, is taken in again when a plan comes); refused otherwise."""
        walks = self.walks_of(rid)
        if claims.on_walk(walks, room, step):
            return True
        latest = self.m.plans[-1].epoch if self.m.plans else 0
        if epoch > latest and rid not in self.unbacked:
            self._fetch_wanted = True  # (a robot whose epoch claim was refuted waits no more)
            if msg is not None and len(self._deferred) < DEFERRED_MAX:
                self._deferred.append((rid, msg))
            return False
        view = self.m.robots.get(rid)
        if what == "result" and view is not None and view.status == "dead":
            # Counted dead (cut off, frozen), it followed a plan its side made that is not
            # ours: refused, and settled, so that it need not wait for a store that will
            # never take it (its ack lists it; the mission does not wait for it).
            self.m.refused.setdefault(rid, set()).add(room)
            self._acks.add(rid)
        claims.check_visit(rid, room, step, walks, what)
        return False

    def deaths_seen(self, rid: str, kind: str, named: list[str], msg: p.Message) -> bool:
        """True if every death `rid` reports was seen here (ever: a robot once dead stays
        dead for the mission, even if it comes back); else held for a while."""
        if set(named) <= self.seen_dead:
            return True
        self.doubtful.hold(rid, kind, named, (kind, rid, msg), self.now)
        return False

    # -- plans robots serve, epochs they claim -----------------------------------------------

    def plan_checked(self, plan: p.Plan) -> bool | None:
        """True if a robot's plan is the round's plan; None if it cannot be checked (made on
        an epoch not held here); refused if it is not what its commits give."""
        unseen = set(plan.dead) - self.seen_dead
        first = self._plan_doubts.setdefault((plan.by, plan.epoch), self.now)
        if unseen and self.now - first <= CLAIM_HOLD_S:
            # Deaths not seen here yet (the coordinator may notice a death after the robots,
            # and after a restart believes the store's dead once the grace is over): not
            # decided yet; refused if they are still not seen after the hold.
            self._fetch_wanted = True
            return None
        commits = commits_of(plan, lambda env: self.auth.check(
            self.keys.robot_event(env.sender), env))
        bases = {c.base_epoch for c in commits.values()}
        base = next((x for x in self.m.plans if bases == {x.epoch}), None)
        if not commits:
            claims.refuse("forged-plan", f"plan epoch {plan.epoch} by {plan.by} carries no "
                          "commits")
        if base is None and plan.base:
            # Made on a re-plan we missed (its robots died before we fetched it): it comes
            # along, and is checked, and recorded, first.
            inner = self.auth.open(self.keys.plan, plan.base, expect=p.Plan, fresh=False).msg
            if inner.epoch <= self._latest_epoch() or not self.plan_checked(inner):
                return None
            self._new_plan(inner, plan.base)
            base = next((x for x in self.m.plans if bases == {x.epoch}), None)
        if base is None:
            return None
        routes = {r: [(str(x[0]), float(x[1])) for x in w] for r, w in base.routes.items()}
        check_plan(plan, base, routes, self.s.mine, self.seen_dead, None,
                   self.replan_with)
        return True

    def claims_backed(self, served: dict[str, int], claimed: dict[str, int]) -> None:
        """After a fetch: a robot that answered with no valid plan of the epoch its state
        claimed when the fetch was sent (`claimed`) no longer holds the mission open for it."""
        latest = self.m.plans[-1].epoch if self.m.plans else 0
        for rid, epoch in served.items():
            claim = claimed.get(rid, 0)
            if claim > latest and epoch < claim:
                self._epochs[rid] = max(epoch, latest)
                self.unbacked.add(rid)
                self._reject(ProtocolError(claims.UNBACKED_EPOCH, f"{rid} claims plan epoch "
                                           f"{claim} and serves {max(epoch, 0)} or none"),
                             self.keys.robot_plan(rid))

    def epoch_claim(self, rid: str, epoch: int) -> None:
        """A robot's state names the plan epoch it follows (one that claimed an epoch it did
        not serve holds the mission open no more: the fetch its claims ask for decides)."""
        if rid not in self.unbacked:
            self._epochs[rid] = max(self._epochs.get(rid, 0), epoch)

    # -- accounts nobody is left to back ------------------------------------------------------

    def unreported_due(self) -> float | None:
        since = self.unreported_since
        return None if since is None else since + UNREPORTED_WAIT_S

    def settle_unreported(self) -> None:
        """A shutdown lists rooms whose results the store never got (a stolen identity's
        account, or a robot that died before its re-sends arrived): the mission waits for
        them only while a robot is there to send them, its own or relayed. Once the robot has
        left and every other robot of the plan is settled and gone too, none can come: its
        account keeps what was stored, and the rest is refused and counted. (Before, one such
        account held the mission to its timeout.) The robot, or one that heard its results,
        may be cut off rather than gone: they are waited for `UNREPORTED_WAIT_S` more."""
        m = self.m
        robots = m.plan.robots if m.plan else ()
        up = any(r in self.robot_tokens for r in robots)
        waiting = [] if up else [r for r in robots if not m.settled(r, False)]
        if not waiting or any(m.robots[r].final is None for r in waiting):
            self.unreported_since = None
            return
        if self.unreported_since is None:
            self.unreported_since = self.now
        if self.now < self.unreported_since + UNREPORTED_WAIT_S:
            return
        for rid in waiting:
            view = m.robots[rid]
            held = {*m.stored_rooms(rid), *m.refused.get(rid, ())}
            missing = [r for r in view.final.inspected if r not in held]
            view.final = replace(view.final, inspected=[
                r for r in view.final.inspected if r in held])
            self._save_robot(rid)
            self._reject(ProtocolError(claims.UNREPORTED, f"{rid}'s shutdown lists "
                                       f"{','.join(missing)}: no result of them reached the "
                                       "store, and no robot is left to send one"),
                         self.keys.robot_event(rid))
