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
ROBOTS_PER_LEASE = 4
#: wall: robots travel in real time; sim: on the mission's simulated clock.
CLOCK = "wall"
#: Seconds a message that reports a death the receiver has not seen yet is held (its own
#: liveliness view may notice a death later than the sender's) before it is refused as false.
CLAIM_HOLD_S = 5.0
#: Once every robot of the plan is gone, how long the coordinator still waits for the results
#: a shutdown listed (its robot, or one that heard them, may be cut off and come back).
UNREPORTED_WAIT_S = 30.0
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
#: Incarnations per sender a receiver remembers: restarts within one mission are few, and a
#: stolen key sending under a new one must not make the real process's messages refused.
INCARNATIONS_KEPT = 4
#: What one sender may make a process take in (`qlacs_kernel.caps`): messages per second and
#: the burst above it, bytes per second and the burst above it. A 2EE robot sends a few
#: messages a second; 200 rooms at time scale 0.05, 72 in one second. Every message of a
#: robot grows with the mine (a 10,000-room robot's final account is up to 870 KB).
CAP_MESSAGES_PER_S = 500.0
CAP_MESSAGES_BURST = 1000.0
CAP_BYTES_PER_S = 2.0 * (1 << 20)
CAP_BYTES_BURST = 4.0 * (1 << 20)
#: Messages of a plan epoch a receiver does not hold yet, kept (robots and coordinator alike)
#: until that plan comes.
DEFERRED_MAX = 256
#: The radio model of a mission (`qlacs_kernel.comms`): full (every process hears every
#: other) or visibility (SubT's: two radios hear each other when the cheapest path between
#: their rooms costs at most COMMS_COST_MAX; the SubT competition's `comms_cost_max` was 10),
#: and the relays each robot carries to drop on the way.
COMMS = "full"
COMMS_COST_MAX = 10.0
COMMS_RELAYS = 0
#: ``--comms visibility:...,fading=on``: the metres one unit of a mine's coordinates stands for
#: in SubT's fading (`qlacs_kernel.fading`): a SubT tile's pitch, 20 m (osrf/subt
#: ``subt_gazebo/worlds/tile_tsv.py``, ``--scale_x``/``--scale_y`` default 20), as a generated
#: mine's neighbouring rooms are about one unit apart.
FADING_METRES = 20.0
#: What the cores make of visibility: carry (keep working out of contact, issue 15) or recall
#: (the policy before it, as under full: a robot cut off is dead, recalled; the comparator).
COMMS_POLICY = "carry"
#: A result is "late" when it reaches base more than this after its robot inspected the room
#: (under visibility, where results say when): longer than a re-send period, so it was held
#: out of contact, not merely in transit.
LATE_RESULT_S = 1.0
#: Under visibility (`qlacs_kernel.overdue`): a robot out of contact is suspected only once it
#: is overdue, OVERDUE_FACTOR times its plan's travel time after the plan, plus the time its
#: rooms' readings may take if every attempt times out (READ_ALLOWANCE_S per room), plus
#: OVERDUE_MARGIN_S.
OVERDUE_FACTOR = 2.0
OVERDUE_MARGIN_S = 60.0
#: A robot's word on its next contact (`qlacs_kernel.overdue.next_contact`) counts for a token
#: that vanished at most this long after the state that said it (a state period, a lease,
#: latency); the robot speaks for twice this much travel ahead.
PROMISE_WINDOW_S = 5.0
READ_ALLOWANCE_S = SENSOR_TIMEOUT_S * SENSOR_ATTEMPTS
#: Under visibility: a robot counts one due back at base overdue only once it has heard base
#: (the coordinator's token) this long: the tokens of the robots there reach it one by one
#: (Zenoh: up to 0.65 s after a heal).
CONTACT_GRACE_S = 2.0


def load_scale(lease_ms: int) -> float:
    """How much slower a fleet on a loaded host goes about what it does by the clock: its lease
    over LEASE_MS (which grows with the robots per core). Robots repeat themselves that many
    times less often, and a robot alive but without progress is counted stuck only after
    OVERDUE_MARGIN_S that many times over (issue 16: 128 robots on two cores moved a room
    every ~100 s, and the others counted them stuck after 60 s)."""
    return max(1.0, lease_ms / LEASE_MS)
