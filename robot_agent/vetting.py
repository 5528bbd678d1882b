"""What a robot believes of what another robot says (issue 17, `qlacs_kernel.claims`): the
checks between decoding a message and learning from it, so that a robot whose identity was
stolen cannot make the others skip, recall or stall.

- A result, an ignore or a claim counts only for a room a plan gives its sender at the step
  it names, and a result on the key of a robot we saw die not at all (what comes there is its
  stolen identity's); one for a plan epoch we do not hold yet waits until we adopt it (the
  `deferred`).
  A state's rooms, Q-values and trust notes count only for visits of its sender's walks it
  has decided (a forged Q-value would make eq 11 skip a room of our own route).
- A re-plan commit naming this robot dead is refused (we are alive: we read it); one naming
  a robot we have not seen die is held a while (`Held`: our liveliness view may be a little
  late), then refused. Its stand must be on its sender's walk.
- A plan served by a robot is followed only if it is what its carried commits give
  (`qlacs_kernel.round_plan.check_plan`); the coordinator's plan key is the coordinator's.
- A newer epoch a robot claims in its state stops holding our rounds once a fetch finds it
  serves no such plan.

Every refusal is a `ProtocolError` counted by the core's one tally (`RobotCore.reject`).
"""

from __future__ import annotations

from dataclasses import replace

from qlacs_kernel import claims
from qlacs_kernel import protocol as p
from qlacs_kernel.defaults import CLAIM_HOLD_S, DEFERRED_MAX
from qlacs_kernel.errors import ProtocolError
from qlacs_kernel.keys import natural_key
from qlacs_kernel.round_plan import FORGED_PLAN, check_plan, commits_of
from robot_agent.recovery import FETCH_EVERY_S

PLAN_QUERY_S = 0.5  # how long a plan query waits for its replies


