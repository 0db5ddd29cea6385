"""The node's counters and statistics (a part of :class:`~oboat.runtime.Node`).

Counted per key or output: ``received``, ``dropped`` (undecodable),
``errors`` (per callback), ``sent``, ``blocked`` (puts over
``PUT_BLOCKED_S``) and ``blocked_s``; answered as JSON on the instance's
``@stats`` queryable.
"""

from __future__ import annotations

import json
import logging
import time
from collections import Counter
from typing import Any, Optional

import msgspec
import zenoh

from . import codec, keys

log = logging.getLogger("oboat.runtime")


class NodeStats:
    """Counters of one node; uses ``name``, ``boat``, ``host``, ``role``,
    ``activations``, ``session`` and ``_declared`` of the Node."""

    def _init_stats(self) -> None:
        self.received: Counter = Counter()
        self.dropped: Counter = Counter()
        self.errors: Counter = Counter()
        self.sent: Counter = Counter()
        self.blocked: Counter = Counter()  # puts that took over PUT_BLOCKED_S, per output
        self.blocked_s = 0.0  # wall seconds those puts took
        self._drop_log_at: dict[str, float] = {}

    def _declare_stats(self) -> None:
        self._declared.append(self.session.declare_queryable(
            keys.op_service(self.boat, self.name, self.host, "stats"), self._on_stats_query))

    def _decode_or_drop(self, sample: zenoh.Sample, type_: type) -> Optional[Any]:
        """The sample's message, or None when undecodable (counted in ``dropped``, logged)."""
        try:
            return codec.decode(sample.payload.to_bytes(), type_)
        except (msgspec.DecodeError, msgspec.ValidationError) as exc:
            self.dropped[str(sample.key_expr)] += 1
            self._log_drop(str(sample.key_expr), exc)
            return None

    def _log_drop(self, key: str, exc: Exception) -> None:
        # One line per key per second at most: a flood of garbage must not flood the log.
        now = time.monotonic()
        if now - self._drop_log_at.get(key, -1e9) >= 1.0:
            self._drop_log_at[key] = now
            log.warning("%s: dropped undecodable message on %s (%d so far): %s",
                        self.name, key, self.dropped[key], exc)

    def stats(self) -> dict:
        return {
            "operator": self.name, "boat": self.boat, "host": self.host, "role": self.role,
            "activations": self.activations, "received": dict(self.received),
            "dropped": dict(self.dropped), "errors": dict(self.errors), "sent": dict(self.sent),
            "blocked": dict(self.blocked), "blocked_s": round(self.blocked_s, 3),
        }

    def _on_stats_query(self, query: zenoh.Query) -> None:
        query.reply(query.key_expr, json.dumps(self.stats()))
