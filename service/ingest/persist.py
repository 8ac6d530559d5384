"""Durable ingest: every accepted batch in one SQLite transaction, replayed into the store at start.

One row per accepted batch, in acceptance order (``seq``). The batch's fields are packed columns
(little-endian arrays of its n samples: ``t``, ``speed``, ``accel``, ``leader_speed``, ``gap`` as
float64 with NaN for null, ``lane`` as int32; ``agent_id`` and ``leader_id`` as JSON arrays), so a
batch of 5000 is one INSERT instead of 5000 (measured in ``benchmarks/bench_ingest.py``), and
``t_min``/``t_max`` let replay and pruning skip whole batches. The optional positions ``x``, ``y``,
``pos`` are packed float64 columns too, NULL for a batch without any (a database without those
columns gains them at open). SQLite runs in WAL mode with
``synchronous=FULL``: a commit (and so a 202) survives a crash of the process *and* of the machine
(``docs/service.md``, "Persistence", has the measurements behind the choice).

Replaying the batches newer than the window, oldest first, through the store's own path
(``TrajectoryStore.restore``: time-order checks and discretisation) rebuilds exactly the window
the process had. Batches whose newest sample is older than the retention are deleted by a
background thread (``Pruner``), never on the request path; the same thread checkpoints the WAL.

Table ``producers`` holds every named producer's current run (``service.ingest.producers``):
its number and time offset, written in the transaction of the batch that opens the run, so a
producer that posts on after a restart continues its run. The batches hold the samples as the
store keeps them (agent keys ``NAME:RUN:ID``, times placed), so replay needs nothing else; a
database from before this table gains it at open, empty.

Table ``clock_refusals`` keeps the clock rule's evidence (``service.ingest.clock``): the agents and
times of the batches refused for the clock since the last accepted batch, at most
``EVIDENCE_BATCHES``. An accepted batch empties it in the transaction that inserts the batch, so
the table always equals the rule's evidence in memory and a restart decides alike.
"""

from __future__ import annotations

import json
import logging
import math
import sqlite3
import threading
from collections.abc import Iterator, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Literal

import numpy as np

from observations.record import Observation
from service.ingest.clock import EVIDENCE_BATCHES, Evidence
from service.ingest.producers import ProducerRun

if TYPE_CHECKING:
    from service.ingest.store import TrajectoryStore

log = logging.getLogger("tas.service.persist")

DB_FILE = "tas-observations.sqlite3"
RETENTION_WINDOWS = 2.0  # batches are kept until their newest sample is 2 window lengths old
_SCHEMA = """
CREATE TABLE IF NOT EXISTS batches (
    seq INTEGER PRIMARY KEY,
    t_min REAL NOT NULL, t_max REAL NOT NULL, n INTEGER NOT NULL,
    t BLOB NOT NULL, speed BLOB NOT NULL, accel BLOB NOT NULL, lane BLOB NOT NULL,
    leader_speed BLOB NOT NULL, gap BLOB NOT NULL, agent_id TEXT NOT NULL, leader_id TEXT NOT NULL,
    x BLOB, y BLOB, pos BLOB
);
CREATE INDEX IF NOT EXISTS batches_t_max ON batches (t_max);
CREATE TABLE IF NOT EXISTS clock_refusals (seq INTEGER PRIMARY KEY, t BLOB NOT NULL,
    agent_id TEXT NOT NULL);
CREATE TABLE IF NOT EXISTS producers (source TEXT PRIMARY KEY, run INTEGER NOT NULL,
    offset_s REAL NOT NULL);
"""
_UPSERT_PRODUCER = (
    "INSERT INTO producers (source, run, offset_s) VALUES (?, ?, ?) "
    "ON CONFLICT (source) DO UPDATE SET run = excluded.run, offset_s = excluded.offset_s"
)
_COLUMNS = (
    "t_min, t_max, n, t, speed, accel, lane, leader_speed, gap, agent_id, leader_id, x, y, pos"
)
_POSITION_COLUMNS = ("x", "y", "pos")  # optional: NULL-able BLOBs
_INSERT = f"INSERT INTO batches ({_COLUMNS}) VALUES ({', '.join('?' * 14)})"
_F8, _I4 = np.dtype("<f8"), np.dtype("<i4")
Synchronous = Literal["NORMAL", "FULL"]
# t_min, t_max, n, then the packed columns: t, speed, accel, lane, leader_speed, gap, ids,
# and x, y, pos (None when no sample of the batch has a position)
_Opt = bytes | None
Row = tuple[float, float, int, bytes, bytes, bytes, bytes, bytes, bytes, str, str, _Opt, _Opt, _Opt]


