"""SubT's log-normal fading (`qlacs_kernel.fading`, issue 15): the pure loss function, the
route it is taken over, and the ``fading=`` setting of ``--comms``."""

from __future__ import annotations

import math
import random

import pytest
from conftest import SUBT, needs_shared

from qlacs_kernel import defaults
from qlacs_kernel.comms import BASE, CommsError, Radios, parse_comms
from qlacs_kernel.errors import ConfigError
from qlacs_kernel.fading import (
    MAX_RANGE_M,
    SIGMA,
    Fading,
    check_mine,
    drop_probability,
    packet_drop,
    received_dbm,
)
from qlacs_kernel.mine import build_mine
from qlacs_kernel.mine_io import load_mine

BYTES = 300  # about a signed result's size

# O (outside) - A - B - C - D in a line, one unit apart, doors of cost 1.
LINE = build_mine(name="line", source="builtin:line", outside="O", exits=["A"],
                  edges=[("A", "B", 1), ("B", "C", 1), ("C", "D", 1)],
                  coords={"O": (0, 0), "A": (1, 0), "B": (2, 0), "C": (3, 0), "D": (4, 0)})


def test_the_loss_grows_with_range_and_with_cost():
    ranges = [5.0 * k for k in range(1, 60)]
    for cost in (0, 2, 5, 10):
        p = [drop_probability(r, cost, 0, BYTES) for r in ranges]
        assert p == sorted(p) and p[0] < p[-1]
    for r in (20.0, 60.0, 100.0):
        p = [drop_probability(r, c, 0, BYTES) for c in range(11)]
        assert p == sorted(p) and p[0] < p[-1]
    # Each radio crossed adds range_per_hop (2 m) to the range; a bigger message loses more.
    assert drop_probability(60.0, 4, 3, BYTES) > drop_probability(60.0, 4, 0, BYTES)
    assert drop_probability(60.0, 4, 0, 2000) > drop_probability(60.0, 4, 0, 100) > 0


def test_no_loss_close_by_and_all_but_certain_loss_at_the_limit():
    for r in (0.0, 1.0, 5.0, 7.0):
        assert drop_probability(r, 0, 0, BYTES) == 0.0
    assert drop_probability(0.0, 10, 0, BYTES) == 0.0  # one room: no range at all
    # At the competition's cost limit (10) a link is nearly dead from 40 m on ...
    assert drop_probability(40.0, 10, 0, BYTES) > 0.99
    # ... and at any cost beyond SubT's max_range.
    assert drop_probability(MAX_RANGE_M + 1, 0, 0, BYTES) == 1.0
    assert received_dbm(MAX_RANGE_M + 1, 0) == -math.inf


def test_the_packet_drop_is_subts_formula():
    # At the noise floor P/N = 1: BER = erfc(1), a byte is lost with that chance.
    assert packet_drop(-90.0, 1) == pytest.approx(math.erfc(1.0))
    assert packet_drop(-90.0, 10) == pytest.approx(1 - (1 - math.erfc(1.0)) ** 10)
    assert packet_drop(-90.0, 0) == 0.0
    # 20 dBm out, L0 40, exponent 2.5 + 0.2 * 5, over 10 m: 20 - (40 + 35 * 1) = -55 dBm.
    assert received_dbm(10.0, 5) == pytest.approx(-55.0)
    assert received_dbm(10.0, 5, hops=5) == pytest.approx(20 - (40 + 35 * math.log10(20.0)))


def test_the_fading_average_is_subts_two_draws():
    """One uniform draw against `drop_probability` loses messages as often as SubT's normal
    draw of the power (standard deviation sqrt(sigma)) followed by its packet drop."""
    rng = random.Random(5)
    for range_m, cost in ((80.0, 4), (160.0, 2), (300.0, 0), (60.0, 5)):
        mean = received_dbm(range_m, cost)
        n = 20_000
        lost = sum(packet_drop(rng.gauss(mean, math.sqrt(SIGMA)), BYTES) for _ in range(n)) / n
        expect = drop_probability(range_m, cost, 0, BYTES)
        assert 0.3 < expect < 0.6 and abs(lost - expect) < 0.015


