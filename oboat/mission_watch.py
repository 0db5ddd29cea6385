"""The launcher's view of the mission: when it is done, and a summary.

It listens to every boat's ``state/mission`` and ends ``oboat run`` once each
boat of the hosts being run reports ``done``.
"""

from __future__ import annotations

import threading
from typing import Optional

from . import codec
from .dataflow import Dataflow
from .messages import MissionStatus


class MissionWatch:
    def __init__(self, flow: Dataflow, hosts: Optional[list[str]] = None):
        self.flow = flow
        names = hosts or list(flow.hosts)
        self.boats = sorted({flow.hosts[h].boat for h in names if flow.hosts[h].boat}) or flow.boats()
        self.status: dict[str, MissionStatus] = {}
        self._session = None
        self._lock = threading.Lock()

    def _open(self, launcher) -> None:
        import zenoh

        from .session import client_config

        host = next(iter(launcher.routers), None) or launcher.hosts[0]
        self._session = zenoh.open(client_config(self.flow, host, launcher.endpoints.get(host)))
        self._sub = self._session.declare_subscriber("oboat/*/state/mission", self._on_status)

    def _on_status(self, sample) -> None:
        try:
            st = codec.decode(sample.payload.to_bytes(), MissionStatus)
        except Exception:
            return
        with self._lock:
            self.status[st.boat] = st

    def done(self, launcher) -> bool:
        if self._session is None:
            self._open(launcher)
        with self._lock:
            return bool(self.boats) and all(
                b in self.status and self.status[b].state == "done" for b in self.boats)

    def close(self) -> None:
        if self._session is not None:
            self._session.close()
            self._session = None

    def print_summary(self) -> None:
        for b in self.boats:
            st = self.status.get(b)
            print(f"boat {b}: " + (f"stage {st.stage} {st.state} {st.detail}" if st else "no mission status"))
