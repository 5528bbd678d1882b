"""How a robot's core copes with failures: re-plan rounds when robots die (`brain`), doubt
after a freeze, and a cut link.

- A freeze. A robot that did not run for longer than most of its lease (SIGSTOP, starved,
  frozen: the shell's `Resumed`) may have been declared dead meanwhile, and the deaths it sees
  next may be its own links timing out. For SUSPECT_S it decides nothing, fetches the plans the
  others made meanwhile and doubts deaths; then it keeps only those liveliness confirms.
- A cut link. A silent sensor, or every other process vanishing at once, makes the robot ask
  whether anyone answers; if no one does and it heard no one meanwhile (on a starved machine
  answers come late, messages still come), it is cut off: it decides nothing and asks again
  until someone answers (then, as after a freeze, checks whether its work was reassigned), or
  gives up after the join timeout and hands over what it holds.
- Rounds. Survivors commit where they will stand; once every live robot's commit for the same
  dead set is in, the round's leader computes the plan every survivor would compute, and the
  others fetch it from the leader (or compute it themselves if it does not come).
"""

from __future__ import annotations

from dataclasses import dataclass, field

from qlacs_kernel import effects as fx
from qlacs_kernel import protocol as p
from qlacs_kernel.keys import natural_key
from qlacs_kernel.round_plan import commits_of
from robot_agent import plans

# On a loaded host the four periods below stretch by `RobotSettings.every`.
COMMIT_RESEND_S = 0.5  # how often an open re-plan commit is sent again
FETCH_EVERY_S = 1.0  # how often to look for a newer plan when others follow one
LEADER_WAIT_S = 30.0  # how long to wait for the round leader's plan before computing it too
LEADER_FETCH_S = 0.5  # how often to ask the round leader for it meanwhile
SUSPECT_S = 2.0  # after a freeze, how long deaths are doubted and nothing is decided
SUSPECT_FETCH_S = 0.5  # how often plans are fetched meanwhile
ROUND_PROBE_LEASES = 2  # a round open this many leases asks whether anyone answers
ALIVE_QUERY_S = 1.0  # how long the liveliness check at the end of a doubt waits


@dataclass
class _Probe:
    """Does anyone answer? Our queries to the coordinator's and the robots' plan keys."""

    purpose: str  # read: a silent sensor; round: a round that does not close; contact: back?
    tags: set[str]
    answered: bool = False  # someone answered, or was heard meanwhile (`hearing`)


@dataclass
class _Check:
    """The liveliness check that ends a doubt: who is alive now."""

    tag: str
    dead_before: set[str]
    alive: set[str] = field(default_factory=set)
    gone: set[str] = field(default_factory=set)  # deaths seen while it was under way


