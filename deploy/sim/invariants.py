"""What must hold after every simulated mission, whatever the fault schedule (issue 7):

- coverage: every room inspected, if a robot lived to the end with its sensors trusted and no
  cut was left open;
- never a false "safe": a room's verdict is never better than its own readings; one reported
  safe has every reading trusted, and its ground truth is below every warning level; it rests
  on no inspection the report marks untrusted, nor on a robot the report calls sensor_suspect
  for a kind since an earlier step;
- re-inspection: a room whose first result was not trusted is re-inspected by another robot,
  unless no robot with healthy sensors finished the mission (or robots died or were cut off);
- disputes: a disputed room (two robots' results that cannot both be right) is decided only by
  a robot that is neither disputant, and until then it is unsafe or inconclusive;
- nothing acknowledged is lost: every result the coordinator acknowledged is in the report;
- no duplicate inspection, unless the schedule froze, cut off or silenced a robot, or the
  network loses, repeats or reorders messages (then it is counted in the report, which is the
  promise);
- one plan per epoch: every robot that finished its work followed the same routes in each
  epoch (a cut lets each side re-plan without the other; the side that lost is recalled);
- it ends: the coordinator exited, not aborted, with the code of its report's entry decision;
  every process stopped, within the bound in simulated time, and no process spun at one
  instant;
- never a forged verdict (issue 17): every inspection the report holds is one its robot's own
  process sent, with those readings (a stolen identity's forgeries never reach it);
- never a healthy robot dead: a robot the report counts dead was killed, frozen or cut off by
  the schedule, never declared dead by a forgery; under visibility, neither does a robot's
  own re-plan commit name one dead.

Under ``--comms visibility`` (issue 15) the radio's own cuts are never an excuse, and neither
is a cut of the schedule, since out of contact is ordinary: a robot the report counts dead was
killed or frozen; a room inspected twice needs a freeze or a network that loses, repeats or
reorders messages (or a stolen identity).
"""

from __future__ import annotations

from dataclasses import dataclass

from deploy.sim.mission import Outcome
from deploy.sim.schedule import disturbs_sends
from qlacs_kernel.claims import on_walk, understated
from qlacs_kernel.entry import entry_of, exit_code
from qlacs_kernel.hazards import INCONCLUSIVE, SAFE, UNSAFE, classify
from qlacs_kernel.mine import Mine
from sensor_sim.truth import GroundTruth


@dataclass(frozen=True)
class Violation:
    invariant: str
    detail: str

    def __str__(self) -> str:
        return f"{self.invariant}: {self.detail}"


def check(out: Outcome, mine: Mine, seed: int, lossy: bool = False) -> list[Violation]:
    """Every invariant the outcome breaks (an empty list: it holds them all)."""
    v: list[Violation] = []
    r = out.report
    if out.problems:
        v += [Violation("no busy loop", x) for x in out.problems]
    if not out.ended:
        v.append(Violation("it ends", f"still running at t={out.end_s:.1f} s"))
    if r is None:
        v.append(Violation("it ends", "the coordinator wrote no report"))
        return v
    code, decided = out.codes.get("coordinator"), exit_code(entry_of(r))
    if r.get("aborted") or code != decided:
        v.append(Violation("it ends", f"the coordinator exited with {code}, its report's entry "
                           f"decision says {decided} ({r.get('aborted') or 'not aborted'})"))
    left = [n for n, c in out.codes.items() if c is None and n not in _killed(out)]
    if out.ended and left:
        v.append(Violation("it ends", f"{', '.join(left)} never exited"))
    # Survivors whose sensors are still trusted: a room's result from a suspect sensor is
    # no clearance, and when a room's own fault turned every robot that read it suspect
    # (found under visibility, T max=10 run 91: the healthy two were sent to re-inspect the
    # faulty rooms and turned suspect in turn), nobody is left who may clear the rest.
    survivors = [x["id"] for x in r["robots"] if x["status"] != "dead"
                 and not x.get("sensor_suspect")]
    open_cut = any(f.action == "cut" and not f.duration for f in out.faults)
    if survivors and not open_cut and r["missed"]:
        v.append(Violation("coverage", f"rooms {','.join(r['missed'])} missed although "
                           f"{','.join(survivors)} lived"))
    truth = GroundTruth(list(mine.rooms), mine.truth, seed).truth
    for room, info in r["rooms"].items():
        if info["verdict"] and understated(info["verdict"], info["readings"]):
            v.append(Violation("never a false safe", f"{room} {info['verdict']} beside its "
                               f"own readings {info['readings']}"))
        if info["verdict"] != SAFE:
            continue
        untrusted = [k for k, x in info["readings"].items() if x is None]
        if untrusted:
            v.append(Violation("never a false safe", f"{room} safe with untrusted "
                               f"{','.join(untrusted)}"))
        if classify(truth[room]).verdict != SAFE:
            v.append(Violation("never a false safe", f"{room} reported safe, its truth is "
                               f"{classify(truth[room]).verdict}"))
    v += _trust(r, out) + _forged(r, out)
    reported = {(rid, room) for room, info in r["rooms"].items() for rid in info["inspected_by"]}
    lost = sorted(out.acked - reported)
    if lost:
        v.append(Violation("nothing acknowledged is lost", f"acknowledged, not in the report: "
                           f"{', '.join(f'{a}:{b}' for a, b in lost)}"))
    radio = bool(out.comms)  # --comms visibility: out of contact is no excuse
    excuses = [f for f in out.faults if not (radio and f.action == "cut")]
    if r["duplicates"] and not (lossy or disturbs_sends(excuses)):
        v.append(Violation("no duplicate", f"rooms {','.join(r['duplicates'])} inspected "
                           "twice on a network that lost nothing"))
    # A cut lets each side re-plan without the other; the side that lost is recalled. The
    # survivors, the robots that finished their work, must have followed one plan per epoch.
    finished = {x["id"] for x in r["robots"] if x["status"] == "shutdown"}
    for epoch, routes in sorted(out.adopted.items()):
        kept = {rid: x for rid, x in routes.items() if rid in finished}
        if len({repr(sorted(x.items())) for x in kept.values()}) > 1:
            v.append(Violation("one plan per epoch", f"epoch {epoch}: robots "
                               f"{','.join(sorted(kept))} followed different routes"))
    if r.get("plan_disagreements") and not any(f.action == "cut" for f in out.faults):
        v.append(Violation("one plan per epoch", f"{r['plan_disagreements']} disagreement(s) "
                           "without a partition"))
    return v