def test_a_link_takes_the_route_of_the_smallest_biggest_hop():
    radios = Radios(LINE, 2.0)
    fading = Fading(radios, 20.0)
    rooms = {BASE: "O", "R1": "B", "R2": "C"}
    # Base hears R1 (cost 2) directly, not R2 (3): R2's route is through R1.
    assert fading.link(rooms, BASE, "R1") == (40.0, 2.0, 0)
    assert fading.link(rooms, BASE, "R2") == (40.0, 2.0, 1)
    assert fading.link(rooms, "R2", BASE) == (40.0, 2.0, 1)
    # A relay in A makes every hop cost 1: cheaper than the direct link, which it replaces.
    rooms = {BASE: "O", "relay0": "A", "R1": "B"}
    assert fading.link(rooms, BASE, "R1") == (20.0, 1.0, 1)
    assert fading.drop(rooms, BASE, "R1", BYTES) == drop_probability(20.0, 1.0, 1, BYTES)
    with pytest.raises(ValueError):
        fading.link({BASE: "O", "R1": "D"}, BASE, "R1")


def test_a_hop_below_the_noise_floor_is_no_link():
    """In range by cost, but too faded to carry even its keep-alives: the components leave
    it out, so it breaks as a cut (tokens too), and no route uses it."""
    radios = Radios(LINE, 4.0)
    fading = Fading(radios, 100.0)  # 100 m a unit: O-A 100 m at cost 1, O-D 400 m at cost 4
    assert fading.holds("O", "A") and radios.hears("O", "D") and not fading.holds("O", "D")
    assert received_dbm(400.0, 4) < -90.0 <= received_dbm(100.0, 1)
    rooms = {BASE: "O", "R1": "D"}
    assert radios.components(rooms) == {BASE: BASE, "R1": BASE}
    assert radios.components(rooms, fading.holds) == {BASE: BASE, "R1": "R1"}
    with pytest.raises(ValueError):
        fading.link(rooms, BASE, "R1")
    # Through a robot in B the two hops (200 m at cost 2 each) hold.
    rooms = {BASE: "O", "R2": "B", "R1": "D"}
    assert set(radios.components(rooms, fading.holds).values()) == {BASE}
    assert fading.link(rooms, BASE, "R1") == (200.0, 2.0, 1)


def test_a_mine_without_coordinates_cannot_fade():
    bare = build_mine(name="bare", source="builtin:bare", exits=["A"], edges=[("A", "B", 1)])
    with pytest.raises(ConfigError) as err:
        check_mine(bare)
    assert "no coordinates" in str(err.value) and "\n" not in str(err.value)
    check_mine(LINE)


@needs_shared
def test_a_subt_dot_map_has_no_positions_so_no_fading():
    from deploy.sim.mission import SimSpec

    mine = load_mine(str(SUBT / "tunnel_circuit_practice_01.dot"))
    with pytest.raises(ConfigError, match="a SubT .dot map gives none"):
        SimSpec(mine=mine, comms=parse_comms("visibility:fading=on"))


def test_fading_is_off_unless_asked_and_its_label_parses_back():
    assert parse_comms("visibility").fading == 0.0
    assert parse_comms("visibility:fading=off").label == "visibility:max=10,relays=0"
    on = parse_comms("visibility:max=5,fading=on,policy=recall")
    assert on.fading == defaults.FADING_METRES
    assert on.label == "visibility:max=5,relays=0,fading=on,policy=recall"
    for text in ("visibility:fading=on", "visibility:fading=7.5", "visibility:fading=0.3"):
        spec = parse_comms(text)
        assert parse_comms(spec.label) == spec
    assert parse_comms("visibility:fading=7.5").fading == 7.5


@pytest.mark.parametrize("text", ["visibility:fading=maybe", "visibility:fading=0",
                                  "visibility:fading=-2", "visibility:fading=inf",
                                  "visibility:fading=nan"])
def test_a_bad_fading_is_one_line(text):
    with pytest.raises(CommsError) as err:
        parse_comms(text)
    assert str(err.value).startswith(f"--comms {text!r}: fading needs on, off, or the metres")
    assert "\n" not in str(err.value)
