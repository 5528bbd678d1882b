"""The small error hierarchy every component uses.

A `QlacsError` is a user-facing problem: the CLI prints its message on one line and exits with
its `exit_code`, never a traceback.
"""

from __future__ import annotations


class QlacsError(Exception):
    """Base of every error that is the user's to fix (bad input, bad option, bad file)."""

    exit_code: int = 2


class MineError(QlacsError):
    """A mine file (or built-in mine name) that cannot be used.

    The message always names the source and the problem, e.g.
    ``mine file maps/x.json: edge F-G: cost must be a positive number, got 'abc'``.
    """

    def __init__(self, source: str, problem: str) -> None:
        self.source = source
        self.problem = problem
        super().__init__(f"mine {source}: {problem}")


class ProtocolError(QlacsError):
    """A message on the bus that cannot be accepted (bad encoding, version, type, shape, sender)."""

    def __init__(self, kind: str, detail: str) -> None:
        self.kind = kind
        self.detail = detail
        super().__init__(f"{kind}: {detail}")


class ConfigError(QlacsError):
    """A bad option or setting (an endpoint Zenoh refuses, an invalid id, an unknown room)."""


class Tally:
    """Rejected messages counted per kind (pure: the core that owns it logs what `add` says).

    `extra` gives counts kept elsewhere in the process (what access control refused, read from
    Zenoh's log by `security.AccessWatch`); the simulator has none."""

    def __init__(self, who: str, extra=None) -> None:
        self.who = who
        self._counts: dict[str, int] = {}
        self._extra = extra
        #: robot -> kind -> count, for what came on a robot's own keys (only that robot may
        #: publish there: the summary names who sent it); not for a signature that failed,
        #: whose claimed sender is in its kind, and may be a lie.
        self.senders: dict[str, dict[str, int]] = {}

    @property
    def counts(self) -> dict[str, int]:
        return {**self._counts, **(self._extra() if self._extra else {})}

    def add(self, err: ProtocolError, key: str) -> str | None:
        """Count one rejection; the log line to write for the first of its kind, else None."""
        n = self._counts.get(err.kind, 0) + 1
        self._counts[err.kind] = n
        parts = key.split("/")  # qlacs/<mission>/robot/<id>/...
        if len(parts) == 5 and parts[2] == "robot" and parts[3] != "*" and not hasattr(
                err, "sender"):
            robot = self.senders.setdefault(parts[3], {})
            robot[err.kind] = robot.get(err.kind, 0) + 1
        if n > 1:
            return None
        return (f"{self.who} rejected a message on {key}: {err} (further {err.kind} "
                "rejections are counted, not logged)")
