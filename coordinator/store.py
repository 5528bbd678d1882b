"""The mission store: one SQLite file in the run directory holding everything a restarted
coordinator needs to recover its mission (meta, plans, inspection results, robots, events).

Nothing is lost because of the order of things: the coordinator writes what a batch of bus
messages brought in one transaction (`batch()`), and only once that has committed does it ack
the results; a robot keeps each result until it is acked. So every result is always in the store,
on its robot, or both, and a coordinator SIGKILLed at any moment loses nothing it had received.

Nested data is kept as JSON text, so the store stays readable with the plain `sqlite3` shell.
One coordinator thread uses a store; reads see its own uncommitted writes.
"""

from __future__ import annotations

import json
import sqlite3
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any
from urllib.parse import quote

from qlacs_kernel.errors import ConfigError

STORE_FILE = "mission.db"  # a mission store's name in its run directory
SCHEMA_VERSION = 1  # PRAGMA user_version; bump it (and migrate) whenever the tables change
APPLICATION_ID = 0x514C4353  # PRAGMA application_id, "QLCS": tells our files from other SQLite

Plan = tuple[int, bytes, dict[str, Any]]

_SCHEMA = (
    # Exactly one row: whose store this is, and the mission's meta once saved.
    "CREATE TABLE mission (one INTEGER PRIMARY KEY CHECK (one = 1), id TEXT NOT NULL, meta TEXT)",
    "CREATE TABLE plans (epoch INTEGER PRIMARY KEY, payload BLOB NOT NULL, info TEXT NOT NULL)",
    # seq is the insertion order (rows are never deleted, so it only grows).
    "CREATE TABLE results (seq INTEGER PRIMARY KEY, room TEXT NOT NULL, robot TEXT NOT NULL,"
    " record TEXT NOT NULL, UNIQUE (room, robot))",
    "CREATE TABLE robots (seq INTEGER PRIMARY KEY, id TEXT NOT NULL UNIQUE, fields TEXT NOT NULL)",
    "CREATE TABLE events (seq INTEGER PRIMARY KEY, kind TEXT NOT NULL, at REAL NOT NULL,"
    " data TEXT NOT NULL)",
    f"PRAGMA application_id = {APPLICATION_ID}",
    f"PRAGMA user_version = {SCHEMA_VERSION}",
)

#: An empty store in memory, to copy (`MissionStore.in_memory`).
_EMPTY: sqlite3.Connection | None = None


