"""The mission's persistent state: one SQLite database (WAL mode) in a state directory.

What a restarted mission needs to continue the same mission, and nothing else:

- the **executed poses** in ``map`` (append-only): the geometric record of what the robot's
  reference point travelled, from which every bar's inspected intervals are derived, so a new
  structure graph never loses progress (DESIGN.md, "Progress is geometric");
- the **inspected intervals** per bar (the latest derivation, for status reports);
- **id counters** (``"goal"``, ``"plan"``, ...): an id handed out once is never handed out
  again from this directory, across restarts and :meth:`MissionStore.reset`, so a stale
  ``aborted`` for a previous life's plan can never be taken for the new one's;
- the **phase**, its message and the goal in flight (what the previous life was doing when it
  stopped: was a plan being executed, to adopt or abort);
- opaque **blobs** by name: the steel map (``"steel_map"``), the bridge graph
  (``"bridge_graph"``), the frame's structure (``"frame"``), in whatever format their owners
  serialise them to.

Every change goes through :meth:`MissionStore.update`, one transaction, so a process killed at
any moment loses at most the update in flight and never leaves a half-written one. The
database runs in WAL mode with ``synchronous=NORMAL`` by default: a committed update survives
the process being killed (SIGKILL included); after a power loss the last commits may be
lost but the database is still consistent. ``durable=True`` (``synchronous=FULL``) makes each
commit survive a power loss too, for one fsync per update.

One writer at a time: a writer holds an exclusive ``flock`` on ``mission.lock`` in the
directory (released by the kernel when the process dies, however it dies); a second writer
gets :class:`StoreBusyError`. Readers (``readonly=True``) need no lock and see the last
committed state while the writer runs.

Layout of the directory: ``mission.sqlite3`` (+ its ``-wal``/``-shm`` files while open) and
``mission.lock``. Schema version :data:`SCHEMA_VERSION` (``PRAGMA user_version``).
"""

from __future__ import annotations

import contextlib
import fcntl
import json
import os
import sqlite3
import time
import uuid
from collections.abc import Iterator, Mapping
from dataclasses import dataclass
from pathlib import Path
from types import TracebackType
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from bridgenav.errors import InvalidInputError

__all__ = [
    "DB_NAME",
    "LOCK_NAME",
    "SCHEMA_VERSION",
    "GoalInFlight",
    "MissionRecord",
    "MissionStore",
    "StoreBusyError",
    "StoreError",
]

SCHEMA_VERSION = 1
DB_NAME = "mission.sqlite3"
LOCK_NAME = "mission.lock"

_SCHEMA = """
CREATE TABLE IF NOT EXISTS meta (key TEXT PRIMARY KEY, value TEXT NOT NULL);
CREATE TABLE IF NOT EXISTS counters (name TEXT PRIMARY KEY, next INTEGER NOT NULL);
CREATE TABLE IF NOT EXISTS poses (
    seq INTEGER PRIMARY KEY AUTOINCREMENT,
    stamp_ns INTEGER NOT NULL,
    goal_id INTEGER,
    x_m REAL NOT NULL, y_m REAL NOT NULL, yaw_rad REAL NOT NULL
);
CREATE TABLE IF NOT EXISTS intervals (bar_id INTEGER PRIMARY KEY, spans TEXT NOT NULL);
CREATE TABLE IF NOT EXISTS blobs (name TEXT PRIMARY KEY, data BLOB NOT NULL,
                                  updated_ns INTEGER NOT NULL);
"""


class StoreError(InvalidInputError):
    """The state directory or its database cannot be used (not a directory, not a mission
    database, a newer schema, corrupt)."""


class StoreBusyError(StoreError):
    """Another process holds the state directory for writing (a mission is running)."""


@dataclass(frozen=True, slots=True)
class GoalInFlight:
    """The goal the mission was working on (see :meth:`MissionStore.update`).

    Attributes
    ----------
    goal_id : int
    phase : the phase it was in (``"executing"``: the controller may still be driving it).
    frame_index : int
    """

    goal_id: int
    phase: str
    frame_index: int = 0


