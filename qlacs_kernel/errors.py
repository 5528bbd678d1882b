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