class PersistError(RuntimeError):
    """The database could not be opened or a batch could not be committed."""


def _connect(path: Path, synchronous: Synchronous = "FULL") -> sqlite3.Connection:
    # autocommit mode (isolation_level=None): transactions are explicit BEGIN ... COMMIT
    conn = sqlite3.connect(path, isolation_level=None, check_same_thread=False, timeout=30.0)
    conn.execute("PRAGMA journal_mode=WAL")
    conn.execute(f"PRAGMA synchronous={synchronous}")
    conn.execute("PRAGMA wal_autocheckpoint=0")  # the Pruner checkpoints, off the request path
    conn.execute("PRAGMA journal_size_limit=67108864")  # truncate the WAL to 64 MiB after that
    return conn


def encode(batch: Sequence[Observation]) -> Row:
    """One batch as the row of ``batches`` (without ``seq``)."""
    nan = math.nan  # list comprehensions with the None test inline: the cheapest extraction
    t = np.array([o.t for o in batch], _F8)
    x = y = pos = None
    if any(o.x is not None or o.y is not None or o.pos is not None for o in batch):
        x = np.array([nan if o.x is None else o.x for o in batch], _F8).tobytes()
        y = np.array([nan if o.y is None else o.y for o in batch], _F8).tobytes()
        pos = np.array([nan if o.pos is None else o.pos for o in batch], _F8).tobytes()
    return (
        float(t.min()),
        float(t.max()),
        len(batch),
        t.tobytes(),
        np.array([o.speed for o in batch], _F8).tobytes(),
        np.array([nan if o.accel is None else o.accel for o in batch], _F8).tobytes(),
        np.array([o.lane for o in batch], _I4).tobytes(),
        np.array([nan if o.leader_speed is None else o.leader_speed for o in batch], _F8).tobytes(),
        np.array([nan if o.gap is None else o.gap for o in batch], _F8).tobytes(),
        json.dumps([o.agent_id for o in batch]),
        json.dumps([o.leader_id for o in batch]),
        x,
        y,
        pos,
    )


def decode(row: Row, t_min: float = -math.inf) -> list[Observation]:
    """The observations of one ``batches`` row (``_COLUMNS`` order) with ``t >= t_min``."""
    n = row[2]
    t, speed, accel, lead, gap = (np.frombuffer(b, _F8, n).tolist() for b in row[3:6] + row[7:9])
    lane = np.frombuffer(row[6], _I4, n).tolist()
    agents, leaders = json.loads(row[9]), json.loads(row[10])
    none: list[float] = [math.nan] * n
    x, y, pos = (none if b is None else np.frombuffer(b, _F8, n).tolist() for b in row[11:14])
    return [
        Observation(
            agents[k],
            t[k],
            speed[k],
            lane[k],
            None if math.isnan(accel[k]) else accel[k],
            leaders[k],
            None if math.isnan(lead[k]) else lead[k],
            None if math.isnan(gap[k]) else gap[k],
            None if math.isnan(x[k]) else x[k],
            None if math.isnan(y[k]) else y[k],
            None if math.isnan(pos[k]) else pos[k],
        )
        for k in range(n)
        if t[k] >= t_min
    ]


