"""One robot of the fleet: follows its route, decides inspect / ignore / shutdown (QLACS eqs 9-11),
reads the sensors, broadcasts what it learns."""
