"""``oboat run``: embedded routers, operator processes, supervision, shutdown.

Each operator instance is its own OS process (``python -m oboat.worker``),
started with ``subprocess`` (fork + exec: nothing runs between them, so no
Zenoh state is forked). The launcher forwards their logs with a prefix,
restarts a crashed one with exponential back-off up to its limit, and on
Ctrl-C/SIGTERM stops them all (SIGTERM, then SIGKILL after a grace period).
Workers also ask the kernel to SIGTERM them if the launcher dies.
"""

from __future__ import annotations

import logging
import os
import signal
import subprocess
import sys
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable, Optional

from . import dataflow as df
from . import worker
from .worker import CANNOT_START, EXIT_CONFIG

log = logging.getLogger("oboat.launcher")


class LaunchError(ValueError):
    """The launcher cannot start the mission (a router that cannot listen)."""

#: Back-off before restart k (s): BACKOFF_S * 2**k, capped.
BACKOFF_S = 0.5
BACKOFF_MAX_S = 8.0
#: A process that ran this long resets its restart count.
STABLE_S = 30.0
#: SIGTERM grace before SIGKILL at shutdown.
STOP_GRACE_S = 1.5
#: Thread-pool sizes of the numeric libraries, set to 1 in the workers' environment if unset.
BLAS_THREAD_VARS = ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS")
#: Zenoh's thread pools in an operator process (``ZENOH_RUNTIME``, set by the
#: launcher unless the user set it): the receive, accept and network tasks run
#: on the application pool, so a message reaches its Python callback without
#: a hand-off between pools. The transmit pool stays apart, so a callback that
#: waits (for the operator's lock) never holds up the process's own puts.
#: Receiving a 5 Hz-like stream cost about a quarter less CPU per message
#: (docs/runtime.md, "Zenoh's thread pools"). Not in the launcher's own
#: routers: in the one run with them there, the netns e2e test's boat stalled
#: for seconds when its link to the shore was cut.
WORKER_ZENOH_RUNTIME = "(rx: (handover: app), acc: (handover: app), net: (handover: app))"


@dataclass
class Child:
    operator: str
    host: str
    argv: list[str]
    max_restarts: int
    proc: Optional[subprocess.Popen] = None
    restarts: int = 0
    started_at: float = 0.0
    next_start: float = 0.0
    gave_up: bool = False
    threads: list = field(default_factory=list)
    #: Publishes nothing (a recorder, the viewer): stopped after the others.
    sink: bool = False
    #: The worker's "cannot start:" line, the reason of a configuration error.
    cannot_start: str = ""

    @property
    def label(self) -> str:
        return f"{self.operator}@{self.host}"