def _add_position_columns(conn: sqlite3.Connection) -> None:
    """Give a database without the position columns those columns (NULL in its rows)."""
    have = {str(r[1]) for r in conn.execute("PRAGMA table_info(batches)")}
    for col in _POSITION_COLUMNS:
        if col not in have:
            conn.execute(f"ALTER TABLE batches ADD COLUMN {col} BLOB")


class ObservationLog:
    """The batches accepted by the store, in one SQLite file (``TAS_DATA_DIR``/``DB_FILE``)."""

    def __init__(self, path: str | Path, *, synchronous: Synchronous = "FULL") -> None:
        self.path = Path(path)
        try:
            self.path.parent.mkdir(parents=True, exist_ok=True)
            self._conn = _connect(self.path, synchronous)
            self._conn.executescript(_SCHEMA)
            _add_position_columns(self._conn)
            self._conn.execute("BEGIN IMMEDIATE")  # fails now, not at the first batch, if read-only
            self._conn.execute("COMMIT")
            (t_max,) = self._conn.execute("SELECT max(t_max) FROM batches").fetchone()
            (refusals,) = self._conn.execute("SELECT count(*) FROM clock_refusals").fetchone()
        except (OSError, sqlite3.Error) as e:
            if hasattr(self, "_conn"):
                self._conn.close()
            raise PersistError(f"cannot write the observation database {self.path}: {e}") from e
        self._lock = threading.Lock()
        self.t_max: float | None = t_max  # newest sample time in the database [s]
        self._refusals = int(refusals)  # rows in clock_refusals

    def append(self, batch: Sequence[Observation], opened: ProducerRun | None = None) -> None:
        """Commit one batch as one transaction, with the producer's run it ``opened``;
        ``PersistError`` when it could not be written."""
        row = encode(batch)
        with self._lock:
            try:
                self._conn.execute("BEGIN IMMEDIATE")
                try:
                    self._conn.execute(_INSERT, row)
                    if opened is not None:
                        self._conn.execute(
                            _UPSERT_PRODUCER, (opened.source, opened.run, opened.offset_s)
                        )
                    if self._refusals:  # the clock rule's evidence starts over
                        self._conn.execute("DELETE FROM clock_refusals")
                    self._conn.execute("COMMIT")
                except BaseException:
                    self._conn.execute("ROLLBACK")
                    raise
            except sqlite3.Error as e:
                raise PersistError(f"could not commit the batch to {self.path}: {e}") from e
            self.t_max = row[1] if self.t_max is None else max(self.t_max, row[1])
            self._refusals = 0

    def append_refusal(self, evidence: Evidence) -> None:
        """Commit a batch refused for the clock as evidence, keeping the newest
        ``EVIDENCE_BATCHES``; ``PersistError`` when it could not be written."""
        row = (evidence.t.astype(_F8).tobytes(), json.dumps(list(evidence.agent_ids)))
        with self._lock:
            try:
                self._conn.execute("BEGIN IMMEDIATE")
                try:
                    cur = self._conn.execute(
                        "INSERT INTO clock_refusals (t, agent_id) VALUES (?, ?)", row
                    )
                    self._conn.execute(
                        "DELETE FROM clock_refusals WHERE seq <= ?",
                        (int(cur.lastrowid or 0) - EVIDENCE_BATCHES,),
                    )
                    self._conn.execute("COMMIT")
                except BaseException:
                    self._conn.execute("ROLLBACK")
                    raise
            except sqlite3.Error as e:
                raise PersistError(f"could not commit the refusal to {self.path}: {e}") from e
            self._refusals += 1

    def refusals(self) -> list[Evidence]:
        """The stored evidence of the clock rule, oldest first."""
        with self._lock:
            rows = self._conn.execute(
                "SELECT t, agent_id FROM clock_refusals ORDER BY seq"
            ).fetchall()
        return [Evidence(tuple(json.loads(a)), np.frombuffer(t, _F8).copy()) for t, a in rows]

    def producers(self) -> list[ProducerRun]:
        """Every named producer's current run."""
        with self._lock:
            rows = self._conn.execute("SELECT source, run, offset_s FROM producers").fetchall()
        return [ProducerRun(str(s), int(r), float(dt)) for s, r, dt in rows]

    def batches(self, window_s: float) -> Iterator[list[Observation]]:
        """The stored batches in acceptance order, restricted to the last ``window_s`` seconds
        before the newest stored sample (whole batches older than that are skipped)."""
        if self.t_max is None:
            return
        cutoff = self.t_max - window_s
        with self._lock:
            rows = self._conn.execute(
                f"SELECT {_COLUMNS} FROM batches WHERE t_max >= ? ORDER BY seq", (cutoff,)
            )
            for row in rows:  # one row at a time: memory stays what the store needs
                yield decode(row, cutoff)

    def count(self) -> tuple[int, int]:
        """(batches, observations) in the database."""
        with self._lock:
            b, n = self._conn.execute(
                "SELECT count(*), coalesce(sum(n), 0) FROM batches"
            ).fetchone()
        return int(b), int(n)

    def close(self) -> None:
        with self._lock:
            self._conn.close()


