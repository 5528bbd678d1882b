"""How long to wait for a reply: the smoothed round trip of the replies so far, as TCP does
(RFC 6298: SRTT + 4 x RTTVAR), doubled after each silence until a reply comes (its 5.5),
never below the configured timeout nor above a ceiling.

A robot's sensor queries use it. On an idle machine replies take milliseconds and the
configured timeout (`defaults.SENSOR_TIMEOUT_S`) stands; when dozens of robot processes share
two cores, a reply waits behind the others' work, and a fixed 1 s counted live sensors silent
and rooms inconclusive (issue 16: 62 of 1,000 rooms, 64 robots). Time is passed in."""

from __future__ import annotations

from dataclasses import dataclass

ALPHA = 1 / 8  # RFC 6298's gains
BETA = 1 / 4


@dataclass
class ReplyTimeout:
    """The round trips seen so far; `timeout` is how long to wait for the next reply."""

    floor_s: float  # the configured timeout: never less
    ceiling_s: float  # never more (a silent sensor is not waited for forever)
    srtt: float | None = None
    rttvar: float = 0.0
    backoffs: int = 0  # silences since the last reply

    def __post_init__(self) -> None:
        if not 0 < self.floor_s <= self.ceiling_s:
            raise ValueError(f"need 0 < floor {self.floor_s} <= ceiling {self.ceiling_s}")

    def sample(self, rtt_s: float) -> None:
        """A reply came `rtt_s` after its query (each query is asked once, so the sample is
        never ambiguous: Karn's rule holds)."""
        rtt_s = max(0.0, rtt_s)
        self.backoffs = 0
        if self.srtt is None:
            self.srtt, self.rttvar = rtt_s, rtt_s / 2
            return
        self.rttvar = (1 - BETA) * self.rttvar + BETA * abs(self.srtt - rtt_s)
        self.srtt = (1 - ALPHA) * self.srtt + ALPHA * rtt_s

    def silent(self) -> None:
        """A query went unanswered: wait twice as long for the next (up to the ceiling)."""
        self.backoffs = min(self.backoffs + 1, 16)

    @property
    def timeout(self) -> float:
        base = self.floor_s if self.srtt is None else self.srtt + 4 * self.rttvar
        return min(self.ceiling_s, max(self.floor_s, base) * 2.0 ** self.backoffs)
