"""Zenoh sessions and routers: configuration from the dataflow's hosts.

This module and :mod:`oboat.runtime` are where Oboat talks to Zenoh.
"""

from __future__ import annotations

import hashlib
import json
from pathlib import Path
from typing import Optional

import zenoh

from .dataflow import Dataflow, HostSpec


def _set(conf: zenoh.Config, key: str, value) -> None:
    conf.insert_json5(key, json.dumps(value))


def base_config(multicast: bool = False, lease_ms: int = 0) -> zenoh.Config:
    conf = zenoh.Config()
    _set(conf, "scouting/multicast/enabled", bool(multicast))
    # No shared memory: Zenoh would otherwise put every message over 3 KB
    # (plans, predictions, snapshots) in a 16 MB pool per sending process,
    # mapped by every receiver on the host. Our largest message is ~36 KB,
    # too small for zero-copy to matter, and the pools cost 16-32 MB of RSS
    # per operator (docs/runtime.md, "Shared memory").
    _set(conf, "transport/shared_memory/enabled", False)
    if lease_ms > 0:
        # Keep-alives at a quarter of the lease (Zenoh's ratio).
        _set(conf, "transport/link/tx/lease", int(lease_ms))
        _set(conf, "transport/link/tx/keep_alive", 4)
    return conf


def _tls(conf: zenoh.Config, host: HostSpec, base_dir: Path) -> None:
    if host.tls is None:
        return
    ca = str((base_dir / host.tls.ca).resolve())
    cert = str((base_dir / host.tls.cert).resolve())
    key = str((base_dir / host.tls.key).resolve())
    _set(conf, "transport/link/tls/root_ca_certificate", ca)
    _set(conf, "transport/link/tls/listen_certificate", cert)
    _set(conf, "transport/link/tls/listen_private_key", key)
    _set(conf, "transport/link/tls/connect_certificate", cert)
    _set(conf, "transport/link/tls/connect_private_key", key)
    _set(conf, "transport/link/tls/enable_mtls", True)
    # Hosts are addressed by IP on a boat's radio link; certificates name the host.
    _set(conf, "transport/link/tls/verify_name_on_connect", False)


def router_config(flow: Dataflow, host_name: str, listen: Optional[list[str]] = None) -> zenoh.Config:
    """The embedded router of a listening host (joins the routers in ``connect``)."""
    host = flow.hosts[host_name]
    conf = base_config(host.multicast, host.lease_ms)
    _set(conf, "mode", "router")
    _set(conf, "listen/endpoints", list(listen if listen is not None else host.listen))
    if host.connect:
        _set(conf, "connect/endpoints", list(host.connect))
    _set(conf, "adminspace/enabled", True)
    _set(conf, "id", router_zid(flow, host_name))
    others = [router_zid(flow, h) for h, spec in flow.hosts.items() if spec.listen and h != host_name]
    if others:
        # Publications block on a full queue (no loss on the host), but a put
        # forwarded to another host's router must not: while a dead radio link
        # waits for its lease to expire, blocking there would stall this
        # router for the host's own operators too (the pilot would lose its
        # heading). Across hosts the recorder's catch-up recovers what is dropped.
        _set(conf, "qos/network", [{
            "id": "inter-host-puts-drop", "zids": others, "messages": ["put"],
            "flows": ["egress"], "overwrite": {"congestion_control": "drop"}}])
    # Keep trying the other routers forever: a boat's radio link comes and goes.
    _set(conf, "connect/timeout_ms", -1)
    _set(conf, "connect/exit_on_failure", False)
    base_dir = Path(flow.source).parent if flow.source else Path(".")
    _tls(conf, host, base_dir)
    if host.users:
        from .security import apply_router_security

        apply_router_security(conf, host, flow)
    return conf


def router_zid(flow: Dataflow, host_name: str) -> str:
    """The Zenoh id of a host's router: fixed by the dataflow's name and the host's.

    Every host computes its peers' ids from the same file, so per-link rules
    (see :func:`router_config`) can name them.
    """
    digest = hashlib.sha256(f"oboat/{flow.mission.name}/{host_name}".encode()).hexdigest()[:32]
    return digest.lstrip("0")  # Zenoh refuses an id with leading zeros


def client_config(flow: Dataflow, host_name: str, connect: Optional[list[str]] = None) -> zenoh.Config:
    """An operator's session on ``host_name``: a client of its host's router.

    An operator on a listening host connects to that router (so boat-side
    operators keep talking to each other when the boat's uplink drops);
    otherwise to the routers the host connects to.
    """
    host = flow.hosts[host_name]
    conf = base_config(host.multicast, host.lease_ms)
    _set(conf, "mode", "client")
    eps = connect if connect is not None else local_endpoints(host)
    _set(conf, "connect/endpoints", eps)
    _set(conf, "connect/timeout_ms", -1)
    base_dir = Path(flow.source).parent if flow.source else Path(".")
    if host.tls is not None and any(e.startswith("tls/") for e in eps):
        _tls(conf, host, base_dir)
    if host.auth is not None:
        _set(conf, "transport/auth/usrpwd/user", host.auth.user)
        _set(conf, "transport/auth/usrpwd/password", host.auth.password)
    return conf


def local_endpoints(host: HostSpec) -> list[str]:
    """Where an operator on ``host`` connects: its own router if it has one."""
    if host.listen:
        return [loopback_endpoint(e) for e in host.listen]
    return list(host.connect)


def loopback_endpoint(endpoint: str) -> str:
    proto, _, addr = endpoint.partition("/")
    h, _, port = addr.rpartition(":")
    if h in ("0.0.0.0", "[::]"):
        h = "127.0.0.1"
    return f"{proto}/{h}:{port}"


def router_locators(session: zenoh.Session) -> list[str]:
    """The endpoints a router is actually bound to (port 0 resolved), from its admin space."""
    zid = str(session.zid())
    for reply in session.get(f"@/{zid}/router", timeout=2.0):
        if reply.ok is not None:
            return list(json.loads(reply.ok.payload.to_string()).get("locators", []))
    raise RuntimeError("router admin space did not answer")


def open_router(listen: list[str], connect: Optional[list[str]] = None,
                multicast: bool = False, conf: Optional[zenoh.Config] = None) -> zenoh.Session:
    """Open a router session in this process (``tcp/127.0.0.1:0`` picks a free port)."""
    if conf is None:
        conf = base_config(multicast)
        _set(conf, "mode", "router")
        _set(conf, "listen/endpoints", list(listen))
        if connect:
            _set(conf, "connect/endpoints", list(connect))
        _set(conf, "adminspace/enabled", True)
    return zenoh.open(conf)


def open_client(connect: list[str], multicast: bool = False, lease_ms: int = 0,
                timeout_s: Optional[float] = None) -> zenoh.Session:
    """A client session; with ``timeout_s``, ``zenoh.open`` raises ZError when no
    router of ``connect`` answers within that many seconds (a command line tool)."""
    conf = base_config(multicast, lease_ms)
    _set(conf, "mode", "client")
    _set(conf, "connect/endpoints", list(connect))
    if timeout_s is not None:
        _set(conf, "connect/timeout_ms", int(timeout_s * 1000))
        _set(conf, "connect/exit_on_failure", True)
    return zenoh.open(conf)
