"""Recorder operator: every message of the boat into the mission store (SQLite, WAL).

Inputs:
    ``**`` (any catalogue message, with its key): everything under
    ``oboat/<boat>/`` (``oboat/*/`` for a fleet-wide recorder with boat ``*``),
    filtered by ``include``/``exclude``; without ``**`` among ``include``, one
    subscription per include pattern instead.
Outputs: (none)
Parameters: RecorderParams
    ``path`` (mission file, default ``out/mission.db``), ``mission`` (name kept
    in the file; default the file's stem), ``flush_s`` / ``max_rows`` (commit
    batch: at most this much wall time or this many rows; in lockstep
    ``lockstep_flush_s`` / ``lockstep_max_rows``), ``include`` /
    ``exclude`` (key patterns, relative to ``oboat/<boat>/`` or absolute;
    by default ``sim/clock`` and ``op/**`` are skipped), ``types``
    (catalogue type names to keep; empty = every type); catch-up:
    ``serve`` (answer ``store/<name>/messages?since_id=N;limit=M`` with the
    stored rows after id N, see ``catchup.py``), ``catch_up_from`` (the
    operator id of a serving recorder, e.g. the boat's; "" = off),
    ``catch_up_period_s`` (wall s between fetches), ``catch_up_limit`` (rows
    per fetch), ``catch_up_timeout_s`` (wall s a fetch may wait).

Queryables: ``store/**`` (answered only when ``serve`` and the key names
this recorder).

Catch-up makes a link cut lossless: a background thread asks the serving
recorder for every row after the last one it has ingested and stores them;
rows it already received live are dropped by their uid. The cursor starts
at 0 at every start (a restarted recorder re-reads the boat's store once;
the uids keep the result exact).

The mission file is the state: an instance that takes over (standby on
another host) opens its own host's file and keeps appending; re-delivered
messages are ignored by their uid. Counts per type are kept in
``self.counts`` and logged at stop.
"""

from __future__ import annotations

import re
import time
from collections import Counter
from pathlib import Path

import msgspec

from oboat import keys
from oboat.messages import BY_NAME, AnyMessage
from oboat.operator import Input, Operator, Queryable

