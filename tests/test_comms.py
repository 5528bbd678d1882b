"""The comms model (`qlacs_kernel.comms`, issue 15): SubT's visibility rule over the mine's
costs, mesh hops, the relay drop rule, and the `--comms` text it is given."""

from __future__ import annotations

import pytest
from conftest import SUBT, needs_shared

from deploy.spec import MissionSpec, SpecError
from qlacs_kernel import defaults
from qlacs_kernel.comms import (
    BASE,
    CommsSpec,
    Radios,
    drop_relay,
    parse_comms,
)
from qlacs_kernel.errors import ConfigError
from qlacs_kernel.mine_io import load_mine

MINE = load_mine("2ee")  # doors of cost 1 and 2; F and C one door from the outside H


def _together(labels: dict[str, str], *names: str) -> bool:
    return len({labels[n] for n in names}) == 1


def test_full_is_the_default_and_visibility_takes_the_subt_limit():
    assert parse_comms(None) == parse_comms("full") == CommsSpec()
    assert CommsSpec().full
    spec = parse_comms("visibility")
    assert not spec.full
    assert (spec.max_cost, spec.relays) == (10.0, 0) == (defaults.COMMS_COST_MAX,
                                                         defaults.COMMS_RELAYS)
    spec = parse_comms(" visibility:max=2.5, relays=3 ")
    assert (spec.max_cost, spec.relays) == (2.5, 3)
    for text in ("full", "visibility", "visibility:max=20", "visibility:relays=2,max=7.5"):
        spec = parse_comms(text)
        assert parse_comms(spec.label) == spec  # the replay command's text parses back


@pytest.mark.parametrize(("text", "says"), [
    ("radio", "unknown mode 'radio'"),
    ("full:max=3", "full takes no settings"),
    ("visibility:max=-1", "max must be a finite cost"),
    ("visibility:max=inf", "max must be a finite cost"),
    ("visibility:max=nan", "max must be a finite cost"),
    ("visibility:max=ten", "max needs a number, got 'ten'"),
    ("visibility:relays=1.5", "relays needs a whole number"),
    ("visibility:relays=-1", "relays must be 0 or more"),
    ("visibility:range=3", "unknown setting 'range=3'"),
    ("visibility:max", "max needs a value, e.g. max=10"),
    ("visibility:max=1,max=2", "max is given twice"),
])
def test_bad_comms_text_is_one_line_naming_the_problem(text, says):
    with pytest.raises(ConfigError) as err:
        parse_comms(text)
    assert says in str(err.value) and "\n" not in str(err.value)
    assert str(err.value).startswith("--comms ")


def test_two_radios_hear_each_other_within_the_cost_limit():
    near = Radios(MINE, 1.0)
    assert near.hears("F", "H") and near.hears("C", "H") and near.hears("F", "G")
    assert not near.hears("G", "H")  # G-F-H costs 2
    assert near.hears("A", "A")  # one room costs 0
    assert Radios(MINE, 2.0).hears("G", "H") and not Radios(MINE, 3.9).hears("A", "H")
    assert Radios(MINE, 4.0).hears("A", "H")  # at the limit still in range (SubT: cost > max cuts)


def test_messages_hop_over_any_chain_of_radios_in_range():
    radios = Radios(MINE, 2.0)
    alone = radios.components({BASE: "H", "R1": "A"})  # A is 4 from the outside
    assert not _together(alone, BASE, "R1")
    chain = radios.components({BASE: "H", "R1": "A", "R2": "D"})  # A-D 2, D-H 2
    assert _together(chain, BASE, "R1", "R2")
    two = radios.components({BASE: "H", "R1": "A", "R2": "B", "R3": "F"})
    assert _together(two, BASE, "R2", "R3") and _together(two, "R1", "R2")
    # The label is the first radio of the component, in the order given.
    assert radios.components({"R9": "A", BASE: "H"}) == {"R9": "R9", BASE: BASE}


