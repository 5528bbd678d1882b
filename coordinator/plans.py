"""Plans: the first one, which the coordinator computes once the robots and the sensors are
in, and the survivors' re-plans, which the robots compute after a death and the coordinator
fetches from them (a `Query` of the plan each robot follows), records and republishes. All
without I/O: store writes are `Persist` actions, publications `Put`s, the plan queryable's
answer a `Serve`.

`Plans` is the part of `coordinator.core.CoordinatorCore` that handles plans."""

from __future__ import annotations

from dataclasses import dataclass, field

from coordinator.intake import RobotIntake
from coordinator.routes import make_plan
from qlacs_kernel import effects as fx
from qlacs_kernel import protocol as p
from qlacs_kernel.errors import ProtocolError
from qlacs_kernel.fleet import check_entrances, default_entrances

#: Seconds between two fetches of the robots' plans, and how long one waits for replies.
FETCH_PERIOD_S = 0.5
FETCH_TIMEOUT_S = 1.0


@dataclass
class Fetch:
    """A query of the robots' plans in flight: every epoch heard (the first reply of each),
    and per epoch who sent it first and its routes (survivors must agree)."""

    tag: str
    plans: dict[int, list[tuple[p.Plan, bytes, str]]] = field(default_factory=dict)
    served: dict[str, int] = field(default_factory=dict)  # robot -> newest epoch it served
    claimed: dict[str, int] = field(default_factory=dict)  # robot -> epoch claimed when sent


