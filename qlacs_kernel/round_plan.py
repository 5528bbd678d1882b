"""A re-plan round's plan as a function of its commits, and the check of a plan a robot serves:
it must be what this function gives from the commits it carries (issue 17).

The survivors of a death each commit where they will stand (`ReplanCommit`); the plan of the
round is `round_routes(base routes, rooms, commits, mine, seed)`, deterministic, so every
survivor computes the same one. A plan computed by a robot carries the commits it was made
from, as their senders published them (`Plan.commits`): whoever receives it recomputes it
from them (`check_plan`) instead of believing the robot that serves it. Commits are each their
sender's (the envelope names it; end-to-end signatures make that true), so a stolen identity
can lie only in its own commit, as it could by following its route dishonestly.

Pure: the re-planner is passed in (`qlacs_kernel.replan.replan` or the simulator's memoised
copy); no I/O, no clock.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from typing import Any

from qlacs_kernel import claims
from qlacs_kernel import protocol as p
from qlacs_kernel.errors import ProtocolError
from qlacs_kernel.keys import natural_key
from qlacs_kernel.mine import Mine
from qlacs_kernel.trust import third_robots

Walk = list[tuple[str, float]]
FORGED_PLAN = "forged-plan"  # a plan that is not what its commits give


def held_inspected(commits: Mapping[str, p.ReplanCommit], walks: Mapping[str, Walk]
                   ) -> dict[str, str]:
    """The rooms a round's commits hold inspected, each with the robot it is put down to: a
    room a commit lists among the visits its robot has made (its word about its own walk,
    which is all a stolen identity can say), or one that every robot with the room still
    ahead on its walk lists too (none: any commit's word, as a dead robot's result heard by
    one survivor). The union of the lists let one forged commit make the others skip rooms
    ahead of them (found by the simulator); every commit was too strict (a survivor that had
    not heard a dead robot's last result yet had its room inspected again, in a real
    mission). The room a commit stands in, undecided, counts inspected on another's word only
    if a robot outside the round has it on its walk too (a dead robot may have inspected it):
    a thief's commit made R4 walk past D, the room it stood in, which no other robot could
    have inspected (run 170 of a byzantine campaign on a loaded network); a survivor's word
    for the room another stood in, where a robot since dead had inspected it, saves a second
    inspection (grid run 3). `walks`: the base plan's, on which the commits were made (on
    the round's new walks a dead robot's rooms lie ahead of their new owners:
    `robot_agent.rounds.Rounds.set_round_plan`). Deterministic in its arguments."""
    order = sorted(commits, key=natural_key)
    lists = {r: set(commits[r].inspected) for r in order}
    ahead = {r: {x[0] for x in walks.get(r, ())[commits[r].step + 1:]} for r in order}
    at = {r: walks[r][commits[r].step][0] for r in order
          if 0 <= commits[r].step < len(walks.get(r, ()))}
    others = {x[0] for r, w in walks.items() if r not in commits for x in w}
    held: dict[str, str] = {}
    for r in order:
        own = {x[0] for x in walks.get(r, ())[:commits[r].step + 1]}
        for room in sorted(lists[r] - held.keys(), key=natural_key):
            if room in own or all(room in lists[q] for q in order if room in ahead[q]) and (
                    room in others or all(room in lists[q] for q in order
                                          if at.get(q) == room)):
                held[room] = r
    return held


def round_routes(routes: Mapping[str, Walk], rooms: list[str],
                 commits: Mapping[str, p.ReplanCommit], mine: Mine, seed: int,
                 replanner: Callable | None = None
                 ) -> tuple[dict[str, Walk], float, float, float]:
    """The round's new routes (history kept, so step numbers stay valid): (routes, makespan,
    lower bound, planning seconds). `routes` are the base plan's walks, `seed` the plan's
    seed + base epoch + 1. Deterministic in its arguments."""
    inspected = set(held_inspected(commits, routes))
    suspect: set[str] = set()
    recheck: set[str] = set()
    rechecked: set[str] = set()
    disputed: dict[str, set[str]] = {}
    for c in commits.values():
        suspect.update(r for r, kinds in c.suspect.items() if kinds)
        recheck.update(c.recheck)
        rechecked.update(c.rechecked)
        for room, robots in c.disputed.items():
            disputed.setdefault(room, set()).update(robots)
    # With sensors in doubt and a healthy robot alive, the healthy robots take every room
    # left and every room awaiting re-inspection; the suspect ones walk out. A disputed room
    # goes to a robot that is neither disputant (`trust.third_robots`): while one lives, the
    # disputants walk out too; else the room stays disputed (its worse verdict stands).
    healthy = [r for r in commits if r not in suspect]
    doubt = bool(healthy) and bool(suspect & set(commits) or recheck - rechecked)
    disputed = {room: robots for room, robots in disputed.items()
                if room in recheck and room not in rechecked}
    able, plannable = third_robots(healthy, disputed)
    remaining = [r for r in rooms if r not in inspected or (
        doubt and r in recheck - rechecked and (r not in disputed or r in plannable))]
    planners = {r: c for r, c in commits.items() if not doubt or r in able}
    starts = {r: (c.room, c.cost) for r, c in planners.items()}
    # Warm start: each survivor's route ahead of its commit point, as every survivor knows
    # it from the current plan (so all start from the same solution).
    current = {r: [room for room, _ in routes[r][c.step:]] for r, c in planners.items()}
    if replanner is None:
        from qlacs_kernel.replan import replan  # the planner (and numpy) only when needed

        replanner = replan
    result = replanner(mine, starts, remaining, seed, current=current)
    walks = dict(result.walks)
    if len(planners) < len(commits):
        from qlacs_kernel.replan import expand

        for r, c in commits.items():
            if r not in planners:
                walks[r] = (expand(mine, [c.room, mine.outside], c.cost)
                            if c.room != mine.outside else [(c.room, c.cost)])
    new = {r: list(routes[r][:c.step]) + walks[r] for r, c in commits.items()}
    makespan = max(w[-1][1] for w in walks.values())
    return new, makespan, result.lower_bound, result.planning_time_s


def commits_of(plan: p.Plan, check: Callable[[p.Envelope], None] | None = None
               ) -> dict[str, p.ReplanCommit]:
    """The commits a plan carries, each checked to be its sender's own (`check`: that its
    sender signed it, for its event key; it raises if not)."""
    out: dict[str, p.ReplanCommit] = {}
    for raw in plan.commits:
        env = p.decode(raw, expect=p.ReplanCommit)
        if check is not None:
            check(env)
        if env.sender != env.msg.robot:
            raise ProtocolError(FORGED_PLAN, f"plan epoch {plan.epoch} by {plan.by} carries "
                                f"{env.msg.robot}'s commit sent by {env.sender}")
        out[env.msg.robot] = env.msg
    return out


def check_plan(plan: p.Plan, base: p.Plan, base_routes: Mapping[str, Walk], mine: Mine,
               seen_dead: set[str], me: str | None,
               replanner: Callable | None = None) -> None:
    """Refuse (`ProtocolError`) a plan a robot serves unless it is the round's plan: made on
    `base` (whose walks are `base_routes`) from the commits it carries, every live robot of
    the base plan committed for the same dead set, every death seen by the receiver (`me`,
    None for the coordinator) itself."""
    what = f"plan epoch {plan.epoch} by {plan.by}"
    claims.check_deaths(plan.by, plan.dead, seen_dead, me, what)
    commits = commits_of(plan)
    dead = sorted({r for r in plan.dead if r in base.routes}, key=natural_key)
    want = sorted(set(dead) | set(base.dead), key=natural_key)
    if plan.epoch <= base.epoch or sorted(plan.dead, key=natural_key) != want:
        raise ProtocolError(FORGED_PLAN, f"{what}: not a re-plan of epoch {base.epoch}")
    if set(commits) != set(plan.routes) or not commits:
        raise ProtocolError(FORGED_PLAN, f"{what}: routes for {','.join(sorted(plan.routes))}"
                            f", commits of {','.join(sorted(commits)) or 'nobody'}")
    for r, c in commits.items():
        if c.base_epoch != base.epoch or c.dead != dead or r not in base_routes:
            raise ProtocolError(FORGED_PLAN, f"{what}: {r}'s commit is for another round")
    routes, *_ = round_routes(base_routes, list(base.rooms), commits, mine,
                              base.seed + base.epoch + 1, replanner)
    if _norm(routes) != _norm(plan.routes):
        raise ProtocolError(FORGED_PLAN, f"{what}: its routes are not what its commits give")


def _norm(routes: Mapping[str, Any]) -> dict[str, list[tuple[str, float]]]:
    return {r: [(str(x[0]), round(float(x[1]), 9)) for x in w] for r, w in routes.items()}


def round_plan(base: p.Plan, commit_payloads: list[bytes], mine: Mine, *, by: str,
               epoch: int | None = None, made_at: float = 0.0, t: float | None = None,
               replanner: Callable | None = None, base_payload: bytes = b"") -> p.Plan:
    """The plan of a round on `base` from its commits (as their senders published them), as
    any survivor computes it: what `check_plan` accepts. (Tests and the simulator's attacker
    start from it; a robot computes its own with its brain's state, `Recovery._replan`.)"""
    commits = {}
    for raw in commit_payloads:
        c = p.decode(raw, expect=p.ReplanCommit).msg
        commits[c.robot] = c
    base_routes = {r: [(str(x[0]), float(x[1])) for x in w] for r, w in base.routes.items()}
    routes, makespan, bound, secs = round_routes(base_routes, list(base.rooms), commits, mine,
                                                 base.seed + base.epoch + 1, replanner)
    dead = {r for c in commits.values() for r in c.dead} | set(base.dead)
    return p.Plan(epoch=epoch or base.epoch + 1, planner="minmax", seed=base.seed,
                  mine=base.mine, outside=base.outside, rooms=list(base.rooms),
                  routes={r: [[room, cost] for room, cost in w] for r, w in routes.items()},
                  makespan=makespan, lower_bound=bound, planning_time_s=secs,
                  dead=sorted(dead, key=natural_key), by=by, made_at=made_at,
                  edges=base.edges, exits=base.exits, t=t,
                  commits=[commit_payloads[i] for i in sorted(
                      range(len(commit_payloads)), key=lambda i: natural_key(
                          p.decode(commit_payloads[i], expect=p.ReplanCommit).msg.robot))],
                  base=base_payload)