class Vetting:
    """The checks of `RobotCore` (a mixin: it shares the core's state)."""

    def __init__(self) -> None:
        self.walks: dict[str, list[list]] = {}  # robot -> its route in every epoch adopted
        self.commit_bytes: dict[str, bytes] = {}  # robot -> its latest commit, as it sent it
        self.deferred: list[tuple[str, bytes]] = []  # (key, payload) of epochs to come
        self.doubtful = claims.Held(CLAIM_HOLD_S)
        self._served: dict[str, dict[str, int]] = {}  # plan fetch tag -> robot -> epoch
        self._claimed: dict[str, dict[str, int]] = {}  # fetch tag -> claims when it was sent
        self.unbacked: set[str] = set()  # robots that claimed an epoch they did not serve
        self.pending_end: dict[str, p.RobotShutdown] = {}  # robot -> its end, not believed yet
        self.end_cost: dict[str, float] = {}  # robot -> the cost its end (believed) says
        self.end_at: dict[str, float] = {}  # robot -> the stamp of its newest end heard
        self.state_at: dict[str, tuple[float, str]] = {}  # robot -> its newest state: stamp, status
        #: robot -> (walks known, step) and what its walks say of a state there (`_walked`)
        self._walked_at: dict[str, tuple[tuple[int, int], tuple[set[str], int, set[str]]]] = {}

    def seen_dead(self) -> set[str]:
        """The deaths this robot believes of its own knowledge: tokens it saw vanish, and the
        robots the plan it follows (checked) leaves out."""
        return self.gone | self.brain.plan_dead

    def learn_walks(self, routes: dict) -> None:
        for r, w in routes.items():
            known = self.walks.setdefault(r, [])
            if not known or known[-1] != w:
                known.append(w)

    def contest_ends(self, routes: dict, epoch: int) -> None:
        """A plan that gives a robot we hold done work beyond what its end covers (the end's
        cost short of its route's): it took part in the round, so that end was a thief's,
        believed once its walk was done; it is not done (as `coordinator.intake.contest_ends`).
        (Found by the simulator: G60 max=5 run 10, survivors re-planned its new rooms without
        it, and it computed another plan.)"""
        b = self.brain
        for rid in sorted(b.done & set(routes), key=natural_key):
            if claims.end_short(self.end_cost.get(rid, float("inf")), routes[rid]):
                b.done.discard(rid)
                self.warn(f"robot {rid}'s end is contested by plan epoch {epoch}, which gives "
                          "it more work: not done")

    # -- messages of other robots -----------------------------------------------------------

    def vet(self, key: str, sender: str, msg: p.Message, payload: bytes, now: float
            ) -> tuple[p.Message | None, ProtocolError | None]:
        """(what to learn of `msg`, None to learn nothing yet; the refusal to count after)."""
        b, walks = self.brain, self.walks.get(sender, [])
        if isinstance(msg, p.RoomInspected) and sender in self.gone and sender in b.dead:
            claims.refuse(claims.FROM_DEAD, f"result of {msg.room} on {sender}'s own key after "
                          f"{sender} was seen to die")
        if isinstance(msg, (p.RoomInspected, p.RoomIgnored, p.RoomClaimed)):
            if claims.on_walk(walks, msg.room, msg.step):
                return msg, None
            if msg.epoch > b.epoch:  # its plan may give it the room: see once we have it
                return self._defer(key, payload)
            claims.check_visit(sender, msg.room, msg.step, walks, type(msg).__name__)
        if isinstance(msg, p.RobotState):
            return self._state(sender, msg, walks)
        if isinstance(msg, p.RobotShutdown):
            off = set(msg.inspected) - claims.rooms_on(walks)
            if off:  # a plan we do not hold yet, or rooms it would have us count inspected
                if self.ahead_of.get(sender, 0) > b.epoch:
                    return self._defer(key, payload)
                # Its end is taken (the others need not wait for it), its word for rooms no
                # plan gives it is not.
                kept = replace(msg, inspected=[r for r in msg.inspected if r not in off])
                return kept, ProtocolError(claims.NOT_PLANNED, f"shutdown of {sender} lists "
                                           f"{','.join(sorted(off, key=natural_key))}, which "
                                           "no plan gives it")
        if isinstance(msg, p.ReplanCommit):
            if self.s.robot in msg.dead:
                claims.refuse(claims.FALSE_DEATH, f"re-plan commit from {sender} names "
                              f"{self.s.robot}, the receiver, dead")
            if msg.base_epoch == b.epoch and b.epoch > 0:
                claims.check_visit(sender, msg.room, msg.step, walks, "re-plan commit")
            unseen = set(msg.dead) - self.seen_dead()
            if unseen:
                self.doubtful.hold(sender, "commit", msg.dead, (key, payload), now)
                return None, None
        return msg, None

    def heard_end(self, msg: p.RobotShutdown) -> None:
        """A shutdown is believed once its robot's own states and events have taken it to
        the end of its walk (an honest one publishes its last state as it sends it: on
        another subscription, before or after); of one we count dead (we take no state of it),
        once its token is back, or at once if recalled. Until then it is pending: a thief can
        say its robot is done while the robot is silent (killed, frozen, cut off), and the
        others would leave its rooms to no one, or take its death back (found by the
        simulator)."""
        b, rid = self.brain, msg.robot
        recalled = msg.status == "recalled" and rid in b.dead
        back = rid in b.dead and rid in self.up
        believed = recalled or not self.in_round(rid) and not claims.works_after_end(
            self.end_at.get(rid), self.state_at.get(rid)) and (back or claims.walk_done(
                b.routes.get(rid, ()), b.progress.get(rid, 0), b.outside))
        if not believed:
            self.pending_end[rid] = msg
            return
        self.pending_end.pop(rid, None)
        self.end_cost[rid] = msg.cost
        b.heard_progress(rid, len(b.routes.get(rid, ())))
        b.heard_done(rid, msg.inspected, recalled=recalled)

    def stamped(self, sender: str, msg: p.Message, stamp: float) -> None:
        """Note the stamps of a robot's ends and states; a state put after the end we believed
        that says it is still at work (`claims.works_after_end`) takes that end back: it was a
        thief's. (Found by the simulator: G60 max=5 run 413, with due times 1 ms apart: R2 held
        a thief's end of R1 while R1 waited at the outside, led a round without it, and R1
        led another; two plans of epoch 2.)"""
        if isinstance(msg, p.RobotShutdown):
            self.end_at[sender] = max(self.end_at.get(sender, stamp), stamp)
            return
        if not isinstance(msg, p.RobotState) or stamp < self.state_at.get(sender, (stamp,))[0]:
            return
        self.state_at[sender] = (stamp, msg.status)
        b = self.brain
        if sender in b.done and claims.works_after_end(self.end_at.get(sender),
                                                        self.state_at[sender]):
            b.done.discard(sender)
            self.end_cost.pop(sender, None)
            self.warn(f"robot {sender} is at work after an end of its: that end was not its "
                      "own, not counting it done")

    def in_round(self, rid: str) -> bool:
        """`rid` committed to a round on our plan: it is not done, whoever says so (its end
        waits for the round's plan), or two members of one round count different participants
        and two leaders compute two plans of one epoch. (Found by the simulator: SubT tunnel,
        max=10, run 502: base, holding a thief's end of R1, acknowledged R1 final just after
        R1's commit; R2 took that for R1's end and led a round without it.)"""
        c = self.brain.commits.get(rid)
        return c is not None and c.base_epoch == self.brain.epoch

    def _defer(self, key: str, payload: bytes) -> tuple[None, None]:
        """Learn nothing of it yet: taken in again once a newer plan is in (at most
        DEFERRED_MAX wait)."""
        if len(self.deferred) < DEFERRED_MAX:
            self.deferred.append((key, payload))
        return None, None

    def _state(self, sender: str, msg: p.RobotState, walks: list
               ) -> tuple[p.Message | None, ProtocolError | None]:
        """A state's rooms, Q-values and trust notes, kept to the visits of its sender's walks
        it says it decided (its progress, at most its route: a robot's word about its own
        progress cannot be checked); rooms on none of its walks are refused. Nothing of a
        robot we count dead (a dead robot is never revived under its id)."""
        b = self.brain
        if sender in b.dead:
            return None, None
        on, longest, done = self._walked(sender, walks, msg.step)
        names = set(msg.inspected) | set(msg.q) | set(msg.untrusted) | set(msg.rechecked)
        if names <= done and msg.step <= longest:
            return msg, None
        kept = replace(msg, inspected=[r for r in msg.inspected if r in done],
                       q={r: v for r, v in msg.q.items() if r in done},
                       untrusted={r: v for r, v in msg.untrusted.items() if r in done},
                       rechecked={r: v for r, v in msg.rechecked.items() if r in done},
                       step=min(msg.step, longest))
        off = names - on
        if not off or msg.epoch > b.epoch:
            return kept, None  # ahead of its events, or of a plan we do not hold yet
        return kept, ProtocolError(claims.NOT_PLANNED, f"state of {sender} speaks for rooms "
                                   f"{','.join(sorted(off))}, which no plan gives it")

    def _walked(self, sender: str, walks: list, step: int) -> tuple[set[str], int, set[str]]:
        """The rooms on `sender`'s walks, its longest walk's length, and the rooms of its
        visits before `step`: the same for each of its states until a walk is added (walks
        only grow, `learn_walks`), so worked out once per (walks known, step). Only the newest
        is kept for each robot: its states' steps only grow, and a set per step held every
        room of a long walk once per visit (5 MB of a 4-robot robot's 1,000-room peak)."""
        key = (len(walks), step)
        held = self._walked_at.get(sender)
        if held is not None and held[0] == key:
            return held[1]
        got = (claims.rooms_on(walks), max((len(w) for w in walks), default=0),
               {w[i][0] for w in walks for i in range(min(step, len(w)))})
        self._walked_at[sender] = (key, got)
        return got

    def learned(self, sender: str, msg: p.Message, payload: bytes) -> None:
        """After `msg` was learnt: keep a commit's bytes for the plan that will carry it."""
        if isinstance(msg, p.ReplanCommit) and self.brain.commits.get(sender) is msg:
            self.commit_bytes[sender] = payload

    def doubts(self, now: float) -> None:
        """Take in what was held for deaths now seen; refuse what was held too long."""
        for key, payload in self.doubtful.ready(self.seen_dead()):
            self.retake(key, payload, now)
        for sender, unseen, (key, payload) in self.doubtful.expired(now):
            if not unseen & self.seen_up:
                # Robots whose token this robot never saw in all that time: not alive in its
                # view either (found by the simulator: R3 joined while R2's token was on its
                # way, R2 died, and R3 refused every commit naming R2 dead: a round that
                # never closed).
                for rid in sorted(unseen, key=natural_key):
                    self.gone.add(rid)
                    self.heard_gone(rid, now)
                self.retake(key, payload, now)
                continue
            self.reject(ProtocolError(claims.FALSE_DEATH, f"re-plan commit from {sender} "
                                      f"names {','.join(sorted(unseen))} dead, whose "
                                      "liveliness this robot did not see end"), key)

    def retake(self, key: str, payload: bytes, now: float) -> None:
        """A message held back, taken in now (its freshness was checked when it came)."""
        try:
            self._received(key, payload, now, fresh=False)
        except ProtocolError as err:
            self.reject(err, key)

    def replay_deferred(self, now: float) -> None:
        """A newer plan is in: what came for it before it goes through the checks again."""
        waiting, self.deferred = self.deferred, []
        for key, payload in waiting:
            self.retake(key, payload, now)

    # -- plans robots serve, epochs they claim ---------------------------------------------

    def check_served(self, plan: p.Plan, now: float) -> bool:
        """A plan another robot serves: True to follow it, False if it cannot be checked here
        (made on an epoch we do not hold); refused if it is not what its commits give. A
        plan made on one we missed carries that one: it is checked (and followed) first."""
        base = self.plan
        if base is None or self.mine is None or plan.epoch <= self.brain.epoch:
            return False
        commits = commits_of(plan, lambda env: self.auth.check(
            self.keys.robot_event(env.sender), env))
        if not commits:
            raise ProtocolError(FORGED_PLAN, f"plan epoch {plan.epoch} by {plan.by} carries "
                                "no commits")
        if any(c.base_epoch != base.epoch for c in commits.values()):
            if not plan.base:
                return False
            inner = self.auth.open(self.keys.plan, plan.base, expect=p.Plan, fresh=False).msg
            if not self.check_served(inner, now):
                return False
            self.adopt(inner, plan.base, now)
            return self.check_served(plan, now)
        # Deaths our own commit in it names we believed then (our link may have healed since,
        # and the death been taken back: found by the simulator, run 923).
        ours = commits.get(self.s.robot)
        seen = self.seen_dead() | set(ours.dead if ours is not None else ())
        check_plan(plan, base, self.brain.routes, self.mine, seen, self.s.robot,
                   self.brain.replanner)
        return True

    def claimed_epoch(self, robot: str, epoch: int, now: float) -> None:
        """A robot's state says it follows `epoch`, newer than ours: it is ahead of us (we
        fetch rather than re-plan on an old plan), unless it claimed one it did not serve
        before: then we fetch, and it is ahead once it serves one."""
        if robot not in self.unbacked:
            self.ahead_of[robot] = max(epoch, self.ahead_of.get(robot, 0))
        elif now - self.last_fetch >= self.s.every(FETCH_EVERY_S):
            self.fetch_plans(now)

    def served(self, tag: str, key: str, epoch: int) -> None:
        """A robot's plan queryable answered a fetch with a plan of `epoch` (-1: refused)."""
        chunks = self.keys.chunks(key)
        if len(chunks) == 3 and chunks[0] == "robot":
            got = self._served.setdefault(tag, {})
            got[chunks[1]] = max(got.get(chunks[1], -1), epoch)
            if chunks[1] in self.unbacked and epoch > self.brain.epoch:
                self.ahead_of[chunks[1]] = max(epoch, self.ahead_of.get(chunks[1], 0))

    def fetch_plans(self, now: float, coordinator_only: bool = False) -> None:
        """Ask the coordinator and every robot for the plan they follow; adopt the newest."""
        self.last_fetch = now
        self.ask("plan", self.keys.plan, PLAN_QUERY_S)
        if not coordinator_only:
            self.ask("plan", self.keys.robot_plans, PLAN_QUERY_S)

    def fetch_started(self, tag: str) -> None:
        self._claimed[tag] = dict(self.ahead_of)

    def fetch_done(self, tag: str) -> None:
        """A fetch is over: a robot that answered it with no valid plan of the epoch its state
        claimed when the fetch was sent makes no claim we wait for."""
        claimed = self._claimed.pop(tag, {})
        for r, epoch in self._served.pop(tag, {}).items():
            claim = claimed.get(r, 0)
            if claim > self.brain.epoch and epoch < claim:
                self.ahead_of.pop(r, None)
                self.unbacked.add(r)  # from now on its claims count once it serves them
                self.reject(ProtocolError(claims.UNBACKED_EPOCH, f"{r} claims plan epoch "
                                          f"{claim} and serves {max(epoch, 0)} or none"),
                            self.keys.robot_plan(r))
