"""The mission store: one SQLite file per mission (WAL), queries and export.

Layout (see docs/store-and-report.md)
-------------------------------------
``messages``
    Every message once: ``id`` (insertion order), ``uid`` (16-byte BLAKE2b
    of key + MessagePack payload, UNIQUE: a re-delivered message is ignored),
    ``key``, ``type`` (class name), ``boat``, ``t`` (mission time, s) and
    ``payload`` (the MessagePack bytes, decodable with :mod:`oboat.codec`).
``<snake_type>`` (``gps_fix``, ``water_sample``, ...)
    One typed table per message type for SQL and export: ``id`` (= the
    ``messages.id``), ``key``, ``boat``, ``t``, then one column per field.
    Scalars keep their SQLite affinity (INTEGER, REAL, TEXT, BLOB); lists,
    dicts and nested Structs are JSON text.
``mission``
    One row: ``name``, ``seed``, ``started_t`` (mission time, s), ``boat``.

Durability: ``PRAGMA journal_mode=WAL`` and ``synchronous=NORMAL``; a
:class:`StoreWriter` commits in small batches (every ``flush_s`` of wall time
or ``max_rows`` rows), so a crash loses at most the last batch and the file
always opens cleanly. :func:`write_new` writes a whole new store at once
without a journal, under a temporary name renamed when complete: a crash
leaves no store rather than half of one.

Pure: stdlib ``sqlite3`` + msgspec (pyarrow only for Parquet export). No
Zenoh, no operator API.
"""

from __future__ import annotations

import base64
import csv
import hashlib
import operator
import os
import queue
import re
import sqlite3
import tempfile
import threading
import time
from itertools import compress
from pathlib import Path
from typing import Any, Callable, Iterator, Optional, Union

import msgspec

from oboat import codec
from oboat.messages import ALL_TYPES, BY_NAME, Message

#: Bumped when the layout changes incompatibly.
SCHEMA_VERSION = 1

_JSON = msgspec.json.Encoder()


def table_name(type_name: str) -> str:
    """Typed table of a message type: ``GpsFix`` -> ``gps_fix``."""
    return re.sub(r"(?<!^)(?=[A-Z])", "_", type_name).lower()


def _affinity(t: Any) -> Optional[str]:
    """SQLite column type of a msgspec field type, or None when stored as JSON."""
    mi = msgspec.inspect
    if isinstance(t, mi.UnionType):
        inner = [a for a in t.types if not isinstance(a, mi.NoneType)]
        return _affinity(inner[0]) if len(inner) == 1 else None
    if isinstance(t, (mi.IntType, mi.BoolType)):
        return "INTEGER"
    if isinstance(t, mi.FloatType):
        return "REAL"
    if isinstance(t, (mi.StrType, mi.LiteralType)):
        return "TEXT"
    if isinstance(t, mi.BytesType):
        return "BLOB"
    return None


class Column(msgspec.Struct, frozen=True):
    """A typed-table column: field name, SQLite type, stored as JSON text or not."""

    name: str
    sql_type: str
    json: bool


_COLUMNS_CACHE: dict[type, list[Column]] = {}


def columns_of(cls: type) -> list[Column]:
    """Field columns of a message type's typed table (without id/key/boat/t)."""
    cols = _COLUMNS_CACHE.get(cls)
    if cols is None:
        cols = []
        for f in msgspec.inspect.type_info(cls).fields:
            if f.name in ("boat", "t"):
                continue
            aff = _affinity(f.type)
            cols.append(Column(f.name, aff or "TEXT", aff is None))
        _COLUMNS_CACHE[cls] = cols
    return cols


def _q(name: str) -> str:
    """Quote an SQL identifier (fields such as ``values`` or ``true`` are keywords)."""
    return '"' + name.replace('"', '""') + '"'