@dataclass(frozen=True, slots=True)
class MissionRecord:
    """A snapshot of the stored mission (:meth:`MissionStore.record`).

    Attributes
    ----------
    state_dir : the directory.
    mission_id : random hex id, new at creation and at every :meth:`MissionStore.reset`.
    created_ns, updated_ns : wall-clock (``time.time_ns``) of the mission's creation and of
        the last update.
    phase, message : the last phase stored (None before any) and its message.
    goal : the goal in flight, or None.
    next_ids : counter name -> the next id it will hand out.
    n_poses : executed poses stored.
    intervals : bar id -> (K, 2) float64 inspected ``[s0, s1]`` arc-length spans, metres.
    blobs : blob name -> size in bytes.
    """

    state_dir: Path
    mission_id: str
    created_ns: int
    updated_ns: int
    phase: str | None
    message: str
    goal: GoalInFlight | None
    next_ids: Mapping[str, int]
    n_poses: int
    intervals: Mapping[int, NDArray[np.float64]]
    blobs: Mapping[str, int]

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready form (``bridgenav mission status --json``)."""
        return {
            "state_dir": str(self.state_dir),
            "mission_id": self.mission_id,
            "created_ns": self.created_ns,
            "updated_ns": self.updated_ns,
            "phase": self.phase,
            "message": self.message,
            "goal": None if self.goal is None else {
                "goal_id": self.goal.goal_id, "phase": self.goal.phase,
                "frame_index": self.goal.frame_index},
            "next_ids": dict(self.next_ids),
            "n_poses": self.n_poses,
            "intervals": {str(b): v.tolist() for b, v in sorted(self.intervals.items())},
            "blobs": dict(self.blobs),
        }


_UNSET: Any = object()


class MissionStore:
    """The mission state database in ``state_dir`` (created if missing).

    Parameters
    ----------
    state_dir : str or Path
        The directory (created, with parents, for a writer).
    readonly : bool
        Open for reading only: no lock, no changes; the database must exist.
    durable : bool
        ``synchronous=FULL``: every update also survives a power loss (one fsync each).

    Raises
    ------
    StoreBusyError
        A writer, and another process holds the directory.
    StoreError
        ``state_dir`` is not a directory or cannot be created, the database is not a mission
        database or has a newer schema, or (``readonly``) it does not exist.

    Examples
    --------
    >>> import tempfile
    >>> with tempfile.TemporaryDirectory() as d, MissionStore(d) as store:
    ...     store.next_id("goal"), store.next_id("goal")
    ...     store.update(poses=[[0.0, 0.0, 0.0], [0.1, 0.0, 0.0]], phase="executing")
    ...     store.record().n_poses
    (0, 1)
    2
    """

    def __init__(self, state_dir: str | Path, *, readonly: bool = False,
                 durable: bool = False) -> None:
        self.state_dir = Path(state_dir)
        self.readonly = readonly
        self._lock_fd: int | None = None
        db = self.state_dir / DB_NAME
        if readonly:
            if not db.is_file():
                raise StoreError(f"no mission state in {self.state_dir} ({DB_NAME} missing)")
            uri = f"{db.resolve().as_uri()}?mode=ro"
        else:
            try:
                self.state_dir.mkdir(parents=True, exist_ok=True)
            except OSError as err:
                raise StoreError(f"state directory {self.state_dir}: {err}") from err
            if not self.state_dir.is_dir():
                raise StoreError(f"state directory {self.state_dir} is not a directory")
            self._lock()
            uri = db.resolve().as_uri()
        try:
            # isolation_level=None: transactions are explicit (BEGIN IMMEDIATE in update).
            self._db = sqlite3.connect(uri, uri=True, isolation_level=None, timeout=10.0,
                                       check_same_thread=False)
            self._db.execute("PRAGMA busy_timeout = 10000")
            if not readonly:
                self._db.execute("PRAGMA journal_mode = WAL")
                self._db.execute(f"PRAGMA synchronous = {'FULL' if durable else 'NORMAL'}")
            self._init_schema()
        except sqlite3.Error as err:
            self.close()
            raise StoreError(f"{db}: not a usable mission database: {err}") from err

    # -- opening and closing --------------------------------------------------------------
    def _lock(self) -> None:
        path = self.state_dir / LOCK_NAME
        fd = os.open(path, os.O_RDWR | os.O_CREAT, 0o644)
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError as err:
            holder = os.pread(fd, 64, 0).decode(errors="replace").strip() or "?"
            os.close(fd)
            raise StoreBusyError(f"mission state {self.state_dir} is in use by process "
                                 f"{holder} (stop that mission first)") from err
        os.ftruncate(fd, 0)
        os.pwrite(fd, f"{os.getpid()}\n".encode(), 0)
        self._lock_fd = fd

    def _init_schema(self) -> None:
        version = self._db.execute("PRAGMA user_version").fetchone()[0]
        if version > SCHEMA_VERSION:
            raise StoreError(f"{self.state_dir / DB_NAME}: schema version {version} is newer "
                             f"than this bridgenav's {SCHEMA_VERSION}")
        if self.readonly:
            if version != SCHEMA_VERSION:
                raise StoreError(f"{self.state_dir / DB_NAME}: not a mission database "
                                 f"(schema version {version})")
            return
        if version == SCHEMA_VERSION:
            return
        with self._transaction():
            # One statement at a time: executescript would commit the open transaction.
            for statement in filter(str.strip, _SCHEMA.split(";")):
                self._db.execute(statement)
            self._db.execute(f"PRAGMA user_version = {SCHEMA_VERSION}")
            self._new_mission()

    def _new_mission(self) -> None:
        now = time.time_ns()
        self._put_meta(mission_id=uuid.uuid4().hex, created_ns=str(now), updated_ns=str(now))

    def close(self) -> None:
        """Close the database and release the directory (idempotent)."""
        db = getattr(self, "_db", None)
        if db is not None:
            db.close()
            self._db = None  # type: ignore[assignment]
        if self._lock_fd is not None:
            os.close(self._lock_fd)  # releases the flock
            self._lock_fd = None

    def __enter__(self) -> MissionStore:
        return self

    def __exit__(self, exc_type: type[BaseException] | None, exc: BaseException | None,
                 tb: TracebackType | None) -> None:
        self.close()

    @contextlib.contextmanager
    def _transaction(self) -> Iterator[None]:
        if self.readonly:
            raise StoreError(f"mission state {self.state_dir} is open read-only")
        self._db.execute("BEGIN IMMEDIATE")
        try:
            yield
        except BaseException:
            self._db.execute("ROLLBACK")
            raise
        self._db.execute("COMMIT")

    def _put_meta(self, **values: str) -> None:
        self._db.executemany("INSERT INTO meta VALUES (?, ?) ON CONFLICT(key) DO UPDATE SET "
                             "value = excluded.value", list(values.items()))

    # -- writing --------------------------------------------------------------------------
    def next_id(self, counter: str) -> int:
        """Hand out the next id of ``counter`` (0 first), committed before it is returned.

        Raises
        ------
        StoreError
            Read-only.
        """
        with self._transaction():
            row = self._db.execute(
                "INSERT INTO counters VALUES (?, 1) ON CONFLICT(name) DO UPDATE SET "
                "next = next + 1 RETURNING next", (str(counter),)).fetchone()
        return int(row[0]) - 1

    def update(
        self,
        *,
        poses: ArrayLike | None = None,
        stamps_ns: ArrayLike | None = None,
        goal_id: int | None = None,
        intervals: Mapping[int, ArrayLike] | None = None,
        phase: str | None = None,
        message: str | None = None,
        goal: GoalInFlight | None = _UNSET,
        ids_used: Mapping[str, int] | None = None,
        blobs: Mapping[str, bytes] | None = None,
    ) -> None:
        """Apply one update, atomically (one transaction): all of it is stored, or none.

        Parameters
        ----------
        poses : (M, 3) array_like, optional
            Executed poses ``[x_m, y_m, yaw_rad]`` in ``map`` to append.
        stamps_ns : (M,) array_like of int, optional
            Their stamps (default: now, wall clock).
        goal_id : int, optional
            The goal the poses were executed under (None: none).
        intervals : mapping bar id -> (K, 2) array_like, optional
            Inspected ``[s0, s1]`` arc-length spans per bar (metres, ``s0 <= s1``); replaces
            every bar's stored spans.
        phase, message : str, optional
            The mission's phase (a :class:`~bridgenav.msgs.MissionState` value) and message.
        goal : GoalInFlight or None, optional
            The goal in flight (None: none any more); omitted: unchanged.
        ids_used : mapping counter -> id, optional
            Ids handed out by the caller itself: each counter's next id becomes at least
            ``id + 1`` (so ids the executive numbered are never handed out again).
        blobs : mapping name -> bytes, optional
            Opaque blobs to store (replacing those of the same name).

        Raises
        ------
        InvalidInputError
            Poses not (M, 3) finite, stamps of another length, spans not (K, 2) finite with
            ``s0 <= s1``, a blob not bytes. Nothing is stored then.
        StoreError
            Read-only.
        """
        rows = None
        if poses is not None:
            p = np.asarray(poses, dtype=np.float64)
            if p.ndim != 2 or p.shape[1] != 3 or not np.isfinite(p).all():
                raise InvalidInputError(f"poses must be a finite (M, 3) array, got {p.shape}")
            now = time.time_ns()
            st = (np.full(len(p), now, dtype=np.int64) if stamps_ns is None
                  else np.asarray(stamps_ns, dtype=np.int64).reshape(-1))
            if len(st) != len(p):
                raise InvalidInputError(f"{len(st)} stamps for {len(p)} poses")
            gid = None if goal_id is None else int(goal_id)
            rows = [(int(s), gid, float(x), float(y), float(t))
                    for s, (x, y, t) in zip(st, p, strict=True)]
        spans = None
        if intervals is not None:
            spans = []
            for bar, v in intervals.items():
                a = np.asarray(v, dtype=np.float64).reshape(-1, 2)
                if not np.isfinite(a).all() or (a[:, 0] > a[:, 1]).any():
                    raise InvalidInputError(f"bar {bar}: spans must be finite [s0, s1] with "
                                            f"s0 <= s1, got {a.tolist()}")
                spans.append((int(bar), json.dumps(a.tolist())))
        if blobs is not None:
            bad = [n for n, b in blobs.items() if not isinstance(b, bytes | bytearray)]
            if bad:
                raise InvalidInputError(f"blobs {bad} are not bytes")
        now = time.time_ns()
        with self._transaction():
            if rows:
                self._db.executemany("INSERT INTO poses (stamp_ns, goal_id, x_m, y_m, yaw_rad) "
                                     "VALUES (?, ?, ?, ?, ?)", rows)
            if spans is not None:
                self._db.execute("DELETE FROM intervals")
                self._db.executemany("INSERT INTO intervals VALUES (?, ?)", spans)
            meta = {"updated_ns": str(now)}
            if phase is not None:
                meta["phase"] = str(phase)
            if message is not None:
                meta["message"] = str(message)
            if goal is not _UNSET:
                meta["goal"] = json.dumps(None if goal is None else {
                    "goal_id": int(goal.goal_id), "phase": str(goal.phase),
                    "frame_index": int(goal.frame_index)})
            self._put_meta(**meta)
            for name, used in (ids_used or {}).items():
                self._db.execute(
                    "INSERT INTO counters VALUES (?, ?) ON CONFLICT(name) DO UPDATE SET "
                    "next = max(next, excluded.next)", (str(name), int(used) + 1))
            for name, data in (blobs or {}).items():
                self._db.execute("INSERT INTO blobs VALUES (?, ?, ?) ON CONFLICT(name) DO "
                                 "UPDATE SET data = excluded.data, updated_ns = "
                                 "excluded.updated_ns", (str(name), bytes(data), now))

    def reset(self) -> None:
        """Forget the mission (poses, intervals, phase, goal, blobs) and begin a new one.

        The id counters are kept, so ids never repeat in this directory even across
        resets (a controller may still hold a plan of the old mission).
        """
        with self._transaction():
            for table in ("poses", "intervals", "blobs", "meta"):
                self._db.execute(f"DELETE FROM {table}")
            self._new_mission()

    # -- reading --------------------------------------------------------------------------
    def _meta(self) -> dict[str, str]:
        return dict(self._db.execute("SELECT key, value FROM meta").fetchall())

    def poses(self, *, since: int = 0) -> NDArray[np.float64]:
        """(M, 3) executed poses in ``map``, in the order appended, from the ``since``-th on."""
        rows = self._db.execute("SELECT x_m, y_m, yaw_rad FROM poses ORDER BY seq LIMIT -1 "
                                "OFFSET ?", (int(since),)).fetchall()
        return np.array(rows, dtype=np.float64).reshape(-1, 3)

    def intervals(self) -> dict[int, NDArray[np.float64]]:
        """Bar id -> (K, 2) inspected arc-length spans, as last stored."""
        return {int(b): np.array(json.loads(s), dtype=np.float64).reshape(-1, 2)
                for b, s in self._db.execute("SELECT bar_id, spans FROM intervals")}

    def blob(self, name: str) -> bytes | None:
        """The blob ``name``, or None when none is stored."""
        row = self._db.execute("SELECT data FROM blobs WHERE name = ?", (name,)).fetchone()
        return None if row is None else bytes(row[0])

    def next_ids(self) -> dict[str, int]:
        """Counter name -> the next id it will hand out."""
        return {str(n): int(v) for n, v in self._db.execute("SELECT name, next FROM counters")}

    def goal(self) -> GoalInFlight | None:
        """The goal in flight when the mission last updated it, or None."""
        raw = self._meta().get("goal")
        d = None if raw is None else json.loads(raw)
        return None if d is None else GoalInFlight(int(d["goal_id"]), str(d["phase"]),
                                                   int(d["frame_index"]))

    def record(self) -> MissionRecord:
        """A consistent snapshot of everything stored (one read transaction)."""
        self._db.execute("BEGIN")
        try:
            meta = self._meta()
            n = int(self._db.execute("SELECT count(*) FROM poses").fetchone()[0])
            blobs = {str(k): int(v) for k, v in
                     self._db.execute("SELECT name, length(data) FROM blobs")}
            intervals, ids, goal = self.intervals(), self.next_ids(), self.goal()
        finally:
            self._db.execute("COMMIT")
        return MissionRecord(
            state_dir=self.state_dir, mission_id=meta.get("mission_id", ""),
            created_ns=int(meta.get("created_ns", 0)), updated_ns=int(meta.get("updated_ns", 0)),
            phase=meta.get("phase"), message=meta.get("message", ""), goal=goal,
            next_ids=ids, n_poses=n, intervals=intervals, blobs=blobs,
        )