class MissionStore:
    """The durable record of one mission. Writes outside `batch()` commit at once.

    Measured (SQLite 3.40, ext4 on a virtual disk): 10,000 `add_result` calls in one batch
    take 0.09-0.14 s; a one-result batch commits in about 0.25 ms (0.03 ms with NORMAL).
    """

    def __init__(self, db: sqlite3.Connection, path: Path, mission: str) -> None:
        """Use `MissionStore.open`, which checks the file first."""
        self._db = db
        self.path = path
        self.mission = mission

    @classmethod
    def open(cls, path: Path, mission: str, *, timeout: float = 5.0) -> MissionStore:
        """Create the store of `mission` at `path`, or reopen it (after a restart).

        A file that is not this mission's store raises ConfigError naming the file and the
        problem; such a file is left as it was. `timeout` is how long to wait for a lock that
        another process holds before calling the file locked.
        """
        try:
            path.parent.mkdir(parents=True, exist_ok=True)
        except OSError as err:
            raise ConfigError(f"mission store {path}: cannot create its directory: "
                              f"{err.strerror}") from None
        db = None
        try:
            db = sqlite3.connect(path, timeout=timeout, isolation_level=None)
            problem = _adopt(db, mission)
        except sqlite3.Error as err:
            problem = describe_error(err)
        if problem is not None:
            if db is not None:
                db.close()  # also rolls back: a file that is not ours is left untouched
            raise ConfigError(f"mission store {path}: {problem}")
        return cls(db, path, mission)

    @classmethod
    def open_read_only(cls, path: Path) -> MissionStore:
        """Open an existing store to read it (`qlacs history`, `qlacs replay`): nothing is
        created, migrated or locked, and a mission still running keeps writing to it.
        ConfigError naming the file and the reason if it is not a store this version reads."""
        uri = f"file:{quote(str(path.resolve()))}?mode=ro"
        db = None
        try:
            db = sqlite3.connect(uri, uri=True, timeout=1.0)
            app_id = db.execute("PRAGMA application_id").fetchone()[0]
            version = db.execute("PRAGMA user_version").fetchone()[0]
            if app_id != APPLICATION_ID:
                problem = "an SQLite database, but not a QLACS mission store"
            elif version != SCHEMA_VERSION:
                problem = (f"store schema version {version}, this QLACS reads version "
                           f"{SCHEMA_VERSION}")
            else:
                row = db.execute("SELECT id FROM mission").fetchone()
                problem = None if row is not None else "a mission store without its mission"
        except sqlite3.Error as err:
            problem = describe_error(err)
        if problem is not None:
            if db is not None:
                db.close()
            raise ConfigError(f"mission store {path}: {problem}")
        return cls(db, path, row[0])

    @classmethod
    def in_memory(cls, mission: str) -> MissionStore:
        """A store in this process's memory (the simulator's: it outlives a restart of the
        coordinator's core, as a file outlives a restart of its process)."""
        global _EMPTY
        if _EMPTY is None:  # the schema, built once per process and copied (a third the cost)
            _EMPTY = sqlite3.connect(":memory:", isolation_level=None, check_same_thread=False)
            for statement in _SCHEMA:
                _EMPTY.execute(statement)
        db = sqlite3.connect(":memory:", isolation_level=None)
        _EMPTY.backup(db)
        db.execute("INSERT INTO mission (one, id) VALUES (1, ?)", (mission,))
        return cls(db, Path(":memory:"), mission)

    def close(self) -> None:
        self._db.close()

    def __enter__(self) -> MissionStore:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    @contextmanager
    def batch(self) -> Iterator[None]:
        """Group the writes of the block into one transaction, committed when it ends and
        rolled back if it raises: one disk sync per batch of bus messages, after which the
        coordinator may ack them. Batches do not nest."""
        self._db.execute("BEGIN IMMEDIATE")
        try:
            yield
            self._db.execute("COMMIT")
        except BaseException:
            if self._db.in_transaction:  # a failed COMMIT can leave the transaction open
                self._db.execute("ROLLBACK")
            raise

    # -- meta ---------------------------------------------------------------------------------

    def save_meta(self, meta: dict[str, Any]) -> None:
        """Replace the mission's meta (mine, planner, seed, expected robots, started_at...)."""
        self._db.execute("UPDATE mission SET meta = ?", (_json(meta),))

    def meta(self) -> dict[str, Any] | None:
        (meta,) = self._db.execute("SELECT meta FROM mission").fetchone()
        return None if meta is None else json.loads(meta)

    # -- plans --------------------------------------------------------------------------------

    def save_plan(self, epoch: int, payload: bytes, info: dict[str, Any]) -> bool:
        """Store the encoded plan message of `epoch`; False (and the first kept) if that epoch
        is already stored: a plan once published is what the robots follow."""
        cur = self._db.execute("INSERT INTO plans (epoch, payload, info) VALUES (?, ?, ?)"
                               " ON CONFLICT (epoch) DO NOTHING", (epoch, payload, _json(info)))
        return cur.rowcount == 1

    def plans(self) -> list[Plan]:
        rows = self._db.execute("SELECT epoch, payload, info FROM plans ORDER BY epoch")
        return [(epoch, payload, json.loads(info)) for epoch, payload, info in rows]

    def latest_plan(self) -> Plan | None:
        row = self._db.execute("SELECT epoch, payload, info FROM plans"
                               " ORDER BY epoch DESC LIMIT 1").fetchone()
        return None if row is None else (row[0], row[1], json.loads(row[2]))

    # -- results ------------------------------------------------------------------------------

    def add_result(self, room: str, robot: str, record: dict[str, Any]) -> bool:
        """Store `robot`'s inspection of `room`; False if it is already stored (a re-send of
        a result not yet acked): the first record is kept, as results are never replaced."""
        cur = self._db.execute("INSERT INTO results (room, robot, record) VALUES (?, ?, ?)"
                               " ON CONFLICT (room, robot) DO NOTHING",
                               (room, robot, _json(record)))
        return cur.rowcount == 1

    def results(self) -> list[tuple[str, str, dict[str, Any]]]:
        """Every (room, robot, record), in the order they were stored."""
        rows = self._db.execute("SELECT room, robot, record FROM results ORDER BY seq")
        return [(room, robot, json.loads(record)) for room, robot, record in rows]

    # -- robots -------------------------------------------------------------------------------

    def save_robot(self, rid: str, fields: dict[str, Any]) -> None:
        """Merge `fields` into what is stored of robot `rid` (a key given replaces its value,
        the others are kept), so a change such as a death is saved without repeating the rest."""
        row = self._db.execute("SELECT fields FROM robots WHERE id = ?", (rid,)).fetchone()
        merged = (json.loads(row[0]) if row else {}) | fields
        self._db.execute("INSERT INTO robots (id, fields) VALUES (?, ?)"
                         " ON CONFLICT (id) DO UPDATE SET fields = excluded.fields",
                         (rid, _json(merged)))

    def robots(self) -> dict[str, dict[str, Any]]:
        """Every robot's fields, in the order the robots were first saved."""
        rows = self._db.execute("SELECT id, fields FROM robots ORDER BY seq")
        return {rid: json.loads(fields) for rid, fields in rows}

    # -- events -------------------------------------------------------------------------------

    def add_event(self, kind: str, at: float, data: dict[str, Any]) -> None:
        """Log what happened (a death, a detection, a re-plan, a fault, a rejection)."""
        self._db.execute("INSERT INTO events (kind, at, data) VALUES (?, ?, ?)",
                         (kind, at, _json(data)))

    def events(self) -> list[tuple[str, float, dict[str, Any]]]:
        """The event log in the order it was written (for a replay)."""
        rows = self._db.execute("SELECT kind, at, data FROM events ORDER BY seq")
        return [(kind, at, json.loads(data)) for kind, at, data in rows]


