"""State snapshots of a node (a part of :class:`~oboat.runtime.Node`).

Every instance listens to its operator's snapshots: it keeps the newest
(restored on activation) and, when active, hands each to the operator's
``merge``. A standby starting late asks the live instances for theirs.
"""

from __future__ import annotations

import logging
import threading
import time
from typing import Any, Optional

import msgspec
import zenoh

from . import codec, keys
from .messages import Snapshot

log = logging.getLogger("oboat.runtime")


class NodeSnapshots:
    """The snapshot publisher, subscriber and queryable; ``_latest_snapshot``
    (and when it arrived) is what the activation restores."""

    def _init_snapshots(self) -> None:
        self._latest_snapshot: Optional[Snapshot] = None
        self._snapshot_arrival = -1.0
        self._snapshot_seq = 0
        self._snapshot_cv = threading.Condition()

    def _declare_snapshots(self) -> None:
        s = self.session
        self._snapshot_pub = s.declare_publisher(
            keys.snapshot(self.boat, self.name), encoding=zenoh.Encoding(codec.encoding_name(Snapshot)),
            congestion_control=zenoh.CongestionControl.BLOCK,
        )
        self._declared.append(self._snapshot_pub)
        self._declared.append(s.declare_subscriber(keys.snapshot(self.boat, self.name), self._on_snapshot))
        self._declared.append(s.declare_queryable(
            keys.op_service(self.boat, self.name, self.host, "snapshot"), self._on_snapshot_query))

    def _on_snapshot(self, sample: zenoh.Sample) -> None:
        snap = self._decode_or_drop(sample, Snapshot)
        if snap is None or snap.host == self.host:
            return
        with self._snapshot_cv:
            cur = self._latest_snapshot
            if cur is None or (snap.t, snap.seq) >= (cur.t, cur.seq) or snap.host != cur.host:
                self._latest_snapshot = snap
                self._snapshot_arrival = time.monotonic()
            self._snapshot_cv.notify_all()
        self._dispatch(self._merge_snapshot, snap)

    def _merge_snapshot(self, snap: Snapshot) -> None:
        """Hand another instance's state to the active operator's ``merge``."""
        op = self._op
        if op is not None and self.cls.State is not None:
            try:
                state = codec.decode(snap.state, self.cls.State)
            except (msgspec.DecodeError, msgspec.ValidationError) as exc:
                log.error("%s: snapshot from %s unusable: %s", self.name, snap.host, exc)
                return
            with op.lock:
                if self._op is not op:
                    return
                try:
                    op.merge(state)
                except Exception:
                    self.errors["merge"] += 1
                    log.exception("%s: error merging the snapshot from %s", self.name, snap.host)
                    return
            log.info("%s@%s: merged snapshot %d from %s", self.name, self.host, snap.seq, snap.host)

    def _on_snapshot_query(self, query: zenoh.Query) -> None:
        self._dispatch(self._answer_snapshot_query, query)

    def _answer_snapshot_query(self, query: zenoh.Query) -> None:
        op = self._op
        if op is None or self.cls.State is None:
            return
        with op.lock:
            state = op.snapshot()
        snap = self._make_snapshot(state)
        query.reply(query.key_expr, codec.encode(snap))

    def _fetch_snapshot(self) -> None:
        """Ask the live instances for their state (a standby starting late)."""
        if self.cls.State is None:
            return
        try:
            replies = self.session.get(
                f"{keys.ROOT}/{self.boat}/op/{self.name}/*/@snapshot", timeout=1.0)
            for reply in replies:
                if reply.ok is not None:
                    self._on_snapshot(reply.ok)
        except zenoh.ZError as exc:  # session closing
            log.debug("snapshot fetch failed: %s", exc)

    def _make_snapshot(self, state: Any) -> Snapshot:
        self._snapshot_seq += 1
        return Snapshot(boat=self.boat, t=self.clock.now(), operator=self.name, host=self.host,
                        seq=self._snapshot_seq, state=codec.encode(state) if not isinstance(state, bytes) else state)

    def save_state(self, state: Any) -> None:
        if state is None:
            return
        self._snapshot_pub.put(codec.encode(self._make_snapshot(state)))
