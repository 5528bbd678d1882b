"""A robot's durable store: the named records its core asks to keep (`robot_agent.durable`),
in one SQLite table, so that they survive a restart of the robot process. The shell applies
the core's ``Persist`` actions of a batch in one transaction (`batch`) before anything else
of that batch leaves; on start it reads every record back (`load`) and gives them to the core.
`MemoryStore` is the same in memory: the simulator's (kept in its world across a restart, as
the file would be) and a robot's without ``--store``."""

from __future__ import annotations

from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import TYPE_CHECKING

from qlacs_kernel.errors import ConfigError

if TYPE_CHECKING:  # sqlite3 is imported by `open`: a robot without --store never loads it
    import sqlite3  # (its module and library are about 1 MB of a robot process's memory)

_SCHEMA = "CREATE TABLE IF NOT EXISTS records (name TEXT PRIMARY KEY, value BLOB NOT NULL)"


class RobotStore:
    """Named byte records. Writes outside `batch()` commit at once."""

    def __init__(self, db: sqlite3.Connection) -> None:
        """Use `open` or `in_memory`."""
        self._db = db
        self._db.execute(_SCHEMA)

    @classmethod
    def open(cls, path: str | Path) -> RobotStore:
        """The store in file `path` (made if missing); a one-line ConfigError if unusable."""
        import sqlite3

        db = None
        try:
            db = sqlite3.connect(path, isolation_level=None)
            return cls(db)
        except sqlite3.Error as err:
            if db is not None:
                db.close()
            raise ConfigError(f"robot store {path}: {err}") from None

    @contextmanager
    def batch(self) -> Iterator[None]:
        """One transaction for the writes of the block (rolled back if it raises)."""
        self._db.execute("BEGIN IMMEDIATE")
        try:
            yield
            self._db.execute("COMMIT")
        except BaseException:
            if self._db.in_transaction:
                self._db.execute("ROLLBACK")
            raise

    def put(self, name: str, value: bytes) -> None:
        self._db.execute("INSERT OR REPLACE INTO records VALUES (?, ?)", (name, value))

    def drop(self, name: str) -> None:
        self._db.execute("DELETE FROM records WHERE name = ?", (name,))

    def load(self) -> dict[str, bytes]:
        """Every record, by name."""
        return {name: bytes(value) for name, value in
                self._db.execute("SELECT name, value FROM records ORDER BY name")}

    def close(self) -> None:
        self._db.close()


class MemoryStore:
    """The records in a dict, with `RobotStore`'s methods (nothing to commit: a batch is the
    writes it holds, and the process that holds them is the one that would lose them)."""

    def __init__(self) -> None:
        self._records: dict[str, bytes] = {}

    @contextmanager
    def batch(self) -> Iterator[None]:
        yield

    def put(self, name: str, value: bytes) -> None:
        self._records[name] = bytes(value)

    def drop(self, name: str) -> None:
        self._records.pop(name, None)

    def load(self) -> dict[str, bytes]:
        return dict(sorted(self._records.items()))

    def close(self) -> None:
        pass
