"""Active/standby placement of a node (a part of :class:`~oboat.runtime.Node`).

The instances of an operator announce themselves by liveliness token; the
first live host in ``preference`` (the placement, or the target of a
``migrate`` command first) is active, the others stand by. The node's
``_activate`` and ``_deactivate`` carry out what the election decides.
"""

from __future__ import annotations

import logging
import threading
import time
from typing import Optional

import msgspec
import zenoh

from . import codec, keys
from .messages import MissionCommand

log = logging.getLogger("oboat.runtime")

#: How long a lower-priority instance waits before its first election, so
#: that a higher-priority instance starting at the same time is seen first.
ELECTION_GRACE_S = 5.0


class NodeElection:
    """Liveliness (``_alive``: the hosts seen), migration commands and the
    election; uses ``_lock``, ``_stop``, ``role`` and ``_op`` of the Node."""

    def _init_election(self) -> None:
        self.preference = list(self.placement)
        self._alive: set[str] = set()
        self._token = None  # this instance's liveliness token, once announced

    def _declare_election(self) -> None:
        """The migration commands' subscriber (boat nodes only)."""
        # Migration commands are the runtime's business, not the operator's.
        if self.boat != "*":
            self._declared.append(
                self.session.declare_subscriber(keys.cmd(self.boat, "mission"), self._on_mission))

    def _announce(self) -> None:
        """Declare this instance alive, listen to the others, and hold the first election."""
        s = self.session
        self._token = s.liveliness().declare_token(keys.op_token(self.boat, self.name, self.host))
        self._declared.append(s.liveliness().declare_subscriber(
            f"{keys.ROOT}/{self.boat}/op/{self.name}/*", self._on_liveliness, history=True))
        with self._lock:
            self._alive.add(self.host)

    def _first_election(self) -> None:
        if len(self.placement) == 1:
            self._elect()
        else:
            self._fetch_snapshot()
            grace = 0.0 if self.placement[0] == self.host else ELECTION_GRACE_S
            t = threading.Timer(grace, self._elect)
            t.daemon = True
            t.start()

    def _on_mission(self, sample: zenoh.Sample) -> None:
        try:
            cmd = codec.decode(sample.payload.to_bytes(), MissionCommand)
        except (msgspec.DecodeError, msgspec.ValidationError):
            return  # counted by the operators that take cmd/mission as input
        if cmd.action != "migrate" or cmd.operator != self.name:
            return
        if cmd.to_host not in self.placement:
            log.warning("%s: migrate to %r refused: not in placement %s",
                        self.name, cmd.to_host, self.placement)
            return
        log.info("%s@%s: migrate to %s", self.name, self.host, cmd.to_host)
        with self._lock:
            self.preference = [cmd.to_host] + [h for h in self.placement if h != cmd.to_host]
        # The target waits for the old active's final snapshot (sent when it steps down).
        self._elect(snapshot_after=time.monotonic() if cmd.to_host == self.host else None)

    def _on_liveliness(self, sample: zenoh.Sample) -> None:
        try:
            _, _, host = keys.parse_op_token(str(sample.key_expr))
        except ValueError:
            return
        with self._lock:
            if sample.kind == zenoh.SampleKind.PUT:
                self._alive.add(host)
            elif host != self.host:
                self._alive.discard(host)
        if self.role != "starting":
            self._elect()

    def _elect(self, snapshot_after: Optional[float] = None) -> None:
        if self._stop.is_set() or self.start_error is not None:
            return  # a failed start is final for this process
        with self._lock:
            alive = [h for h in self.preference if h in self._alive]
            want_active = bool(alive) and alive[0] == self.host
            if want_active and self._op is None:
                self._activate(snapshot_after)
            elif not want_active and self._op is not None:
                self._deactivate()
            elif not want_active and self.role == "starting":
                self.role = "standby"
                log.info("%s@%s: standby (active on %s)", self.name, self.host, alive[0] if alive else "?")