def message_uid(key: str, payload: bytes) -> bytes:
    """Identity of a message for de-duplication: hash of its key and its bytes.

    The payload holds boat, t, type and every field, so this is the
    (key, boat, t, type, content) identity in 16 bytes.
    """
    h = _uid_hasher(key)
    h.update(payload)
    return h.digest()


def message_uids(keys, payloads) -> list[bytes]:
    """:func:`message_uid` of each key and payload, each key's part hashed once."""
    hashers: dict[str, Any] = {}
    out = []
    for key, payload in zip(keys, payloads):
        h = hashers.get(key)
        if h is None:
            h = hashers[key] = _uid_hasher(key)
        h = h.copy()
        h.update(payload)
        out.append(h.digest())
    return out


def _uid_hasher(key: str):
    """The uid's hash fed with the key and its separator (copied per payload in bulk)."""
    h = hashlib.blake2b(digest_size=16)
    h.update(key.encode())
    h.update(b"\0")
    return h


#: The catalogue's classes: a message of any other is refused.
_CATALOGUE = frozenset(BY_NAME.values())
_BOAT = operator.attrgetter("boat")
_T = operator.attrgetter("t")


class Record(msgspec.Struct, frozen=True):
    """A stored message with its row id and key."""

    id: int
    key: str
    msg: Any