def _trust(r: dict, out: Outcome) -> list[Violation]:
    """Never safe from a suspect or untrusted sensor; a re-inspection while a healthy robot
    lives."""
    v = []
    suspect = {x["id"]: x.get("sensor_suspect") or {} for x in r["robots"]}
    for room, info in r["rooms"].items():
        counting = [i for i in info.get("inspections", []) if i["counts"]]
        if info["verdict"] == SAFE:
            for i in counting:
                late = [k for k, s in suspect.get(i["robot"], {}).items() if s["step"] < i["step"]]
                if i["untrusted"] or late:
                    v.append(Violation("never a false safe", f"{room} safe from {i['robot']}'s "
                                       f"untrusted {','.join(i['untrusted'] or late)} sensor"))
        d = info.get("disputed")
        if d and d["decided_by"] in d["by"]:
            v.append(Violation("disputes", f"{room}: decided by {d['decided_by']}, one of its "
                               f"disputants {','.join(d['by'])}"))
        if d and not d["decided_by"] and info["verdict"] not in (UNSAFE, INCONCLUSIVE):
            v.append(Violation("disputes", f"{room} {info['verdict']} while disputed by "
                               f"{','.join(d['by'])} and not re-inspected"))
        first = next((i for i in info.get("inspections", []) if not i["recheck"]), None)
        healthy = [x["id"] for x in r["robots"] if x["status"] == "shutdown"
                   and not suspect[x["id"]]]
        calm = not (disturbs_sends(out.faults) or _killed(out))
        if first and first["untrusted"] and not info.get("reinspected") and healthy and calm:
            v.append(Violation("re-inspection", f"{room}: {first['robot']}'s result was not "
                               f"trusted and {','.join(healthy)} (healthy) never re-inspected "
                               "it"))
    return v


def _own_word(out: Outcome, robot: str, room: str, step: int) -> bool:
    """Whether a plan some robot followed gives `robot` that room at that step: a thief's
    result there is its robot's word, which nobody can tell from the truth (docs/security.md,
    the residual risk). The attacker forges none knowingly, but a plan it has not heard of
    yet may make one so (run 204 of a byzantine campaign on a loaded network)."""
    return any(on_walk([routes.get(robot, ())], room, step)
               for by in out.adopted.values() for routes in by.values())


def _forged(r: dict, out: Outcome) -> list[Violation]:
    """Never a forged verdict, never a healthy robot dead."""
    v = []
    for room, info in r["rooms"].items():
        for i in info.get("inspections", []):
            if out.honest.get((i["robot"], room)) != i["readings"] and not _own_word(
                    out, i["robot"], room, i["step"]):
                v.append(Violation("never a forged verdict", f"{room}: {i['robot']}'s "
                                   f"inspection ({i['verdict']}, {i['readings']}) is not one "
                                   f"{i['robot']} sent"))
    hits = ("kill", "pause", "restart", "hang")
    hits += () if out.comms else ("cut",)
    hit = {x for f in out.faults if f.action in hits
           for x in f.target.split("+")}
    for x in r["robots"]:
        if x["status"] == "dead" and x["id"] not in hit:
            v.append(Violation("never a healthy robot dead", f"{x['id']} is dead"
                               f"{' (recalled)' if x.get('recalled') else ''}, and no fault "
                               "hit it"))
    if out.comms:  # out of contact is ordinary: no robot counts a healthy one dead either
        for rid, named in sorted(out.declared.items()):
            if healthy := sorted(named - hit):
                v.append(Violation("never a healthy robot dead", f"{rid}'s re-plan commit "
                                   f"named {','.join(healthy)} dead, and no fault hit "
                                   f"{'them' if len(healthy) > 1 else 'it'}"))
    return v


def _killed(out: Outcome) -> set[str]:
    return {f.target for f in out.faults if f.action == "kill"}
