"""Recorder operator: every message of the boat into the mission store (SQLite, WAL).

Inputs:
    ``**`` (any catalogue message, with its key): everything under
    ``oboat/<boat>/`` (``oboat/*/`` for a fleet-wide recorder with boat ``*``),
    filtered by ``include``/``exclude``.
Outputs: (none)
Parameters: RecorderParams
    ``path`` (mission file, default ``out/mission.db``), ``mission`` (name kept
    in the file; default the file's stem), ``flush_s`` / ``max_rows`` (commit
    batch: at most this much wall time or this many rows), ``include`` /
    ``exclude`` (key patterns, relative to ``oboat/<boat>/`` or absolute;
    by default ``sim/clock`` and ``op/**`` are skipped).

The mission file is the state: an instance that takes over (standby on
another host) opens its own host's file and keeps appending; re-delivered
messages are ignored by their uid. Counts per type are kept in
``self.counts`` and logged at stop.
"""

from __future__ import annotations

from collections import Counter
from pathlib import Path

import msgspec

from oboat import keys
from oboat.messages import AnyMessage
from oboat.operator import Input, Operator

from .keyfilter import KeyFilter
from .store import StoreWriter


class RecorderParams(msgspec.Struct, frozen=True, forbid_unknown_fields=True):
    """Parameters of the recorder.

    Parameters
    ----------
    path : str
        The mission's SQLite file (parent directories are created).
    mission : str
        Mission name written in the file ("" = the file's stem).
    flush_s : float
        Longest wall time (s) a message waits before it is committed.
    max_rows : int
        Commit as soon as this many rows are pending.
    include, exclude : sequence of str
        Key patterns (``*`` one chunk, ``**`` any chunks), relative to
        ``oboat/<boat>/`` or absolute (``oboat/...``).
    """

    path: str = "out/mission.db"
    mission: str = ""
    flush_s: float = 0.2
    max_rows: int = 200
    include: tuple[str, ...] = ("**",)
    exclude: tuple[str, ...] = ("sim/clock", "op/**")

    def __post_init__(self):
        if not self.path:
            raise ValueError("path must name the mission file")
        if not self.flush_s > 0:
            raise ValueError(f"flush_s must be > 0 s, got {self.flush_s}")
        if self.max_rows < 1:
            raise ValueError(f"max_rows must be >= 1, got {self.max_rows}")
        if not self.include:
            raise ValueError("include must list at least one key pattern")
        for p in [*self.include, *self.exclude]:
            try:
                keys.resolve("b1", p)
            except ValueError as exc:
                raise ValueError(f"bad key pattern {p!r}: {exc}") from None


class Recorder(Operator):
    Params = RecorderParams
    inputs = {"all": Input("**", AnyMessage, with_key=True)}
    outputs = {}

    def start(self):
        p = self.params
        self.keep = KeyFilter([keys.resolve(self.boat, k) for k in p.include],
                              [keys.resolve(self.boat, k) for k in p.exclude])
        self.counts: Counter = Counter()
        self.skipped = 0
        path = Path(p.path)
        self.writer = StoreWriter(
            path, flush_s=p.flush_s, max_rows=p.max_rows,
            mission={"name": p.mission or path.stem, "seed": self.seed,
                     "started_t": self.now(), "boat": self.boat})
        self.log.info("recorder: %s (flush %.2f s / %d rows)", path, p.flush_s, p.max_rows)

    def on_all(self, msg, key: str):
        if not self.keep(key):
            self.skipped += 1
            return
        self.counts[type(msg).__name__] += 1
        self.writer.put(msg, key)

    def stop(self):
        self.writer.close()
        w = self.writer
        summary = ", ".join(f"{k} {v}" for k, v in sorted(self.counts.items())) or "nothing"
        self.log.info("recorder: %d received, %d stored, %d duplicates, %d errors, %d skipped by "
                      "filter; by type: %s", sum(self.counts.values()), w.committed, w.duplicates,
                      w.errors, self.skipped, summary)
        if w.errors:
            self.log.warning("recorder: last store error: %s", w.last_error)


OPERATOR = Recorder