class MissionStore:
    """One mission's SQLite file.

    Parameters
    ----------
    path : str or Path
        The database file; created (with its parent directory) when missing.
    readonly : bool
        Open an existing file for queries only.

    A store object belongs to the thread that made it (sqlite3's rule);
    other threads open their own (WAL lets readers run beside a writer).
    """

    def __init__(self, path: Union[str, Path], *, readonly: bool = False):
        self.path = Path(path)
        if readonly:
            if not self.path.exists():
                raise FileNotFoundError(f"no mission store at {self.path}")
            self.db = sqlite3.connect(f"file:{self.path}?mode=ro", uri=True, timeout=5.0)
        else:
            self.path.parent.mkdir(parents=True, exist_ok=True)
            self.db = sqlite3.connect(self.path, timeout=5.0)
            self._open(("journal_mode=WAL", "synchronous=NORMAL"))
        self._typed_sql: dict[type, str] = {}
        self.pending = 0  # rows inserted since the last commit

    def _open(self, pragmas) -> None:
        for pragma in pragmas:
            self.db.execute(f"PRAGMA {pragma}")
        self._create_schema()

    @classmethod
    def _unjournaled(cls, path: Path) -> "MissionStore":
        """A new file opened for :func:`write_new` alone: no journal, no sync, no sharing."""
        self = cls.__new__(cls)
        self.path = path
        self.db = sqlite3.connect(path)
        # 16 KiB pages (SQLite's default is 4): fewer page splits in the uid index
        # and the tables, some 10 % of the load's time.
        self._open(("page_size=16384", "locking_mode=EXCLUSIVE", "journal_mode=OFF",
                    "synchronous=OFF", "cache_size=-262144"))  # the whole load in the page cache
        self._typed_sql = {}
        self.pending = 0
        return self

    # ----------------------------------------------------------------- schema
    def _create_schema(self) -> None:
        db = self.db
        db.execute("""CREATE TABLE IF NOT EXISTS messages (
            id INTEGER PRIMARY KEY, uid BLOB NOT NULL UNIQUE, key TEXT NOT NULL,
            type TEXT NOT NULL, boat TEXT NOT NULL, t REAL NOT NULL, payload BLOB NOT NULL)""")
        db.execute("CREATE INDEX IF NOT EXISTS messages_type_t ON messages(type, t)")
        db.execute("CREATE INDEX IF NOT EXISTS messages_key_t ON messages(key, t)")
        db.execute("""CREATE TABLE IF NOT EXISTS mission (
            one INTEGER PRIMARY KEY CHECK (one = 1), name TEXT, seed INTEGER,
            started_t REAL, boat TEXT, schema_version INTEGER)""")
        for cls in ALL_TYPES:
            table = table_name(cls.__name__)
            cols = columns_of(cls)
            fields = "".join(f", {_q(c.name)} {c.sql_type}" for c in cols)
            db.execute(f"CREATE TABLE IF NOT EXISTS {table} (id INTEGER PRIMARY KEY, key TEXT, "
                       f"boat TEXT, t REAL{fields})")
            # A file written by an older catalogue lacks the newer fields: add them.
            have = {r[1] for r in db.execute(f"PRAGMA table_info({table})")}
            for c in cols:
                if c.name not in have:
                    db.execute(f"ALTER TABLE {table} ADD COLUMN {_q(c.name)} {c.sql_type}")
            db.execute(f"CREATE INDEX IF NOT EXISTS {table}_t ON {table}(t)")
        db.commit()

    @property
    def journal_mode(self) -> str:
        return self.db.execute("PRAGMA journal_mode").fetchone()[0]

    # ------------------------------------------------------------------ write
    def set_mission(self, name: str, seed: int, started_t: float, boat: str = "") -> None:
        """Write the mission metadata row (kept when already there)."""
        self.db.execute(
            "INSERT OR IGNORE INTO mission (one, name, seed, started_t, boat, schema_version) "
            "VALUES (1, ?, ?, ?, ?, ?)", (name, int(seed), float(started_t), boat, SCHEMA_VERSION))
        self.db.commit()

    def mission(self) -> Optional[dict]:
        """The mission metadata (name, seed, started_t, boat, schema_version) or None."""
        row = self.db.execute(
            "SELECT name, seed, started_t, boat, schema_version FROM mission WHERE one = 1").fetchone()
        if row is None:
            return None
        return dict(zip(("name", "seed", "started_t", "boat", "schema_version"), row))

    def insert(self, msg: Message, key: str, payload: Optional[bytes] = None) -> bool:
        """Insert one message (not committed); False when it was already stored.

        Parameters
        ----------
        msg : Message
        key : str
            The key it arrived on.
        payload : bytes, optional
            Its MessagePack bytes when at hand (else encoded here).
        """
        cls = type(msg)
        if BY_NAME.get(cls.__name__) is not cls:
            raise TypeError(f"not a catalogue message: {cls.__name__}")
        data = payload if payload is not None else codec.encode(msg)
        cur = self.db.execute(
            "INSERT OR IGNORE INTO messages (uid, key, type, boat, t, payload) VALUES (?, ?, ?, ?, ?, ?)",
            (message_uid(key, data), key, cls.__name__, msg.boat, float(msg.t), data))
        if cur.rowcount != 1:
            return False
        row_id = cur.lastrowid
        sql = self._typed_sql.get(cls)
        cols = columns_of(cls)
        if sql is None:
            names = ", ".join(["id", "key", "boat", "t"] + [_q(c.name) for c in cols])
            marks = ", ".join("?" * (4 + len(cols)))
            sql = self._typed_sql[cls] = f"INSERT INTO {table_name(cls.__name__)} ({names}) VALUES ({marks})"
        values = [row_id, key, msg.boat, float(msg.t)]
        for c in cols:
            v = getattr(msg, c.name)
            values.append(_JSON.encode(v).decode() if c.json else v)
        self.db.execute(sql, values)
        self.pending += 1
        return True

    def insert_batch(self, items) -> int:
        """Insert ``(message, key)`` pairs (not committed); returns how many were new.

        The rows :meth:`insert` stores one by one, in one ``executemany`` per
        table, the indexes kept: what a recorder's batch needs. Messages already
        stored, or repeated within ``items``, are skipped. On an error nothing
        is known of what got in: roll back (:meth:`rollback`).
        """
        items = list(items)
        return self._insert_chunk(items, set(), True) if items else 0

    def rollback(self) -> None:
        """Drop what was inserted since the last commit."""
        self.db.rollback()
        self.pending = 0

    def insert_many(self, items, chunk: int = 20_000) -> int:
        """Insert many ``(message, key)`` pairs and commit; returns how many were new.

        The same rows as :meth:`insert` one by one, with one ``executemany``
        per table and chunk: what an import of a 100k-row survey needs.
        Messages already stored, or repeated within ``items``, are skipped.
        The time indexes are dropped for the load and built again after it
        (one sort instead of an index update per row; a load cut short by a
        crash gets them back at the store's next writable open, which
        creates what is missing).
        """
        names = [r[0] for r in self.db.execute(
            "SELECT name FROM sqlite_master WHERE type = 'index' AND sql IS NOT NULL")]
        for name in names:
            self.db.execute(f"DROP INDEX {_q(name)}")
        # Into an empty store only repeats within ``items`` can be duplicates.
        check = self.db.execute("SELECT 1 FROM messages LIMIT 1").fetchone() is not None
        seen: set = set()
        added = 0
        batch: list = []
        try:
            for item in items:
                batch.append(item)
                if len(batch) >= chunk:
                    added += self._insert_chunk(batch, seen, check)
                    batch = []
            if batch:
                added += self._insert_chunk(batch, seen, check)
        finally:
            self._create_schema()  # the indexes again (and a commit)
            self.pending = 0
        return added

    def _insert_chunk(self, batch, seen: set, check: bool) -> int:
        # Column by column (a map or a comprehension a column), not a Python loop
        # over the rows: an import writes 200k messages at once.
        msgs, keys = zip(*batch)
        types = list(map(type, msgs))
        if not _CATALOGUE.issuperset(types):
            bad = next(t for t in types if t not in _CATALOGUE)
            raise TypeError(f"not a catalogue message: {bad.__name__}")
        datas = list(map(codec.encode, msgs))
        uids = message_uids(keys, datas)
        fresh = set(uids)
        if len(fresh) == len(uids) and fresh.isdisjoint(seen):
            seen.update(fresh)
            keep: Any = range(len(uids))  # every one
        else:
            keep = []
            for i, uid in enumerate(uids):
                if uid not in seen:
                    seen.add(uid)
                    keep.append(i)
        if check:
            stored = set()
            new = [uids[i] for i in keep]
            for i in range(0, len(new), 500):  # SQLite's limit on bound parameters
                part = new[i:i + 500]
                stored.update(u for (u,) in self.db.execute(
                    f"SELECT uid FROM messages WHERE uid IN ({','.join('?' * len(part))})", part))
            keep = [i for i in keep if uids[i] not in stored]
        if len(keep) != len(uids):
            msgs, keys, types, datas, uids = ([c[i] for i in keep]
                                              for c in (msgs, keys, types, datas, uids))
        next_id = self.db.execute("SELECT COALESCE(MAX(id), 0) FROM messages").fetchone()[0] + 1
        ids = range(next_id, next_id + len(uids))
        # The blobs as bytearrays: the same BLOBs, but sqlite3 binds bytes through its
        # adapter lookup and a bytearray directly, and the copy costs less.
        self.db.executemany(
            "INSERT INTO messages (id, uid, key, type, boat, t, payload) VALUES (?, ?, ?, ?, ?, ?, ?)",
            zip(ids, map(bytearray, uids), keys, [t.__name__ for t in types], map(_BOAT, msgs),
                map(float, map(_T, msgs)), map(bytearray, datas)))
        for cls in dict.fromkeys(types):  # in order of first appearance
            if len(types) > 1 and types.count(cls) != len(types):
                mask = [t is cls for t in types]
                self._insert_typed(cls, *(list(compress(c, mask)) for c in (ids, keys, msgs)))
            else:
                self._insert_typed(cls, ids, keys, msgs)
        self.pending += len(uids)
        return len(uids)

    def _insert_typed(self, cls: type, ids, keys, msgs) -> None:
        """One ``executemany`` of a type's typed rows.

        Built column by column: a column that is None in every row is left
        out of the statement (NULL all the same), and a bool column is bound
        as 0/1 (what SQLite stores for it), because sqlite3 binds None and
        bool through its adapter lookup, several times slower than a number.
        """
        cols = columns_of(cls)
        fields = list(zip(*map(operator.attrgetter("boat", "t", *[c.name for c in cols]), msgs)))
        names = ["id", "key", "boat", "t"]
        values = [ids, keys, fields[0], list(map(float, fields[1]))]
        for c, col in zip(cols, fields[2:]):
            if c.json:
                col = [_JSON.encode(v).decode() for v in col]
            elif not any(v is not None for v in col):
                continue
            elif c.sql_type == "INTEGER" and all(v.__class__ is bool for v in col):
                col = list(map(int, col))
            names.append(_q(c.name))
            values.append(col)
        self.db.executemany(f"INSERT INTO {table_name(cls.__name__)} ({', '.join(names)}) "
                            f"VALUES ({', '.join('?' * len(names))})", zip(*values))

    def commit(self) -> None:
        self.db.commit()
        self.pending = 0

    def close(self) -> None:
        try:
            self.db.commit()
        finally:
            self.db.close()

    # ------------------------------------------------------------------ query
    @staticmethod
    def _where(type: Optional[str], key: Optional[str], key_glob: Optional[str],
               boat: Optional[str], t_min: Optional[float], t_max: Optional[float]):
        clauses, args = [], []
        for col, op, val in (("type", "=", type), ("key", "=", key), ("key", "GLOB", key_glob),
                             ("boat", "=", boat), ("t", ">=", t_min), ("t", "<=", t_max)):
            if val is not None:
                clauses.append(f"{col} {op} ?")
                args.append(val)
        return (" WHERE " + " AND ".join(clauses)) if clauses else "", args

    def records(self, type: Optional[str] = None, *, key: Optional[str] = None,
                key_glob: Optional[str] = None, boat: Optional[str] = None,
                t_min: Optional[float] = None, t_max: Optional[float] = None,
                limit: Optional[int] = None) -> Iterator[Record]:
        """Stored messages in time order (then insertion order), decoded.

        Parameters
        ----------
        type : str, optional
            Class name (``"GpsFix"``).
        key : str, optional
            Exact key; ``key_glob`` is an SQLite GLOB (``oboat/b1/sensor/*``).
        boat : str, optional
        t_min, t_max : float, optional
            Mission-time range (s), inclusive.
        limit : int, optional
        """
        where, args = self._where(type, key, key_glob, boat, t_min, t_max)
        sql = f"SELECT id, key, type, payload FROM messages{where} ORDER BY t, id"
        if limit is not None:
            sql += " LIMIT ?"
            args.append(int(limit))
        for row_id, k, tname, payload in self.db.execute(sql, args):
            yield Record(row_id, k, codec.decode(payload, BY_NAME[tname]))

    def messages(self, type: Optional[str] = None, **kw) -> list[Message]:
        """Like :meth:`records` but only the messages."""
        return [r.msg for r in self.records(type, **kw)]

    def count(self, type: Optional[str] = None, *, key: Optional[str] = None,
              key_glob: Optional[str] = None, boat: Optional[str] = None,
              t_min: Optional[float] = None, t_max: Optional[float] = None) -> int:
        """Number of stored messages matching the filters."""
        where, args = self._where(type, key, key_glob, boat, t_min, t_max)
        return self.db.execute(f"SELECT COUNT(*) FROM messages{where}", args).fetchone()[0]

    def counts_by_type(self) -> dict[str, int]:
        return dict(self.db.execute("SELECT type, COUNT(*) FROM messages GROUP BY type ORDER BY type"))

    def last(self, type: str, *, key: Optional[str] = None, boat: Optional[str] = None) -> Optional[Message]:
        """The latest (by mission time, then arrival) message of a type, or None."""
        where, args = self._where(type, key, None, boat, None, None)
        row = self.db.execute(
            f"SELECT type, payload FROM messages{where} ORDER BY t DESC, id DESC LIMIT 1", args).fetchone()
        return codec.decode(row[1], BY_NAME[row[0]]) if row else None

    def time_range(self) -> Optional[tuple[float, float]]:
        """(first, last) mission time of the stored messages, or None when empty."""
        lo, hi = self.db.execute("SELECT MIN(t), MAX(t) FROM messages").fetchone()
        return None if lo is None else (float(lo), float(hi))

    def typed_rows(self, type_name: str) -> tuple[list[str], list[tuple]]:
        """Column names and rows (by id) of a type's typed table."""
        cls = BY_NAME.get(type_name)
        if cls is None:
            raise KeyError(f"unknown message type {type_name!r}")
        cur = self.db.execute(f"SELECT * FROM {table_name(type_name)} ORDER BY id")
        return [d[0] for d in cur.description], cur.fetchall()