def test_relays_are_dropped_where_going_on_would_cut_the_robot_off():
    radios = Radios(MINE, 1.0)
    assert drop_relay(radios, [], "F", "G", left=1)  # F hears base, G does not, G hears F
    assert not drop_relay(radios, [], "F", "G", left=0)  # none left
    assert not drop_relay(radios, ["F"], "F", "G", left=1)  # G is reached through F's relay
    assert not drop_relay(radios, [], "G", "F", left=1)  # towards base: still in contact
    assert not drop_relay(radios, [], "G", "E", left=1)  # G itself is out of contact
    # D is in contact through F's relay; A is not, and A does not hear D (a door of 2 > 1):
    # a relay in D could not bridge it, so it is kept.
    assert radios.reaches_base("D", ["F"]) and not drop_relay(radios, ["F"], "D", "A", left=1)
    assert drop_relay(Radios(MINE, 2.0), [], "D", "A", left=1)


def test_mission_spec_takes_visibility_and_refuses_what_real_processes_lack_in_one_line():
    assert MissionSpec(comms="full").comms == "full"
    assert MissionSpec(comms="visibility:max=10").comms == "visibility:max=10"
    assert MissionSpec(comms="visibility:relays=2").comms == "visibility:relays=2"
    assert MissionSpec(comms="visibility:fading=on").comms == "visibility:fading=on"
    for comms, clock, says in (
            ("visibility", "sim", "not built with --clock sim for real processes"),):
        with pytest.raises(SpecError) as err:
            MissionSpec(comms=comms, clock=clock)
        assert str(err.value).startswith(f"--comms {comms!r}: {says}")
    with pytest.raises(SpecError) as err:
        MissionSpec(comms="wifi")
    assert str(err.value) == ("--comms 'wifi': unknown mode 'wifi' (use full, or "
                              "visibility[:max=C, relays=K, fading=on|off|M, "
                              "policy=carry|recall])")


@needs_shared
def test_subt_tunnel_costs_are_the_dot_labels_and_hops_extend_the_range():
    mine = load_mine(SUBT / "tunnel_circuit_practice_01.dot")
    radios = Radios(mine, 10.0)
    # The base station (the outside H) -1- 211 -6- 234 -6- 233 (tile 0 is the base station).
    assert (radios.cost("211", "H"), radios.cost("234", "H"), radios.cost("233", "H")) == (
        1.0, 7.0, 13.0)
    assert radios.hears("234", "H") and not radios.hears("233", "H")
    assert Radios(mine, 20.0).hears("233", "H")
    lone = radios.components({BASE: "H", "R1": "233"})
    assert not _together(lone, BASE, "R1")
    hop = radios.components({BASE: "H", "R1": "233", "R2": "234"})
    assert _together(hop, BASE, "R1", "R2")
    # One relay per door out: 234 in contact, 233 not, so a relay goes down in 234; with it
    # there, 233 is in contact and the next relay waits for the door after.
    assert drop_relay(radios, [], "234", "233", left=2)
    assert radios.reaches_base("233", ["234"])
    assert not drop_relay(radios, ["234"], "234", "233", left=2)


def test_an_inventory_takes_comms_and_refuses_visibility(tmp_path):
    from deploy.inventory import load_inventory

    def inventory(comms: str):
        path = tmp_path / "hosts.toml"
        path.write_text(f'[mission]\nmine = "2ee"\ncomms = "{comms}"\n\n'
                        '[hosts.a]\nssh = "a"\naddress = "10.0.0.1"\n\n'
                        '[roles]\nrendezvous = "a"\ncoordinator = "a"\nsensors = "a"\n\n'
                        '[robots]\nR1 = "a"\n')
        return load_inventory(path)

    assert inventory("full").spec.comms == "full"
    with pytest.raises(ConfigError) as err:
        inventory("visibility:max=20")
    assert "comms 'visibility:max=20': not built for qlacs launch" in str(err.value)
