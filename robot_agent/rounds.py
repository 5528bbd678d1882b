"""Re-plan rounds: when a robot learns that robots of the plan died, it commits: "I will stand at
step k of my route (the room I am in, or the one I am walking to) and decide nothing until the
new plan", listing every room it knows inspected. Once it holds the commit of every live robot of
the plan for the same dead set, it computes the new plan itself (`qlacs_kernel.replan`: the rooms
no commit lists as inspected, split from the committed positions). Every survivor holds the same
commits, so every survivor computes the same plan, epoch + 1, with or without the coordinator.
Dead sets are merged: a commit naming more dead robots makes the others re-commit with the union.
A room a dead robot claimed but never reported is in no commit, so it is planned again.

The rounds of `robot_agent.brain.Brain` (a mixin: it shares the brain's state).
"""

from __future__ import annotations

from dataclasses import dataclass

from qlacs_kernel import protocol as p
from qlacs_kernel.keys import natural_key
from qlacs_kernel.mine import Mine
from qlacs_kernel.round_plan import held_inspected, round_routes

Walk = list[tuple[str, float]]
#: Shared Q of a room known inspected only from a commit: any value > 0 makes eq 11 ignore it.
_HEARD = 1e-9


@dataclass
class Round:
    """A re-plan round in progress: our commit and the others' for the same dead set."""

    base_epoch: int
    dead: frozenset[str]
    commit: p.ReplanCommit



class Rounds:
    """Re-plan rounds of `Brain` (a mixin: it shares the brain's state)."""

    def idle(self, robot: str) -> bool:
        """Whether a robot has decided every visit of its current route (it is outside)."""
        return self.progress.get(robot, 0) >= len(self.routes.get(robot, ()))

    def participants(self) -> list[str]:
        """Robots of the plan that are neither dead nor done: the ones a round waits for."""
        return sorted((r for r in self.routes if r not in self.dead and r not in self.done),
                      key=natural_key)

    def needs_round(self) -> bool:
        """Robots of the plan died that it does not leave out yet, and rooms are left; or
        rooms no healthy robot is planned to visit, and a healthy robot to give them to."""
        if any(r in self.routes for r in self.dead - self.plan_dead):
            return not self.all_inspected() and self.epoch > 0
        return bool(self._orphans()) and bool(self._healthy_set())  # cheap without doubt

    def commit_point(self, step: int) -> tuple[int, str, float]:
        """Where we will stand when we switch: the visit `step` (the room we are in, undecided,
        or the one we are walking to); past the end of our route, the outside where we wait."""
        route = self.route
        k = min(step, len(route) - 1)
        return k, route[k][0], route[k][1]

    def open_round(self, step: int, now: float) -> p.ReplanCommit:
        """Start (or restart, with a larger dead set) a round; returns our commit to publish."""
        dead = frozenset((self.dead | self.plan_dead) & set(self.routes))
        if self.round is not None and self.round.base_epoch == self.epoch:
            step = self.round.commit.step  # we already promised where we stand
        k, room, cost = self.commit_point(step)
        suspect, recheck, rechecked, disputed = self.trust.export()
        commit = p.ReplanCommit(
            robot=self.robot, base_epoch=self.epoch, dead=sorted(dead, key=natural_key), step=k,
            room=room, cost=cost, inspected=sorted(self.inspected_by, key=natural_key),
            detected={r: t for r, t in self.detected.items() if r in dead},
            suspect=suspect, recheck=recheck, rechecked=rechecked, disputed=disputed)
        self.round = Round(self.epoch, dead, commit)
        return commit

    def round_ready(self) -> bool:
        """Every participant committed for our round's dead set."""
        rd = self.round
        if rd is None:
            return False
        want = sorted(rd.dead, key=natural_key)
        return all(r == self.robot or (r in self.commits and self.commits[r].dead == want
                                       and self.commits[r].base_epoch == rd.base_epoch)
                   for r in self.participants())

    def round_leader(self) -> str:
        """Who computes the round's plan for everyone: the first participant. The plan depends
        only on the round's commits, so anyone may compute it; one does, so that dozens of
        survivors on one machine do not all spend the CPU on the same plan."""
        return self.participants()[0] if self.participants() else self.robot

    def round_commits(self) -> dict[str, p.ReplanCommit]:
        assert self.round is not None
        return {r: (self.round.commit if r == self.robot else self.commits[r])
                for r in self.participants()}

    def compute_round(self, mine: Mine, seed: int) -> tuple[dict[str, Walk], float, float, float]:
        """The new routes (`qlacs_kernel.round_plan.round_routes`): (routes, makespan, lower
        bound, planning seconds). Deterministic in the round's commits."""
        commits = self.round_commits()
        out = round_routes(self.routes, self.rooms, commits, mine, seed + self.epoch + 1,
                           self.replanner)
        self.heard_round(commits)
        return out

    def heard_round(self, commits: dict[str, p.ReplanCommit]) -> None:
        """What a round's commits tell us holds from now on: the route up to each commit
        point is decided, and the rooms they hold inspected are (`held_inspected`)."""
        for r, c in commits.items():
            self.heard_progress(r, c.step)
        for room, r in held_inspected(commits, self.routes).items():
            self.lost.discard(room)  # its committer holds the result, or the store has it
            self.inspected_by.setdefault(room, r)
            self.shared_q[room] = max(self.shared_q.get(room, 0.0), _HEARD)

    def set_round_plan(self, epoch: int, routes: dict[str, Walk], dead: set[str],
                       rooms: list[str], commits: dict[str, p.ReplanCommit]) -> None:
        """`set_plan`, and what the commits of the round that made it (if any) say is decided
        and inspected holds for us too, even if their results have not reached us yet (found
        by the simulator: survivors that missed a cut-off robot's results saw its rooms
        planned for nobody: a round). Read on the walks the round's planner read, the base
        plan's: on the new ones, a room a dead robot inspected that one survivor heard lies
        ahead of its new owner, and that survivor's word alone no longer counts (R3 inspected
        C again after R1's re-plan: CI of 2026-12-18)."""
        on_base = bool(commits) and all(c.base_epoch == self.epoch for c in commits.values())
        if on_base:
            self.heard_round(commits)
        self.set_plan(epoch, routes, dead, rooms)
        if commits and not on_base:  # made on a plan we never held: its walks are all we have
            self.heard_round(commits)

    def cancel_round(self) -> None:
        self.round = None