class Recovery:
    """Failure handling of `RobotCore` (a mixin: it shares the core's state)."""

    def __init__(self) -> None:
        self.suspect_until = 0.0  # after a freeze or a cut: decide nothing, doubt deaths
        self.suspect_deaths: set[str] = set()
        self.cut_off = False  # no sensor nor coordinator answers: a cut link, not a fault
        self.cut_since = 0.0
        self.last_fetch = -1e18
        self._last_commit = -1e18
        self._announced: p.ReplanCommit | None = None
        self._leader_wait: tuple[object, float, float] | None = None  # (round, since, asked)
        self._probe: _Probe | None = None
        self._round_seen: tuple[object, float] | None = None  # (round, since) for the probe
        self._check: _Check | None = None

    def wall(self, now: float) -> float:
        return self.wall0 + now

    @property
    def ahead(self) -> bool:
        """Whether a robot we count alive follows a newer plan than ours."""
        b = self.brain  # (asked several times after every event: seldom anything to look at)
        return bool(self.ahead_of) and any(e > b.epoch and r not in b.dead
                                           for r, e in self.ahead_of.items())

    # -- plans ------------------------------------------------------------------------------

    def adopt(self, plan: p.Plan, payload: bytes, now: float) -> None:
        """Follow a newer plan (the coordinator's, or one the survivors computed)."""
        b = self.brain
        if plan.epoch <= b.epoch:
            return
        routes = {r: plans.walk(r, w, plan.outside) for r, w in plan.routes.items()}
        if self.mine is None and plan.edges:
            self.mine, why = plans.plan_mine(plan)
            if why:
                self.error(f"the plan's map of the mine is unusable ({why}): no re-planning")
        self.plan, self.plan_payload = plan, payload
        self.learn_walks(routes)
        self.contest_ends(routes, plan.epoch)
        self.out.actions.append(fx.Serve(self.keys.robot_plan(self.s.robot), payload))
        b.outside = plan.outside
        b.set_round_plan(plan.epoch, routes, set(plan.dead), plan.rooms,
                         commits_of(plan) if plan.commits else {})
        # Say so at once: the others (and the coordinator) fetch a plan they see someone follow,
        # and its maker may die the next moment (simulator: a plan two robots had was lost).
        self.publish_state(now)
        mine = routes.get(self.s.robot)
        if mine is not None:
            if plan.epoch == 1:
                self.entrance = mine[0][0]
            ahead = mine[self.run.step:] if plan.epoch > 1 else mine
            self.info(f"plan epoch {plan.epoch} (by {plan.by}): "
                      + (f"route {plans.show_route(ahead)} (cost {mine[-1][1]:g})" if ahead
                         else "nothing more for us: staying outside in reserve"))
        if self.deferred:
            self.replay_deferred(now)

    def recall(self) -> None:
        if not self.run.recalled:
            self.run.recalled = True
            self.warn("the others declared this robot dead and reassigned its rooms: "
                      "inspecting nothing more, handing over what it holds")

    def reserve_over(self) -> bool:
        """Outside, in reserve: done once every room is inspected, or once nobody is left who
        could still give us work (no round due, every other live robot outside too)."""
        b = self.brain
        if b.all_inspected():
            return True
        if b.round is not None or b.needs_round():
            return False
        busy = [r for r in b.participants() if r != self.s.robot and not b.idle(r)]
        if not busy:
            self.warn(f"rooms {','.join(r for r in b.rooms if r not in b.inspected_by)} are not "
                      "inspected and no robot is left to plan them")
        return not busy

    # -- doubt: a freeze, a cut link --------------------------------------------------------

    def freeze_threshold(self) -> float:
        """A pause longer than this (beyond any wait we chose) may have cost us our lease."""
        return max(0.75 * self.s.lease_ms / 1000.0, 0.25)

    def resumed(self, gap_s: float, now: float) -> None:
        if gap_s <= self.freeze_threshold():
            return
        self.warn(f"this robot did not run for {gap_s:.1f} s (frozen?); checking whether its "
                  "work was reassigned before it decides anything")
        self.suspect_until = now + SUSPECT_S
        self.last_fetch = -1e18
        self.abort_reading()

    def heard_gone(self, rid: str, now: float) -> None:
        """A robot's token vanished: dead, unless we are in doubt (checked at its end)."""
        if self.suspect_until and self._check is None:
            self.suspect_deaths.add(rid)
            return
        if self._check is not None:
            self._check.gone.add(rid)
        self.brain.heard_dead(rid, self.wall(now))
        self._last_relay = -1e18  # its unacknowledged results go to the store now

    def enter_cut_off(self, why: str, now: float) -> None:
        self.warn(f"{why}, and neither the coordinator nor any robot answers: this robot is "
                  "cut off; deciding nothing until it is back in contact")
        self.cut_off, self.cut_since = True, now
        self.suspect_until = now + SUSPECT_S
        self.last_fetch = -1e18

    def probe(self, purpose: str, now: float) -> None:
        """Ask the coordinator and every robot for their plan, within a lease: does anyone
        answer? (Their inbox threads answer even while their loops are busy.)"""
        if self._probe is not None:
            return
        timeout = self.s.lease_ms / 1000.0
        self._probe = _Probe(purpose, {self.ask("reach", key, timeout)
                                       for key in (self.keys.plan, self.keys.robot_plans)})

    def suspicion(self, now: float) -> None:
        """While in doubt: fetch plans; at the end, keep only the deaths liveliness confirms.
        Cut off: in doubt until someone answers again."""
        if now >= self.last_fetch + SUSPECT_FETCH_S:
            self.fetch_plans(now)
        if now < self.suspect_until or self._probe is not None or self._check is not None:
            return
        if self.cut_off:
            self.probe("contact", now)
            return
        tag = self.ask("alive", self.keys.alive_all("robot"), ALIVE_QUERY_S, liveliness=True)
        self._check = _Check(tag, set(self.brain.dead))

    def recovery_reply(self, what: str, ev: fx.Reply) -> None:
        if what == "reach" and self._probe is not None and ev.tag in self._probe.tags:
            if ev.payload is not None and ev.key != self.keys.robot_plan(self.s.robot):
                self._probe.answered = True
        elif what == "alive" and self._check is not None and ev.tag == self._check.tag:
            chunks = self.keys.chunks(ev.key)
            if len(chunks) == 3:
                self._check.alive.add(chunks[2])

    def recovery_done(self, what: str, tag: str, now: float) -> None:
        if what == "reach" and self._probe is not None and tag in self._probe.tags:
            self._probe.tags.discard(tag)
            if not self._probe.tags:
                probe, self._probe = self._probe, None
                if probe.purpose == "read":
                    self.contact_for_reading(probe.answered, now)
                elif probe.purpose == "round":
                    if not probe.answered and self.brain.round is not None:
                        self.brain.cancel_round()
                        self.enter_cut_off("the re-plan round found no one to agree with", now)
                else:
                    self._contact(probe.answered, now)
        elif what == "alive" and self._check is not None and tag == self._check.tag:
            check, self._check = self._check, None
            self.suspect_until = 0.0
            for rid in sorted(self.suspect_deaths - check.alive, key=natural_key):
                self.brain.heard_dead(rid, self.wall(now))
            # Counted dead before we knew we were cut off, and alive after all.
            for rid in sorted(check.alive & (check.dead_before - check.gone), key=natural_key):
                self.brain.heard_alive(rid)
            self.suspect_deaths.clear()

    def _contact(self, answered: bool, now: float) -> None:
        if not answered:
            if now - self.cut_since > self.s.join_timeout_s:
                self.error(f"no contact for {now - self.cut_since:.0f} s: giving up, handing "
                           "over what this robot holds")
                self.cut_off = False
                self.recall()
                return
            self.suspect_until = now + SUSPECT_S
            return
        self.cut_off = False
        self.warn("back in contact: checking whether this robot's work was reassigned "
                  "meanwhile")
        self.fetch_plans(now)

    # -- re-plan rounds ---------------------------------------------------------------------

    def rounds(self, now: float) -> None:
        """Open, refresh or close a re-plan round (see `brain`), as far as it goes now: a
        round just opened (or re-opened on more deaths) is looked at again at once, since it
        may be ready already (alone, or with every other commit in). Before, that second look
        waited for the next event, often only the echo of our own commit."""
        for _ in range(3):
            before = self.brain.round
            self._round_step(now)
            if self.brain.round is None or self.brain.round is before:
                return

    def _round_step(self, now: float) -> None:
        b = self.brain
        if b.declared_dead():
            self.recall()
            return
        if self.cut_off or self.suspect_until:
            # Nothing is decided while cut off or in doubt after a freeze, rounds included:
            # the commits that came in meanwhile are stale, and the others may have re-planned
            # without us (found by the simulator: a robot thawed into two old commits and
            # computed its own epoch 2 beside the survivors').
            return
        if self.ahead:
            # A robot we count alive follows a newer plan: fetch it rather than open, or
            # close, a round on our old one (found by the simulator: with messages lost, a
            # robot missed the leader's plan and computed another epoch 2 from fewer robots).
            if now >= self.last_fetch + self.s.every(FETCH_EVERY_S):
                self.fetch_plans(now)
            return
        if b.round is None:
            if b.needs_round() or (b.asked_to_round() and not b.all_inspected()):
                self._commit(b.open_round(self.run.step, self.wall(now)), now)
            return
        if b.all_inspected():
            b.cancel_round()
            return
        dead = frozenset((b.dead | b.plan_dead) & set(b.routes))
        if not b.needs_round() and not b.asked_to_round():
            # The death it was for was taken back (the robot shut down), or what we missed
            # came in. Not while another participant's commit is out: a commit cannot be taken
            # back, and a robot that left a round it was asked to join, then joined again
            # when asked, loops (found by the simulator: five robots re-opened and left one
            # round at the same instant for minutes of CPU). Such a round ends in a plan.
            b.cancel_round()
            return
        if dead != b.round.dead:
            self._commit(b.open_round(self.run.step, self.wall(now)), now)
        elif b.round_ready():
            if b.participants() == [self.s.robot] and not (self.coordinator_up or self.sensors_up):
                # Everyone else gone at once, the coordinator and the sensors too: our link is
                # cut (our side of a cut closes links late, one by one), and alone, without
                # sensors, there is nothing to plan for.
                b.cancel_round()
                self.enter_cut_off("every other process vanished", now)
            elif b.round_leader() == self.s.robot or self._leader_late(now):
                self._replan(now)
            else:
                self._ask_leader(b.round_leader(), now)
                if now >= self._last_commit + self.s.every(COMMIT_RESEND_S):
                    self._commit(b.round.commit, now)  # the leader may have missed ours
        else:
            if now >= self._last_commit + self.s.every(COMMIT_RESEND_S):
                self._commit(b.round.commit, now)
            self._round_overdue(now)

    def _round_overdue(self, now: float) -> None:
        """A round whose commits do not come within ROUND_PROBE_LEASES leases: does anyone
        answer at all? On the cut-off side of a cable the others' tokens vanish one by one, up
        to 20 s late, and the round waits for commits that cannot come (measured: a cut robot
        found itself cut off only when the last token went, 20 s after the cut)."""
        rd = self.brain.round
        if self._round_seen is None or self._round_seen[0] is not rd:
            self._round_seen = (rd, now)
        elif (now >= self._round_seen[1] + ROUND_PROBE_LEASES * self.s.lease_ms / 1000.0
              and self._probe is None):
            self._round_seen = (rd, now)  # at most one probe per period
            self.probe("round", now)

    def _leader_late(self, now: float) -> bool:
        """The round leader's plan has not come for LEADER_WAIT_S: compute it ourselves (the
        same plan: it depends only on the commits)."""
        w = self._leader_wait
        if w is None or w[0] is not self.brain.round:
            self._leader_wait = (self.brain.round, now, -1e18)
            return False
        if now < w[1] + self.s.every(LEADER_WAIT_S):
            return False
        self.warn(f"no plan from round leader {self.brain.round_leader()} within "
                  f"{self.s.every(LEADER_WAIT_S):.0f} s: computing it here")
        return True

    def _ask_leader(self, leader: str, now: float) -> None:
        """Fetch the round's plan from its leader (the coordinator, when up, republishes it
        too, and `adopt` takes whichever comes first)."""
        assert self._leader_wait is not None
        rd, since, asked = self._leader_wait
        if now < asked + self.s.every(LEADER_FETCH_S):
            return
        self._leader_wait = (rd, since, now)
        self.ask("plan", self.keys.robot_plan(leader), 0.5)

    def _commit(self, commit: p.ReplanCommit, now: float) -> None:
        """Publish our commit (again: a lost one would stall the round)."""
        if self.brain.round is not None and commit is not self._announced:
            self._announced = commit
            why = (f"robot(s) {','.join(commit.dead)} lost" if commit.dead else
                   f"sensors in doubt (suspect: {','.join(commit.suspect) or 'none'}; to "
                   f"re-inspect: {','.join(commit.recheck) or 'none'})")
            self.info(f"{why}: will stand at {commit.room} (step {commit.step}, cost "
                      f"{commit.cost:g}) until the survivors agree on a new plan")
        self._last_commit = now
        self.commit_bytes[self.s.robot] = self.out.send(self.keys.robot_event(self.s.robot),
                                                        commit, now)

    def _replan(self, now: float) -> None:
        """Every survivor's commit is in: compute the plan they all compute, and follow it."""
        b = self.brain
        assert b.round is not None and self.plan is not None
        if self.mine is None:
            self.error("the plan carries no map of the mine: cannot re-plan; carrying on")
            b.cancel_round()
            return
        routes, makespan, bound, secs = b.compute_round(self.mine, self.plan.seed)
        # Past every epoch we know was adopted, ours included: a robot that followed a plan
        # we never got (it died or froze before passing it on) must not meet another plan of
        # the same epoch (found by the simulator: two different epoch-2 plans, each followed
        # to the end by a survivor). The highest epoch then wins everywhere.
        epoch = max([b.epoch, *self.ahead_of.values()]) + 1
        plan = p.Plan(epoch=epoch, planner="minmax", seed=self.plan.seed,
                      mine=self.plan.mine, outside=self.plan.outside, rooms=list(b.rooms),
                      routes={r: [[room, cost] for room, cost in w] for r, w in routes.items()},
                      makespan=makespan, lower_bound=bound, planning_time_s=secs,
                      dead=sorted(b.round.dead | b.plan_dead, key=natural_key), by=self.s.robot,
                      made_at=self.wall(now), edges=self.plan.edges, exits=self.plan.exits,
                      t=self.t(), commits=[self.commit_bytes[r] for r in sorted(
                          routes, key=natural_key)],
                      base=b"" if self.plan.by == "coordinator" else self.plan_payload or b"")
        self.adopt(plan, self.out.encode(plan, now, self.keys.plan), now)

    def recovery_wakes(self) -> list[float]:
        """When failure handling wants to look in next."""
        out = []
        if self.suspect_until:
            out += [self.suspect_until, self.last_fetch + SUSPECT_FETCH_S]
        b = self.brain
        if self.ahead:
            out.append(self.last_fetch + self.s.every(FETCH_EVERY_S))
        elif b.round is not None:
            out.append(self._last_commit + self.s.every(COMMIT_RESEND_S))
            if self._round_seen is not None:
                out.append(self._round_seen[1] + ROUND_PROBE_LEASES * self.s.lease_ms / 1000.0)
            if self._leader_wait is not None:
                out += [self._leader_wait[1] + self.s.every(LEADER_WAIT_S),
                        self._leader_wait[2] + self.s.every(LEADER_FETCH_S)]
        return out