class Launcher:
    """Run a dataflow's operators for some hosts of it.

    Parameters
    ----------
    flow : Dataflow
    hosts : list of str, optional
        The hosts to run (all when None).
    out : callable
        Where forwarded log lines go (``print`` by default).
    """

    def __init__(self, flow: df.Dataflow, hosts: Optional[list[str]] = None,
                 out: Callable[[str], None] = print, env: Optional[dict] = None):
        self.flow = flow
        self.hosts = list(flow.hosts) if hosts is None else list(hosts)
        self.pairs = df.placement(flow, self.hosts)
        self.out = out
        self.env = dict(os.environ if env is None else env)
        self.routers: dict[str, object] = {}
        #: Where operators of a listening host connect (its router's bound endpoints).
        self.endpoints: dict[str, list[str]] = {}
        self.children: list[Child] = []
        self._stop = threading.Event()
        self._out_lock = threading.Lock()
        self.events: list[str] = []
        #: Why the mission cannot go on (an operator's configuration error); set once.
        self.fatal: str = ""

    # ----------------------------------------------------------------- start
    def start(self) -> "Launcher":
        from .session import loopback_endpoint, router_config, router_locators
        import zenoh

        connect_override = self.endpoints
        for h in self.hosts:
            host = self.flow.hosts[h]
            if host.listen:
                try:
                    session = zenoh.open(router_config(self.flow, h))
                except zenoh.ZError as exc:
                    self.stop()
                    raise LaunchError(f"the router of host {h} cannot listen on "
                                      f"{', '.join(host.listen)}: {exc}") from None
                self.routers[h] = session
                locs = router_locators(session)
                connect_override[h] = [loopback_endpoint(e) for e in locs] or None
                self.say(f"router {h} listening on {', '.join(locs)}")
        # A host that joins a router running here (declared on port 0, say)
        # connects to where that router is actually bound.
        bound = {}
        for h in self.routers:
            for declared in self.flow.hosts[h].listen:
                bound[loopback_endpoint(declared)] = self.endpoints[h]
        for h in self.hosts:
            host = self.flow.hosts[h]
            if not host.listen and any(loopback_endpoint(e) in bound for e in host.connect):
                self.endpoints[h] = [ep for e in host.connect
                                     for ep in bound.get(loopback_endpoint(e), [e])]
        src = str(Path(self.flow.source).resolve())
        for op, h in self.pairs:
            argv = worker.command_line(src, op, h, connect_override.get(h) or ())
            sink = not df.operator_class(self.flow, op).outputs
            self.children.append(Child(op, h, argv, self.flow.operators[op].max_restarts, sink=sink))
        for c in self.children:
            self._spawn(c)
        self._monitor = threading.Thread(target=self._supervise, name="supervisor", daemon=True)
        self._monitor.start()
        return self

    def _spawn(self, c: Child) -> None:
        env = dict(self.env)
        env["PYTHONUNBUFFERED"] = "1"
        # One BLAS/OpenMP thread per process unless the user says otherwise: a model
        # fit spreading over every core would starve the sensor and control processes.
        for var in BLAS_THREAD_VARS:
            env.setdefault(var, "1")
        env.setdefault("ZENOH_RUNTIME", WORKER_ZENOH_RUNTIME)
        c.proc = subprocess.Popen(
            c.argv, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL,
            env=env, text=True, bufsize=1, start_new_session=False,
        )
        c.started_at = time.monotonic()
        th = threading.Thread(target=self._forward, args=(c, c.proc), daemon=True)
        th.start()
        c.threads.append(th)

    def _forward(self, c: Child, proc: subprocess.Popen) -> None:
        for line in proc.stdout:
            line = line.rstrip()
            if f"{c.label} {CANNOT_START}" in line:
                c.cannot_start = line[line.index(c.label):]
            self.say(f"{c.label:<22}| {line}")

    def say(self, line: str) -> None:
        """Print a line among the forwarded operator logs (one writer at a time)."""
        with self._out_lock:
            try:
                self.out(line)
            except BrokenPipeError:
                # `oboat run | head`: the reader left. The mission goes on to its end
                # (its store and report are what matter); what it prints goes nowhere.
                devnull = os.open(os.devnull, os.O_WRONLY)
                os.dup2(devnull, sys.stdout.fileno())
                os.close(devnull)

    def _event(self, text: str) -> None:
        self.events.append(text)
        self.say(f"{'launcher':<22}| {text}")

    # ------------------------------------------------------------- supervise
    def _supervise(self) -> None:
        while not self._stop.wait(0.1):
            now = time.monotonic()
            for c in self.children:
                if c.gave_up or c.proc is None:
                    if c.proc is None and not c.gave_up and now >= c.next_start:
                        self._spawn(c)
                    continue
                code = c.proc.poll()
                if code is None:
                    if now - c.started_at > STABLE_S:
                        c.restarts = 0
                    continue
                if self._stop.is_set():
                    return
                if code == EXIT_CONFIG:
                    c.gave_up = True
                    c.proc.wait()
                    for th in c.threads:  # the forwarder holds the worker's last line
                        th.join(timeout=1.0)
                    reason = c.cannot_start or f"{c.label} cannot start (bad configuration)"
                    self._event(f"{reason}: not restarted; the mission ends")
                    self.fatal = self.fatal or reason
                    continue
                if code == 0:
                    c.gave_up = True
                    self._event(f"{c.label} exited")
                    continue
                if c.restarts >= c.max_restarts:
                    c.gave_up = True
                    self._event(f"{c.label} died (exit code {code}); gave up after {c.restarts} restarts")
                    continue
                delay = min(BACKOFF_S * 2 ** c.restarts, BACKOFF_MAX_S)
                c.restarts += 1
                self._event(f"{c.label} died (exit code {code}); restart {c.restarts}/"
                            f"{c.max_restarts} in {delay:.1f} s")
                c.proc = None
                c.next_start = now + delay

    def pids(self) -> list[int]:
        return [c.proc.pid for c in self.children if c.proc is not None and c.proc.poll() is None]

    # ------------------------------------------------------------------ stop
    @staticmethod
    def _terminate(procs: list) -> None:
        """SIGTERM ``procs``, then SIGKILL those still running after the grace period."""
        for p in procs:
            if p.poll() is None:
                try:
                    p.send_signal(signal.SIGTERM)
                except ProcessLookupError:
                    pass
        deadline = time.monotonic() + STOP_GRACE_S
        for p in procs:
            try:
                p.wait(timeout=max(0.0, deadline - time.monotonic()))
            except subprocess.TimeoutExpired:
                p.kill()
                p.wait()

    def stop(self) -> None:
        """Stop every operator process (SIGTERM, then SIGKILL) and the routers."""
        if self._stop.is_set():
            return
        self._stop.set()
        # Sinks last: a recorder still stores what the drivers publish as they stop.
        for sinks in (False, True):
            self._terminate([c.proc for c in self.children if c.proc is not None and c.sink == sinks])
        for c in self.children:
            for th in c.threads:
                th.join(timeout=0.2)
        for session in self.routers.values():
            session.close()
        self.routers.clear()


