"""Every default a mission's processes share, written once: the command line of each role,
`qlacs run`, `qlacs launch`, `qlacs sim` and the settings of each core read them from here."""

from __future__ import annotations

MINE = "2ee"
ROBOTS = 2
PLANNER = "minmax"
SEED = 1
#: Seconds an edge of cost 1 takes to travel (0: as fast as possible).
TIME_SCALE = 0.1
#: Seconds to wait for one sensor reply, and how many queries per sensor at most.
SENSOR_TIMEOUT_S = 1.0
SENSOR_ATTEMPTS = 3
#: Seconds the robots wait for a plan, and the coordinator for the robots.
JOIN_TIMEOUT_S = 60.0
#: Seconds a mission may last once planned.
MISSION_TIMEOUT_S = 3600.0
#: Seconds a robot waits at the exit for the store to confirm its results (it may restart).
ACK_TIMEOUT_S = 300.0
#: Seconds between a robot's periodic state broadcasts.
STATE_PERIOD_S = 1.0
#: Zenoh lease of every process, in ms: how soon a frozen process or a cut link is noticed.
LEASE_MS = 1000
#: The leases Zenoh is given at all, in ms.
LEASE_MIN_MS = 100
LEASE_MAX_MS = 600_000
#: Robot processes per CPU core that one lease of LEASE_MS covers; a mission's lease grows by
#: LEASE_MS per this many more robots per core on its busiest host (`deploy.spec.fleet_lease_ms`).
ROBOTS_PER_LEASE = 8
#: wall: robots travel in real time; sim: on the mission's simulated clock.
CLOCK = "wall"
#: After a restart, how long the coordinator gives robots to show they are alive.
RECOVER_GRACE_S = 3.0
#: Peak resident memory of one robot process, and of the rest of a mission on one machine
#: (the coordinator, the sensors and `qlacs run` itself), in MB: measured (docs/BENCHMARKS.md,
#: VmHWM: a robot about 41 MB on 2EE; the coordinator 60 MB). `qlacs run` refuses a fleet
#: whose estimate does not fit this machine's available memory, unless `--force`.
ROBOT_RSS_MB = 41
MISSION_RSS_MB = 200
#: Sequence numbers per sender a receiver remembers (`qlacs_kernel.auth`): one this far behind
#: the newest heard is refused as replayed. A network reorders by a few messages, a process
#: receiving on several keys by its queue's depth: far fewer than this.
REPLAY_WINDOW = 1024