class Plans(RobotIntake):
    #: The planner (`coordinator.routes.make_plan`); the simulator gives a memoised one, the
    #: same function computed once per problem in a process that runs many missions.
    plan_with = staticmethod(make_plan)
    plan_payload: bytes | None  # the newest plan as published: what the plan key serves
    _fetch: Fetch | None  # the robots' plans asked for, not all in yet
    _fetches: int  # queries of the robots' plans so far
    _last_fetch: float | None  # when the last one was sent

    def _plan(self) -> None:
        """Plan for the robots that joined (phase "planning" until it is published)."""
        s, m = self.s, self.m
        robots = m.joined()[: s.robots]
        extra = m.joined()[s.robots:]
        if extra:
            self._log(fx.warning, f"more robots than expected joined; leaving out "
                      f"{', '.join(extra)}")
        asked = {r: m.robots[r].entrance for r in robots if m.robots[r].entrance}
        check_entrances(s.mine, asked)
        defaults = default_entrances(s.mine, robots)
        entrances = {r: asked.get(r) or defaults[r] for r in robots}
        m.phase = "planning"
        m.plan = self.plan_with(s.mine, entrances, s.planner, s.seed,
                                time_budget_s=s.time_budget_s)

    def _publish_plan(self) -> None:
        """Publish the plan `_plan` made, at the next event or wake-up after it: then `now`
        is the time the planner finished (over Zenoh; in the simulator no time passed), which
        is the plan's made_at (a replay reads it from there)."""
        s, m = self.s, self.m
        plan = m.plan
        assert plan is not None
        robots = plan.robots
        m.plan_at = self._wall()
        mine = s.mine
        msg = p.Plan(epoch=1, planner=plan.planner, seed=plan.seed, mine=mine.name,
                     outside=mine.outside, rooms=list(mine.rooms),
                     routes={r: [[room, cost] for room, cost in plan.walks[r]] for r in robots},
                     makespan=plan.makespan, lower_bound=plan.lower_bound,
                     planning_time_s=plan.planning_time_s, made_at=m.plan_at,
                     edges=[[a, b, w] for a, b, w in mine.edges], exits=list(mine.exits))
        self.plan_payload = self.enc.encode(msg, m.plan_at, self.keys.plan)
        m.plans = [msg]
        self._persist("save_plan", 1, self.plan_payload, {"by": "coordinator", "dead": [],
                                                          "at": msg.made_at})
        self._event("plan", _plan_event(msg))
        for r in robots:
            self._save_robot(r)
        self._out += [fx.Serve(self.keys.plan, self.plan_payload),
                      fx.Put(self.keys.plan, self.plan_payload)]
        m.phase = "running"
        self._log(fx.info, f"plan epoch 1 ({plan.planner}, seed {plan.seed}): makespan "
                  f"{plan.makespan:g}, lower bound {plan.lower_bound:g}, planned in "
                  f"{plan.planning_time_s:.3f} s")
        for r in robots:
            self._log(fx.info, f"  {r}: {'-'.join(room for room, _ in plan.walks[r])} "
                      f"(cost {plan.costs[r]:g})")

    def _plan_behind(self) -> bool:
        """A robot still up follows a newer plan than we hold (the survivors re-planned and we
        have not fetched it yet): the report must have it, so the mission is not over yet."""
        latest = self._latest_epoch()
        return any(e > latest for rid, e in self._epochs.items() if rid in self.robot_tokens)

    # -- the survivors' plans -------------------------------------------------------------

    def _follow_plans(self) -> None:
        """When a robot follows a newer plan than ours, ask the robots for theirs."""
        if not self._fetch_wanted or self._fetch is not None or (
                self._last_fetch is not None
                and self.now < self._last_fetch + FETCH_PERIOD_S):
            return
        self._last_fetch = self.now
        self._fetch_wanted = False
        self._fetches += 1
        self._fetch = Fetch(f"plans-{self._fetches}", claimed=dict(self._epochs))
        self._out.append(fx.Query(self._fetch.tag, self.keys.robot_plans, FETCH_TIMEOUT_S))

    def _fetched(self, e: fx.Reply | fx.QueryDone) -> None:
        f = self._fetch
        assert f is not None
        if isinstance(e, fx.QueryDone):
            self._fetch = None
            if not f.served and self._plan_behind():
                # No robot answered, and one up says it follows a newer plan: ask again. (Not
                # otherwise: a restarted coordinator asked a hung robot, the only one up, every
                # second for an hour, and a mission with a fetch open does not end.)
                self._fetch_wanted = True
            # Every epoch newer than ours, in order: a robot still on epoch 2 while others
            # follow 3 must not make the mission's record (report, progress, status) jump
            # from 1 to 3. Each is checked on the epoch before it (`Claims.plan_checked`).
            for epoch in sorted(f.plans):
                self._take_plans(f, epoch)
            self.claims_backed(f.served, f.claimed)
            return
        chunks = self.keys.chunks(e.key)
        who = chunks[1] if len(chunks) == 3 and chunks[0] == "robot" else "?"
        if e.payload is None:
            return
        try:
            plan = self.auth.open(e.key, e.payload, expect=p.Plan, fresh=False).msg
        except ProtocolError as err:
            self._reject(err, self.keys.robot_plans)
            return
        f.served[who] = max(f.served.get(who, -1), plan.epoch)
        if plan.epoch > self._latest_epoch():
            f.plans.setdefault(plan.epoch, []).append((plan, e.payload, who))

    def _take_plans(self, f: Fetch, epoch: int) -> None:
        """The plans of one epoch robots served: the first that is what its commits give is
        recorded. Survivors compute each re-plan separately; they must agree. A disagreement
        is a bug (or a partition): logged and counted in the report."""
        good: list[tuple[p.Plan, bytes]] = []
        for plan, payload, who in f.plans[epoch]:
            try:
                checked = self.plan_checked(plan)
            except ProtocolError as err:
                f.served[who] = -1 if f.served.get(who) == epoch else f.served[who]
                self._reject(err, self.keys.robot_plan(who))
                continue
            if checked is None:
                self._fetch_wanted = True  # its base epoch first
            elif not any(x.routes == plan.routes for x, _ in good):
                if good:
                    self.m.disagreements += 1
                    self._log(fx.error, f"survivors disagree on plan epoch {epoch}: "
                              f"{good[0][0].by} and {plan.by} computed different routes")
                good.append((plan, payload))
        if good:
            self._new_plan(*good[0])

    def _new_plan(self, plan: p.Plan, payload: bytes) -> None:
        """Record a survivors' plan and publish it for everyone who follows the mission."""
        if not self.m.on_plan(plan):
            return
        self._persist("save_plan", plan.epoch, payload, {"by": plan.by, "dead": plan.dead,
                                                         "at": plan.made_at})
        self._event("plan", _plan_event(plan), plan.t)
        self.contest_ends(plan)
        for rid in plan.dead:
            self._event_lost(rid, plan.t)
            self._save_robot(rid)
            self._save_failure(rid)
        # Republished under our name: the plan key is the coordinator's.
        self.plan_payload = self._encode(plan, self.keys.plan)
        self._out += [fx.Serve(self.keys.plan, self.plan_payload),
                      fx.Put(self.keys.plan, self.plan_payload)]
        why = (f"leaves out {','.join(plan.dead)}" if plan.dead else
               "gives the rooms left to robots whose sensors are healthy")
        self._log(fx.info, f"plan epoch {plan.epoch} (computed by {plan.by}, "
                  f"{plan.planning_time_s:.3f} s) {why}: makespan {plan.makespan:g}")
        for rid in sorted(plan.routes):
            self._log(fx.info, f"  {rid}: now planned to finish at cost "
                      f"{plan.routes[rid][-1][1]:g}")
        self.retake_deferred()

def _plan_event(plan: p.Plan) -> dict:
    return {"epoch": plan.epoch, "by": plan.by, "planner": plan.planner,
            "makespan": plan.makespan, "lower_bound": plan.lower_bound, "dead": plan.dead,
            "planning_time_s": plan.planning_time_s, "routes": plan.routes}