#: ``oboat run``'s exit code when the mission hit its ``timeout_s``.
EXIT_TIMEOUT = 2
#: ... when every operator had ended and some had died (given up after their restarts).
EXIT_OPERATORS_DIED = 1
#: Wall seconds a mission needs around its operators' own limits: the processes
#: and routers starting, and the last model fit after the route.
STARTUP_ALLOWANCE_S = 60.0
#: The limit of a mission whose operators give none (a field mission, no simulator): 6 h.
DEFAULT_TIMEOUT_S = 6 * 3600.0


def mission_timeout_s(flow: df.Dataflow) -> float:
    """The wall-clock limit of ``oboat run`` (s; 0 = none).

    ``mission.timeout_s`` when the dataflow gives one; otherwise the
    longest of the operators' ``wall_limit_s`` (the simulator's: its
    battery drained by the hull's hotel load alone, at its speedup) plus
    ``final_wait_s`` and ``STARTUP_ALLOWANCE_S``; ``DEFAULT_TIMEOUT_S`` when
    no operator gives one. See docs/dataflow.md.
    """
    if flow.mission.timeout_s is not None:
        return flow.mission.timeout_s
    limits = []
    for name in flow.operators:
        cls = df.operator_class(flow, name)
        limit = cls.wall_limit_s(df.operator_params(flow, name, cls), flow.mission.context())
        if limit is not None:
            limits.append(limit)
    if not limits:
        return DEFAULT_TIMEOUT_S
    return max(limits) + flow.mission.final_wait_s + STARTUP_ALLOWANCE_S


def run(flow: df.Dataflow, hosts: Optional[list[str]] = None,
        until: Optional[Callable[["Launcher"], bool]] = None, timeout_s: float = 0.0,
        reasons: Optional[list[str]] = None) -> int:
    """Run until Ctrl-C/SIGTERM, ``until(launcher)`` is true, the timeout, or a
    configuration error; return an exit code.

    Exit codes: 0; ``EXIT_CONFIG`` when an operator's configuration ended the
    mission; ``EXIT_TIMEOUT``; ``EXIT_OPERATORS_DIED`` when every operator
    ended and some had died. ``reasons`` (a list) receives why the mission
    ended early, one line each, for the summary.
    """
    stopping = []
    reason = {"code": 0}
    reasons = [] if reasons is None else reasons

    def on_signal(signum, frame):
        # No lock here (Event.set takes one): a second signal that lands while the
        # first handler holds it would deadlock the main thread. ``timeout`` and a
        # double Ctrl-C both send two.
        stopping.append(signum)

    old = {s: signal.signal(s, on_signal) for s in (signal.SIGINT, signal.SIGTERM)}
    launcher = Launcher(flow, hosts)
    try:
        launcher.start()
        t0 = time.monotonic()
        while True:
            time.sleep(0.2)
            if stopping:
                break
            if launcher.fatal:
                reasons.append(launcher.fatal)
                reason["code"] = EXIT_CONFIG
                break
            if until is not None and until(launcher):
                break
            if timeout_s and time.monotonic() - t0 > timeout_s:
                launcher._event(f"timeout after {timeout_s:.0f} s")
                reasons.append(f"timeout after {timeout_s:.0f} s of wall time (mission.timeout_s)")
                reason["code"] = EXIT_TIMEOUT
                break
            if launcher.children and all(c.gave_up for c in launcher.children):
                launcher._event("every operator has ended")
                died = [e for e in launcher.events if "gave up after" in e]
                if died:
                    reasons.extend(died)
                    reason["code"] = EXIT_OPERATORS_DIED
                break
    finally:
        launcher.stop()
        for s, h in old.items():
            signal.signal(s, h)
    return reason["code"]