from . import catchup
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
    lockstep_flush_s, lockstep_max_rows : float, int
        ``flush_s`` and ``max_rows`` in a lockstep run. Larger: a lockstep
        mission repeats from its seed, so a crash loses nothing a re-run does
        not give back, and fewer, larger commits cost the writer thread less
        CPU per row (docs/simulator.md, "Lockstep").
    include, exclude : sequence of str
        Key patterns (``*`` one chunk, ``**`` any chunks), relative to
        ``oboat/<boat>/`` or absolute (``oboat/...``).
    types : sequence of str
        Message type names (``WaterSample``, ...) to keep of what the key
        patterns let through; empty keeps every type. A key can carry
        several types (``sensor/sonar``: a Ping2's echo profiles, an NMEA
        sounder's fish events), and a store that only judges a mission
        need not hold the profiles.
    serve : bool
        Answer catch-up queries on ``store/<this operator>/messages``.
    catch_up_from : str
        Operator id of the recorder to catch up from ("" = no catch-up).
    catch_up_period_s : float
        Wall time (s) between two fetches once caught up.
    catch_up_limit : int
        Rows asked for per fetch.
    catch_up_timeout_s : float
        Wall time (s) one fetch waits for its answer (a cut link times out).
    """

    path: str = "out/mission.db"
    mission: str = ""
    flush_s: float = 0.2
    max_rows: int = 200
    lockstep_flush_s: float = 2.0
    lockstep_max_rows: int = 5000
    include: tuple[str, ...] = ("**",)
    exclude: tuple[str, ...] = ("sim/clock", "op/**")
    types: tuple[str, ...] = ()
    serve: bool = False
    catch_up_from: str = ""
    catch_up_period_s: float = 2.0
    catch_up_limit: int = 1000
    catch_up_timeout_s: float = 5.0

    def __post_init__(self):
        if not self.path:
            raise ValueError("path must name the mission file")
        if not self.flush_s > 0:
            raise ValueError(f"flush_s must be > 0 s, got {self.flush_s}")
        if self.max_rows < 1:
            raise ValueError(f"max_rows must be >= 1, got {self.max_rows}")
        if not self.lockstep_flush_s > 0:
            raise ValueError(f"lockstep_flush_s must be > 0 s, got {self.lockstep_flush_s}")
        if self.lockstep_max_rows < 1:
            raise ValueError(f"lockstep_max_rows must be >= 1, got {self.lockstep_max_rows}")
        if not self.include:
            raise ValueError("include must list at least one key pattern")
        for p in [*self.include, *self.exclude]:
            try:
                keys.resolve("b1", p)
            except ValueError as exc:
                raise ValueError(f"bad key pattern {p!r}: {exc}") from None
        unknown = [t for t in self.types if t not in BY_NAME]
        if unknown:
            raise ValueError(f"types: not catalogue message types: {', '.join(unknown)}")
        if self.catch_up_from and not re.fullmatch(r"[a-z][a-z0-9_-]{0,31}", self.catch_up_from):
            raise ValueError(f"catch_up_from must be an operator id, got {self.catch_up_from!r}")
        if not self.catch_up_period_s > 0:
            raise ValueError(f"catch_up_period_s must be > 0 s, got {self.catch_up_period_s}")
        if not 1 <= self.catch_up_limit <= catchup.MAX_LIMIT:
            raise ValueError(f"catch_up_limit must be in 1..{catchup.MAX_LIMIT}, "
                             f"got {self.catch_up_limit}")
        if not self.catch_up_timeout_s > 0:
            raise ValueError(f"catch_up_timeout_s must be > 0 s, got {self.catch_up_timeout_s}")


class Recorder(Operator):
    Params = RecorderParams
    inputs = {"all": Input("**", AnyMessage, with_key=True)}
    outputs = {}
    queryables = {"store": Queryable("store/**")}

    @classmethod
    def inputs_for(cls, params: RecorderParams) -> dict[str, Input]:
        # One subscription per include pattern unless one takes everything: keys
        # the recorder would not keep then never reach its process (nor cross a
        # link to it). Overlapping patterns deliver a message twice; its uid
        # keeps it once in the store.
        if "**" in params.include:
            return cls.inputs
        return {("all" if i == 0 else f"all_{i}"): Input(p, AnyMessage, with_key=True,
                                                         handler="all")
                for i, p in enumerate(params.include)}

    @classmethod
    def mission_files(cls, params: RecorderParams) -> list[str]:
        return [params.path]

    def start(self):
        p = self.params
        self.keep = KeyFilter([keys.resolve(self.boat, k) for k in p.include],
                              [keys.resolve(self.boat, k) for k in p.exclude])
        self.keep_types = frozenset(BY_NAME[t] for t in p.types)
        self.counts: Counter = Counter()
        self.skipped = 0
        path = Path(p.path)
        flush_s, max_rows = ((p.lockstep_flush_s, p.lockstep_max_rows) if self.clock_driven
                             else (p.flush_s, p.max_rows))
        self.writer = StoreWriter(
            path, flush_s=flush_s, max_rows=max_rows,
            mission={"name": p.mission or path.stem, "seed": self.seed,
                     "started_t": self.now(), "boat": self.boat},
            threaded=not self.clock_driven)
        self.log.info("recorder: %s (flush %.2f s / %d rows)", path, flush_s, max_rows)
        self.served = 0  # rows sent to catch-up queries
        self.fetched = Counter()  # catch-up: rows, put, skipped, bad, fetches, failures
        self.catch_up_id = 0  # last row id of the serving store ingested
        if p.catch_up_from:
            if p.catch_up_from == self.name:
                raise ValueError("catch_up_from names this recorder itself")
            self.background(self._catch_up_loop, "catch-up")

    def on_query_store(self, key: str, params: dict) -> list:
        p = self.params
        want = keys.resolve(self.boat, f"store/{self.name}/messages")
        if not p.serve or key != want:
            return []  # another recorder's store, or not serving
        try:
            since_id, limit = catchup.parse_request(params)
        except ValueError as exc:
            self.log.warning("recorder: bad catch-up query %s: %s", params, exc)
            return []
        batch = catchup.read_batch(p.path, since_id, limit)
        self.served += len(batch.rows)
        return [(want, catchup.encode_batch(batch))]

    def _catch_up_loop(self) -> None:
        while not self.stopping:
            if not self._fetch(self.params.catch_up_timeout_s):
                self._wait_wall(self.params.catch_up_period_s)

    def _fetch(self, timeout_s: float) -> bool:
        """Ask for the rows after the cursor and store them; True when more are waiting."""
        p = self.params
        try:
            replies = self.query(f"store/{p.catch_up_from}/messages",
                                 {"since_id": self.catch_up_id, "limit": p.catch_up_limit},
                                 timeout_s=timeout_s)
        except Exception as exc:  # the session is closing, or the link is down
            self.fetched["failures"] += 1
            self.log.debug("recorder: catch-up query failed: %s", exc)
            replies = []
        self.fetched["fetches"] += 1
        for _, payload in replies[:1]:
            try:
                batch = catchup.decode_batch(payload)
            except Exception:
                self.fetched["failures"] += 1
                return False
            with self.lock:
                done = catchup.ingest_batch(batch, self._put, self.keep)
            for k in ("rows", "put", "skipped", "bad"):
                self.fetched[k] += getattr(done, k)
            self.catch_up_id = max(self.catch_up_id, done.next_since_id)
            return batch.more and bool(batch.rows)
        return False

    def _drain(self) -> None:
        """Fetch until the serving store has nothing newer, within one fetch timeout in all.

        At the end of a mission the serving recorder keeps storing until its
        own process stops; this last pass takes what it stored since the
        previous periodic fetch.
        """
        end = time.monotonic() + self.params.catch_up_timeout_s
        while (left := end - time.monotonic()) > 0 and self._fetch(left):
            pass

    def _wait_wall(self, dt_s: float) -> None:
        # Wall time, not mission time: the mission clock may stall when the
        # link to the simulator is cut, which is exactly when catch-up matters.
        end = time.monotonic() + dt_s
        while not self.stopping and time.monotonic() < end:
            time.sleep(max(0.0, min(0.1, end - time.monotonic())))

    def on_all(self, msg, key: str):
        if not self.keep(key):
            self.skipped += 1
            return
        self._put(msg, key)

    def _put(self, msg, key: str) -> None:
        if self.keep_types and type(msg) not in self.keep_types:
            self.skipped += 1
            return
        self.counts[type(msg).__name__] += 1
        self.writer.put(msg, key)

    def stop(self):
        if self.params.catch_up_from:
            self._drain()
        self.writer.close()
        w = self.writer
        summary = ", ".join(f"{k} {v}" for k, v in sorted(self.counts.items())) or "nothing"
        self.log.info("recorder: %d received, %d stored, %d duplicates, %d errors, %d skipped by "
                      "filter; by type: %s", sum(self.counts.values()), w.committed, w.duplicates,
                      w.errors, self.skipped, summary)
        if self.params.serve or self.params.catch_up_from:
            self.log.info("recorder: catch-up: %d rows served; fetched %s (cursor %d)", self.served,
                          dict(self.fetched), self.catch_up_id)
        if w.errors:
            self.log.warning("recorder: last store error: %s", w.last_error)


OPERATOR = Recorder