class Pruner:
    """Deletes batches older than the retention and checkpoints the WAL, in its own thread and
    on its own connection (a DELETE never runs on the request path)."""

    def __init__(self, db: ObservationLog, retention_s: float, period_s: float = 2.0) -> None:
        self.db = db
        self.retention_s = float(retention_s)
        self.period_s = float(period_s)
        self._conn: sqlite3.Connection | None = None
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None

    def run_once(self) -> int:
        """Delete every batch whose newest sample is older than ``t_max - retention_s``; then
        checkpoint the WAL. Returns the number of observations deleted."""
        if self._conn is None:
            self._conn = _connect(self.db.path)
        conn = self._conn
        deleted = 0
        if self.db.t_max is not None:
            cutoff = self.db.t_max - self.retention_s
            conn.execute("BEGIN IMMEDIATE")
            try:
                (deleted,) = conn.execute(
                    "SELECT coalesce(sum(n), 0) FROM batches WHERE t_max < ?", (cutoff,)
                ).fetchone()
                conn.execute("DELETE FROM batches WHERE t_max < ?", (cutoff,))
                conn.execute("COMMIT")
            except BaseException:
                conn.execute("ROLLBACK")
                raise
        conn.execute("PRAGMA wal_checkpoint(PASSIVE)")  # never waits for the writer
        return int(deleted)

    def start(self) -> None:
        self._thread = threading.Thread(target=self._loop, name="tas-db-pruner", daemon=True)
        self._thread.start()

    def _loop(self) -> None:
        while not self._stop.wait(self.period_s):
            try:
                n = self.run_once()
            except sqlite3.Error as e:  # a busy or failing database must not end the thread
                log.warning("pruning the observation database failed: %s", e)
                continue
            if n:
                log.debug("pruned %d observations older than the retention", n)

    def stop(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(30.0)
            self._thread = None
        if self._conn is not None:
            self._conn.close()
            self._conn = None


def open_log(data_dir: Path) -> ObservationLog:
    """The observation database in ``data_dir`` (``TAS_DATA_DIR``): ``data_dir``/``DB_FILE``;
    ``PersistError`` naming the setting."""
    try:
        return ObservationLog(data_dir / DB_FILE)
    except PersistError as e:
        raise PersistError(f"TAS_DATA_DIR={data_dir}: {e}") from e


def restore(store: TrajectoryStore, db: ObservationLog) -> int:
    """Rebuild the store's window from the database (at start, before anything else writes)."""
    n, skipped = store.restore(db.batches(store.window_s), db.refusals(), db.producers())
    batches, total = db.count()
    log.info(
        "rebuilt the window from %s: %d observations replayed (%d batches, %d observations "
        "stored%s)",
        db.path,
        n,
        batches,
        total,
        f", {skipped} batches skipped" if skipped else "",
    )
    return n