def write_new(path: Union[str, Path], items, *, mission: dict, chunk: int = 20_000) -> int:
    """A new store at ``path`` with the mission row and ``items``; returns how many were stored.

    The rows :meth:`MissionStore.insert_many` writes (repeats within
    ``items`` skipped), with a sixth less CPU and less disk: the file is
    written under a temporary name beside ``path`` (``<name>.<random>.part``)
    without a journal or a sync per commit, so that each page is written
    once (not into the WAL and again at its checkpoint); then it is
    switched to WAL like any store, synced, and renamed to ``path``. A crash
    or an error leaves no store at ``path``, never part of one (a killed run
    may leave its ``.part`` file, which nothing reads; an error removes it).

    Parameters
    ----------
    path : str or Path
        Must not exist (FileExistsError).
    items : iterable of (Message, str)
        Messages and their keys.
    mission : dict
        :meth:`MissionStore.set_mission` arguments (name, seed, started_t, boat).
    """
    path = Path(path)
    if path.exists():
        raise FileExistsError(f"{path} exists")
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, name = tempfile.mkstemp(prefix=path.name + ".", suffix=".part", dir=path.parent)
    os.close(fd)  # an empty file is a new database
    tmp = Path(name)
    try:
        store = MissionStore._unjournaled(tmp)
        try:
            store.set_mission(**mission)
            added = store.insert_many(items, chunk)
            store.db.execute("PRAGMA journal_mode=WAL")
        finally:
            store.db.close()
        with open(tmp, "rb+") as fh:
            os.fsync(fh.fileno())
        if path.exists():  # made while this one was written: not replaced
            raise FileExistsError(f"{path} exists")
        os.replace(tmp, path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
    dir_fd = os.open(path.parent, os.O_RDONLY)
    try:
        os.fsync(dir_fd)  # the rename itself on disk
    finally:
        os.close(dir_fd)
    return added


# ------------------------------------------------------------------- writer


class StoreWriter:
    """Write messages from any thread; a writer thread commits in small batches.

    Parameters
    ----------
    path : str or Path
        The mission file (opened by the writer thread).
    flush_s : float
        Longest time (wall, s) a received message waits before its commit.
    max_rows : int
        Commit as soon as this many rows are pending.
    on_commit : callable, optional
        Called from the writer thread after each commit with the total number
        of rows committed so far.
    mission : dict, optional
        ``set_mission`` arguments (name, seed, started_t, boat) written first.
    threaded : bool
        False: no writer thread; :meth:`put` stores and commits in the
        caller's thread, at ``max_rows`` rows or when the oldest pending one
        has waited ``flush_s`` (checked at each put). For a
        lockstep run, whose one thread never waits on anything: a writer
        thread there only competes with it for the interpreter lock (sqlite3
        releases it around each row's step), and cost the default mission
        8-33 % more CPU per mission second (docs/simulator.md, "The
        120-mission grid in 29 minutes").
    """

    _STOP = object()

    def __init__(self, path: Union[str, Path], *, flush_s: float = 0.2, max_rows: int = 200,
                 on_commit: Optional[Callable[[int], None]] = None, mission: Optional[dict] = None,
                 threaded: bool = True):
        if not flush_s > 0:
            raise ValueError(f"flush_s must be > 0, got {flush_s}")
        if max_rows < 1:
            raise ValueError(f"max_rows must be >= 1, got {max_rows}")
        self.path = Path(path)
        self.flush_s = float(flush_s)
        self.max_rows = int(max_rows)
        self.on_commit = on_commit
        self.committed = 0  # rows stored (new)
        self.duplicates = 0  # rows ignored as already stored
        self.errors = 0  # rows that could not be stored (counted, never raised)
        self.last_error = ""
        self._mission = mission
        self._thread: Optional[threading.Thread] = None
        if not threaded:
            self._store = self._open()
            self._batch: list = []
            self._batch_since = 0.0  # monotonic time of the batch's first row
            return
        self._q: queue.SimpleQueue = queue.SimpleQueue()
        self._wake = threading.Event()  # a full batch, or the stop
        self._ready = threading.Event()
        self._open_error: Optional[BaseException] = None
        self._thread = threading.Thread(target=self._run, name="store-writer", daemon=True)
        self._thread.start()
        self._ready.wait()
        if self._open_error is not None:
            raise self._open_error

    def put(self, msg: Message, key: str) -> None:
        """Queue a message for storage (thread-safe, never blocks on disk; without a
        writer thread, the call that fills the batch, or finds it ``flush_s`` old,
        stores and commits it)."""
        if self._thread is None:
            now = time.monotonic()
            if not self._batch:
                self._batch_since = now
            self._batch.append((msg, key))
            if len(self._batch) >= self.max_rows or now - self._batch_since >= self.flush_s:
                self._store_batch(self._store, self._batch)
                self._batch = []
            return
        self._q.put((msg, key))
        if self._q.qsize() >= self.max_rows:
            self._wake.set()

    def close(self, timeout_s: float = 10.0) -> None:
        """Store everything queued, commit, and close the file."""
        if self._thread is None:
            try:
                if self._batch:
                    self._store_batch(self._store, self._batch)
                    self._batch = []
            finally:
                self._store.close()
            return
        self._q.put(self._STOP)
        self._wake.set()
        self._thread.join(timeout_s)

    def _open(self) -> MissionStore:
        store = MissionStore(self.path)
        if self._mission is not None:
            store.set_mission(**self._mission)
        return store

    def _run(self) -> None:
        try:
            store = self._open()
        except BaseException as exc:  # reported to the constructor's caller
            self._open_error = exc
            self._ready.set()
            return
        self._ready.set()
        try:
            stopping = False
            while not stopping:
                # One wake-up per batch, not one per message: at 30x a boat's
                # mission sends the recorder some 800 messages a second.
                self._wake.wait(self.flush_s)
                self._wake.clear()
                stopping = self._store_queued(store)
                if store.pending:
                    self._commit(store)
        finally:
            store.close()

    def _store_queued(self, store: MissionStore) -> bool:
        """Insert everything queued, ``max_rows`` at a time, each batch committed; True at
        the stop."""
        stopping = False
        while True:
            batch = []
            while len(batch) < self.max_rows:
                try:
                    item = self._q.get_nowait()
                except queue.Empty:
                    break
                if item is self._STOP:
                    stopping = True
                else:
                    batch.append(item)
            if not batch:
                return stopping
            self._store_batch(store, batch)

    def _store_batch(self, store: MissionStore, batch: list) -> None:
        """Insert one batch (one executemany per table) and commit it."""
        try:
            self.duplicates += len(batch) - store.insert_batch(batch)
        except (sqlite3.Error, TypeError, ValueError):
            # Some row is bad: the batch again row by row, to store the others
            # and count exactly which failed.
            store.rollback()
            self._store_one_by_one(store, batch)
        self._commit(store)

    def _store_one_by_one(self, store: MissionStore, batch: list) -> None:
        for item in batch:
            try:
                if not store.insert(*item):
                    self.duplicates += 1
            except (sqlite3.Error, TypeError, ValueError) as exc:
                self.errors += 1
                self.last_error = f"{item[1]}: {exc}"

    def _commit(self, store: MissionStore) -> None:
        n = store.pending
        store.commit()
        self.committed += n
        if self.on_commit is not None:
            self.on_commit(self.committed)


# ------------------------------------------------------------------- export


def _cell_csv(v: Any) -> Any:
    if v is None:
        return ""
    if isinstance(v, bytes):
        return base64.b64encode(v).decode()
    return v


def _export(db: Union[str, Path], out_dir: Union[str, Path], suffix: str,
            write: Callable[[Path, str, list, list], None]) -> dict[str, Path]:
    """Call ``write(path, type_name, column_names, rows)`` for each stored
    message type, ``path`` being ``out_dir/<snake_type><suffix>``; type name -> file."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    store = MissionStore(db, readonly=True)
    try:
        written = {}
        for tname in store.counts_by_type():
            names, rows = store.typed_rows(tname)
            path = out / f"{table_name(tname)}{suffix}"
            write(path, tname, names, rows)
            written[tname] = path
        return written
    finally:
        store.close()


def export_csv(db: Union[str, Path], out_dir: Union[str, Path]) -> dict[str, Path]:
    """Write one CSV per stored message type (``<snake_type>.csv``).

    Columns are the typed table's: ``id, key, boat, t`` then the fields;
    lists/dicts are JSON strings, bytes base64, None an empty cell.
    Returns type name -> file.
    """
    def write(path: Path, tname: str, names: list, rows: list) -> None:
        with path.open("w", newline="") as f:
            w = csv.writer(f)
            w.writerow(names)
            for r in rows:
                w.writerow([_cell_csv(v) for v in r])

    return _export(db, out_dir, ".csv", write)


def export_parquet(db: Union[str, Path], out_dir: Union[str, Path]) -> dict[str, Path]:
    """Write one Parquet file per stored message type (``<snake_type>.parquet``).

    Column types follow SQLite's: INTEGER -> int64, REAL -> float64,
    TEXT -> string (lists/dicts as JSON strings), BLOB -> binary; None is null.
    Returns type name -> file.
    """
    import pyarrow as pa
    import pyarrow.parquet as pq

    arrow_of = {"INTEGER": pa.int64(), "REAL": pa.float64(), "TEXT": pa.string(), "BLOB": pa.binary()}
    base = [("id", pa.int64()), ("key", pa.string()), ("boat", pa.string()), ("t", pa.float64())]

    def write(path: Path, tname: str, names: list, rows: list) -> None:
        types = dict(base)
        types.update({c.name: arrow_of[c.sql_type] for c in columns_of(BY_NAME[tname])})
        cols = list(zip(*rows)) if rows else [() for _ in names]
        table = pa.table({n: pa.array(list(col), type=types[n]) for n, col in zip(names, cols)})
        pq.write_table(table, path)

    return _export(db, out_dir, ".parquet", write)


def row_to_message(type_name: str, row: dict) -> Message:
    """Rebuild a message from an exported row (JSON columns decoded).

    ``row`` maps column names to values as read back from CSV (strings) or
    Parquet (typed); ``id`` and ``key`` are ignored.
    """
    cls = BY_NAME[type_name]
    fields: dict[str, Any] = {"boat": row["boat"], "t": float(row["t"])}
    for c in columns_of(cls):
        v = row.get(c.name)
        if v is None or (v == "" and c.sql_type in ("INTEGER", "REAL")):
            fields[c.name] = None
            continue
        if c.json:
            v = msgspec.json.decode(v)
        elif c.sql_type == "BLOB" and isinstance(v, str):
            v = base64.b64decode(v)
        fields[c.name] = v
    # CSV cells are strings: let msgspec coerce numbers and booleans to the field types.
    return msgspec.convert({k: v for k, v in fields.items() if v is not None}, cls, strict=False)
