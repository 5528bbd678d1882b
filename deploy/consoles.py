"""The rich consoles the `qlacs` commands print with: on a terminal, its width; anywhere
else (a pipe, a file, a CI log) nothing is hard-wrapped, one line per line, so that output is
grep-able (rich otherwise wraps at 80 columns off a terminal)."""

from __future__ import annotations

from rich.console import Console

#: Off a terminal: wide enough that no table of ours folds (a table takes only what it needs).
WIDE = 400


def console(stderr: bool = False, width: int | None = None) -> Console:
    """A console on stdout (or stderr); `width` caps it on a terminal."""
    probe = Console(stderr=stderr)
    if not probe.is_terminal:
        return Console(stderr=stderr, highlight=False, soft_wrap=True, width=WIDE)
    return Console(stderr=stderr, highlight=False,
                   width=min(probe.width, width) if width else None)