def _adopt(db: sqlite3.Connection, mission: str) -> str | None:
    """Create the schema in an empty file or check an existing store; the problem, if any."""
    # Take the write lock first: a read-only or locked file fails here, and two processes
    # cannot both find the file empty and create the schema.
    db.execute("BEGIN IMMEDIATE")
    app_id = db.execute("PRAGMA application_id").fetchone()[0]
    version = db.execute("PRAGMA user_version").fetchone()[0]
    empty = db.execute("SELECT 1 FROM sqlite_master").fetchone() is None
    if app_id == 0 and version == 0 and empty:
        for statement in _SCHEMA:
            db.execute(statement)
        db.execute("INSERT INTO mission (one, id) VALUES (1, ?)", (mission,))
    elif app_id != APPLICATION_ID:
        return "an SQLite database, but not a QLACS mission store"
    elif version != SCHEMA_VERSION:
        return f"store schema version {version}, this QLACS reads version {SCHEMA_VERSION}"
    else:
        (owner,) = db.execute("SELECT id FROM mission").fetchone()
        if owner != mission:
            return f"the store of mission {owner!r}, not of mission {mission!r}"
    db.execute("COMMIT")
    # Durability. In WAL mode a commit appends to the -wal file. With synchronous=NORMAL that
    # write is in the OS before COMMIT returns, so it survives a SIGKILL of the process, but an
    # OS crash or power cut may lose the last commits. FULL also fsyncs the WAL at every commit,
    # so it survives those too. We pick FULL: an ack lets a robot forget its result, so what was
    # acked must survive whatever takes the coordinator down (a mine-site computer losing power
    # included), and with batching it costs one fsync per batch of messages, not per result.
    mode = db.execute("PRAGMA journal_mode = WAL").fetchone()[0]
    if mode != "wal":
        return f"cannot use a WAL journal here (SQLite kept {mode!r})"
    db.execute("PRAGMA synchronous = FULL")
    return None


def describe_error(err: sqlite3.Error) -> str:
    """What an SQLite error at open means, in the user's terms."""
    name = getattr(err, "sqlite_errorname", None) or ""
    if name == "SQLITE_NOTADB":
        return "not an SQLite database"
    if name.startswith(("SQLITE_BUSY", "SQLITE_LOCKED")):
        return "locked by another process (is another coordinator of this mission running?)"
    if name.startswith("SQLITE_READONLY"):
        return "read-only: the coordinator must be able to write the file and its directory"
    if name.startswith("SQLITE_CORRUPT"):
        return "a corrupt SQLite database"
    if name.startswith("SQLITE_CANTOPEN"):
        return "cannot open or create it (a directory, or no permission?)"
    return f"cannot be used: {err}"


#: What `json.dumps(data, separators=(",", ":"))` would build for each row: built once.
_ENCODER = json.JSONEncoder(separators=(",", ":"))


def _json(data: Any) -> str:
    return _ENCODER.encode(data)
