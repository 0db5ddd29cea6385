"""Catch-up of a mission store: serve rows after an id, and ingest them elsewhere.

The boat's recorder answers ``oboat/<boat>/store/<recorder>/messages?since_id=N;limit=M``
with one :class:`Batch`: the stored messages whose row id is > N, in id
order, at most M of them. The shore's recorder asks for what follows the last
boat id it has ingested and inserts the rows into its own store, where the
uid (hash of key + payload) drops any it already received live. Row ids of a
SQLite store only grow and a reader sees whole commits, so "every id > N"
never misses a row committed later with a smaller id.

Pure: stdlib ``sqlite3`` + msgspec. No Zenoh, no operator API.
"""

from __future__ import annotations

import sqlite3
from pathlib import Path
from typing import Callable, Union

import msgspec

from oboat import codec
from oboat.messages import BY_NAME, Message

#: Most rows one batch may carry (a query asking for more gets this many).
MAX_LIMIT = 5000


class Row(msgspec.Struct, frozen=True, array_like=True):
    """One stored message: its row id in the serving store, key, type name and MessagePack bytes."""

    id: int
    key: str
    type: str
    payload: bytes


class Batch(msgspec.Struct, frozen=True):
    """Rows after ``since_id`` and the serving store's newest id when read.

    ``more`` is True when rows beyond the last one returned were already stored.
    """

    since_id: int
    rows: list[Row]
    last_id: int
    more: bool


_ENC = msgspec.msgpack.Encoder()
_DEC = msgspec.msgpack.Decoder(Batch)


def encode_batch(batch: Batch) -> bytes:
    return _ENC.encode(batch)


def decode_batch(data: bytes) -> Batch:
    """Decode a batch (raises ``msgspec.DecodeError``/``ValidationError`` on bad bytes)."""
    return _DEC.decode(data)


def parse_request(params: dict, default_limit: int = 500) -> tuple[int, int]:
    """``since_id`` and ``limit`` of a query's parameters, validated.

    Raises
    ------
    ValueError
        A parameter that is not a non-negative integer (``limit`` >= 1).
    """
    try:
        since_id = int(params.get("since_id", 0))
        limit = int(params.get("limit", default_limit))
    except (TypeError, ValueError):
        raise ValueError(f"since_id and limit must be integers, got {params}") from None
    if since_id < 0:
        raise ValueError(f"since_id must be >= 0, got {since_id}")
    if limit < 1:
        raise ValueError(f"limit must be >= 1, got {limit}")
    return since_id, min(limit, MAX_LIMIT)


def read_batch(path: Union[str, Path], since_id: int, limit: int) -> Batch:
    """The committed messages of the store at ``path`` with id > ``since_id`` (at most ``limit``).

    Opens the file read-only for this call: the recorder's writer thread owns
    its own connection, and WAL lets this reader run beside it.
    """
    path = Path(path)
    if not path.exists():
        return Batch(since_id, [], since_id, False)
    db = sqlite3.connect(f"file:{path}?mode=ro", uri=True, timeout=5.0)
    try:
        # One read transaction: the rows and the newest id come from the same snapshot.
        db.execute("BEGIN")
        rows = [Row(*r) for r in db.execute(
            "SELECT id, key, type, payload FROM messages WHERE id > ? ORDER BY id LIMIT ?",
            (since_id, limit))]
        last_id = db.execute("SELECT COALESCE(MAX(id), 0) FROM messages").fetchone()[0]
        db.execute("COMMIT")
    except sqlite3.OperationalError as exc:
        if "no such table" in str(exc):  # the writer has not created its schema yet
            return Batch(since_id, [], since_id, False)
        raise
    finally:
        db.close()
    top = rows[-1].id if rows else since_id
    return Batch(since_id, rows, last_id, last_id > top)


class Ingest(msgspec.Struct):
    """What ingesting a batch did: rows offered, decoded and put, skipped, undecodable."""

    rows: int = 0
    put: int = 0
    skipped: int = 0
    bad: int = 0
    next_since_id: int = 0


def ingest_batch(batch: Batch, put: Callable[[Message, str], None],
                 keep: Callable[[str], bool] = lambda key: True) -> Ingest:
    """Hand every row of ``batch`` to ``put(msg, key)`` (a store writer's ``put``).

    Rows whose key ``keep`` refuses are skipped; rows that do not decode as
    their catalogue type are counted in ``bad`` and skipped, never raised.
    ``next_since_id`` is the id to ask after next time.
    """
    out = Ingest(rows=len(batch.rows), next_since_id=batch.since_id)
    for row in batch.rows:
        out.next_since_id = max(out.next_since_id, row.id)
        if not keep(row.key):
            out.skipped += 1
            continue
        cls = BY_NAME.get(row.type)
        if cls is None:
            out.bad += 1
            continue
        try:
            msg = codec.decode(row.payload, cls)
        except (msgspec.DecodeError, msgspec.ValidationError):
            out.bad += 1
            continue
        put(msg, row.key)
        out.put += 1
    return out
