"""The options every `qlacs bench` suite shares, and the parsing of comma-separated ones."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, Optional

import typer

from qlacs_kernel.errors import ConfigError

OutOpt = Annotated[Optional[Path], typer.Option(
    help="Where to write the JSON (default: bench-results/SUITE-TIMESTAMP.json).")]
SeedOpt = Annotated[int, typer.Option(help="Seed of our planner (and of generated mines).")]


def names(text: str) -> list[str]:
    """A comma-separated option as a list, blanks dropped."""
    return [part.strip() for part in text.split(",") if part.strip()]


def counts(text: str, option: str) -> list[int]:
    """A comma-separated list of positive integers, or a one-line error naming the option."""
    try:
        values = [int(part) for part in names(text)]
    except ValueError:
        raise ConfigError(f"{option} {text!r}: expected comma-separated integers") from None
    if not values or min(values) < 1:
        raise ConfigError(f"{option} {text!r}: expected integers >= 1")
    return values


def pick(wanted: str, valid: list[str], option: str) -> list[str]:
    """Resolve `all`, `none` or a list of names against the valid ones (in the given order)."""
    if wanted.strip().casefold() == "all":
        return list(valid)
    if wanted.strip().casefold() == "none":
        return []
    chosen = [name.removesuffix(".dot") for name in names(wanted)]
    unknown = [name for name in chosen if name not in valid]
    if unknown:
        raise ConfigError(f"{option}: unknown {', '.join(unknown)} (valid: all, none, "
                          f"{', '.join(valid)})")
    return chosen
