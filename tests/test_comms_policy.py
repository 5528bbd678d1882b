"""`--comms visibility:...,policy=recall`: the fleet's policy before issue 15 (a robot cut off
is dead, recalled, its rooms re-planned) under the radio model, the comparator of
`qlacs experiment --comms`; `policy=carry` (the default) keeps working out of contact."""

from __future__ import annotations

import pytest

from deploy.sim import invariants
from deploy.sim.mission import SimSpec, simulate
from qlacs_kernel.comms import CommsSpec, parse_comms
from qlacs_kernel.errors import ConfigError
from qlacs_kernel.mine_gen import generate_mine

TUNNEL = generate_mine(kind="tunnel", rooms=30, exits=1, seed=3)  # 15.8 deep from the outside


def _run(comms: str, seed: int = 1):
    spec = SimSpec(mine=TUNNEL, robots=4, comms=parse_comms(comms), time_scale=1.0)
    return simulate(spec, [], seed=seed, keep_log=True)


def test_policy_parses_checks_and_round_trips():
    assert parse_comms("visibility").policy == "carry" == CommsSpec().policy
    spec = parse_comms("visibility:max=10,policy=recall")
    assert (spec.max_cost, spec.policy, spec.carries) == (10.0, "recall", False)
    assert parse_comms("visibility:policy=carry").carries and not parse_comms("full").carries
    assert parse_comms(spec.label) == spec
    # The default policy is left out of the label: replay commands read as they did.
    assert parse_comms("visibility:max=5").label == "visibility:max=5,relays=0"
    for text, says in [("visibility:policy=stop", "policy 'stop' is not one"),
                       ("visibility:policy", "policy needs a value, e.g. policy=recall"),
                       ("visibility:policy=recall,policy=carry", "policy is given twice")]:
        with pytest.raises(ConfigError) as err:
            parse_comms(text)
        assert says in str(err.value) and "\n" not in str(err.value)


def test_recall_declares_a_robot_cut_off_dead_and_carry_does_not():
    """The same tunnel, radio and seed: under recall the robots beyond the range are counted
    dead when their tokens vanish (the baseline of docs/comms.md), under carry nobody is."""
    recall, carry = _run("visibility:max=5,policy=recall"), _run("visibility:max=5")
    assert recall.digest != carry.digest
    dead = [x["id"] for x in recall.report["robots"] if x["status"] == "dead"]
    assert dead, "nobody cut off was declared dead under recall"
    logs = [text for _, _, _, text in recall.logs]
    assert any("marked dead" in text for text in logs)
    assert not any("out of contact: carrying on" in text for text in logs)
    # What the invariants flag is that policy: healthy robots declared dead.
    assert any(v.invariant == "never a healthy robot dead"
               for v in invariants.check(recall, TUNNEL, 1))
    assert {x["status"] for x in carry.report["robots"]} == {"shutdown"}
    assert invariants.check(carry, TUNNEL, 1) == []


def test_recall_is_the_radio_model_with_the_cores_of_full():
    """Under recall the radio still cuts (the log shows the components), and with every radio
    in range a recall mission is the full one, put for put: the same keys at the same
    instants (the results' bodies differ by the inspection time they carry under
    visibility); carry's coordinator also acknowledges every robot's results again every
    2 s: more puts."""
    out = _run("visibility:max=5,policy=recall")
    assert [x for x in out.log if " radio " in x and "|" in x]

    def puts(o):
        return [x.rsplit(" ", 1)[0] for x in o.log if " put " in x]

    full = _run("full")
    assert puts(_run("visibility:max=100,policy=recall")) == puts(full)
    assert puts(_run("visibility:max=100")) != puts(full)
