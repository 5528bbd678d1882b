"""The small tunnel the contact tests of `qlacs sim --comms visibility` run on, and how they
run it (`test_sim_contact.py`, `test_sim_forward.py`)."""

from __future__ import annotations

from deploy.sim.mission import SimSpec, simulate
from qlacs_kernel.comms import Radios, parse_comms
from qlacs_kernel.mine_gen import generate_mine

TUNNEL = generate_mine(kind="tunnel", rooms=30, exits=1, seed=3)  # 15.8 deep from the outside
SCALE = 1.0  # seconds per unit of cost: out of contact for many leases on this small tunnel


def run(mine, comms: str, robots: int = 4, seed: int = 1, faults=(), scale: float = SCALE):
    spec = SimSpec(mine=mine, robots=robots, comms=parse_comms(comms), time_scale=scale)
    return simulate(spec, list(faults), seed=seed, keep_log=True)


def beyond(mine, cost: float) -> set[str]:
    """Rooms out of range of the base station."""
    radios = Radios(mine, cost)
    return {room for room in mine.rooms if not radios.reaches_base(room, [])}
