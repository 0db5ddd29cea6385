"""The Zenoh binding of an operator: subscribers, publishers, timers,
liveliness, active/standby placement, state snapshots and statistics.

One :class:`Node` runs one operator instance on one Zenoh session.
"""

from __future__ import annotations

import heapq
import json
import logging
import queue
import threading
import time
from collections import Counter
from typing import Any, Callable, Optional

import msgspec
import zenoh

from . import codec, keys
from .clock import SimClock, UtcClock
from .messages import ClockHold, ClockTick, MissionCommand, Snapshot
from .operator import Binding, Job, MissionContext, Operator

log = logging.getLogger("oboat.runtime")

#: How long a lower-priority instance waits before its first election, so
#: that a higher-priority instance starting at the same time is seen first.
ELECTION_GRACE_S = 5.0
#: How long a new active instance waits for the old one's final snapshot.
HANDOVER_WAIT_S = 2.0
#: A put that takes longer than this (wall s) is counted and logged as
#: blocked: a reliable (BLOCK) subscriber downstream is not reading.
PUT_BLOCKED_S = 0.25
#: A declared job still running after this (wall s) holds the simulator's
#: clock at 1x until it ends (``Operator.job``); shorter ones never do, so the
#: planner's many quick steps do not make the world change pace.
HOLD_AFTER_S = 0.05


class Node(Binding):
    """Run ``cls`` on ``session``.

    Parameters
    ----------
    session : zenoh.Session
    cls : Operator subclass
    name, boat, host : str
        Operator id, the boat it serves, the host it runs on.
    params : Params instance, or a dict to decode
    seed : int
    clock : UtcClock | SimClock
    placement : list of str
        Hosts the operator is placed on, in preference order; ``[host]`` when
        it runs in one place.
    """

    def __init__(self, session: zenoh.Session, cls: type[Operator], *, name: str, boat: str,
                 host: str, params: Any = None, seed: int = 0,
                 clock: Optional[Any] = None, placement: Optional[list[str]] = None,
                 mission: Optional[MissionContext] = None):
        cls.check_declarations()
        keys.check_id(name, "operator id")
        keys.check_boat(boat)
        keys.check_id(host, "host name")
        self.session = session
        self.cls = cls
        self.name, self.boat, self.host = name, boat, host
        self.params = params if isinstance(params, cls.Params) else cls.decode_params(params)
        self.seed = seed
        self.mission = mission if mission is not None else MissionContext(seed=seed)
        self.clock = clock or UtcClock()
        self.placement = list(placement or [host])
        if host not in self.placement:
            raise ValueError(f"host {host!r} not in placement {self.placement}")
        self.preference = list(self.placement)

        self.received: Counter = Counter()
        self.dropped: Counter = Counter()
        self.errors: Counter = Counter()
        self.sent: Counter = Counter()
        self.blocked: Counter = Counter()  # puts that took over PUT_BLOCKED_S, per output
        self.blocked_s = 0.0  # wall seconds those puts took
        self.role = "starting"
        self.activations = 0
        #: The exception of a failed ``Operator.start()``; the node then stays "failed".
        self.start_error: Optional[BaseException] = None
        #: Whether the last activation took over from another host (it had stood by).
        self.start_was_takeover = False

        self._stop = threading.Event()
        self._lock = threading.RLock()  # guards role changes; op.lock guards callbacks
        self._op: Optional[Operator] = None
        self._declared: list[Any] = []
        #: Inputs without history: (key, callback), subscribed while active (``_live``).
        self._live_inputs: list[tuple[str, Callable]] = []
        self._live: list[Any] = []
        self._publishers: dict[str, tuple[Any, tuple[type, ...], Any]] = {}
        self._threads: list[threading.Thread] = []
        self._alive: set[str] = set()
        self._latest_snapshot: Optional[Snapshot] = None
        self._snapshot_arrival = -1.0
        self._instance: Optional[_Instance] = None
        self._snapshot_seq = 0
        self._snapshot_cv = threading.Condition()
        self._timer_wake = threading.Event()
        self._drop_log_at: dict[str, float] = {}
        #: History inputs heard while not active: the newest message per (input, key).
        self._held: dict[tuple[str, str], Any] = {}
        self._held_lock = threading.Lock()
        #: Work for the operator's own thread (``Operator.own_thread``): (function, args).
        self._inbox: Optional[queue.SimpleQueue] = queue.SimpleQueue() if cls.own_thread else None
        self._hold_pub = None

    # ------------------------------------------------------------------ start
    def start(self) -> "Node":
        s = self.session
        for oname, out in self.cls.outputs.items():
            if out.per_boat:
                keys.check_suffix(out.key)  # declared on first use, one per boat
            else:
                self._publishers[oname] = self._declare_output(keys.resolve(self.boat, out.key), out)

        self._inputs = self.cls.inputs_for(self.params)
        for iname, inp in self._inputs.items():
            key = keys.resolve(self.boat, inp.key)
            if inp.history:
                import zenoh.ext as zext

                self._declared.append(zext.declare_advanced_subscriber(
                    s, key, self._input_callback(iname, inp),
                    history=zext.HistoryConfig(detect_late_publishers=True),
                    recovery=zext.RecoveryConfig(heartbeat=True), subscriber_detection=True))
            else:
                # Declared while active only: a standby drops these anyway, and
                # each would still wake its process (a boat's standbys took the
                # 5 Hz GPS, the sonar and the NavStates for nothing).
                self._live_inputs.append((key, self._input_callback(iname, inp)))

        for qname, q in self.cls.queryables.items():
            self._declared.append(s.declare_queryable(
                keys.resolve(self.boat, q.key), self._query_callback(qname)))

        if isinstance(self.clock, SimClock):
            self._declared.append(s.declare_subscriber("oboat/*/sim/clock", self._on_clock))
        # Migration commands are the runtime's business, not the operator's.
        self._declared.append(
            s.declare_subscriber(keys.cmd(self.boat, "mission"), self._on_mission)
            if self.boat != "*" else None
        )
        self._declared = [d for d in self._declared if d is not None]
        self._snapshot_pub = s.declare_publisher(
            keys.snapshot(self.boat, self.name), encoding=zenoh.Encoding(codec.encoding_name(Snapshot)),
            congestion_control=zenoh.CongestionControl.BLOCK,
        )
        self._declared.append(self._snapshot_pub)
        self._declared.append(s.declare_subscriber(keys.snapshot(self.boat, self.name), self._on_snapshot))
        self._declared.append(s.declare_queryable(
            keys.op_service(self.boat, self.name, self.host, "stats"), self._on_stats_query))
        self._declared.append(s.declare_queryable(
            keys.op_service(self.boat, self.name, self.host, "snapshot"), self._on_snapshot_query))

        self._token = s.liveliness().declare_token(keys.op_token(self.boat, self.name, self.host))
        self._declared.append(s.liveliness().declare_subscriber(
            f"{keys.ROOT}/{self.boat}/op/{self.name}/*", self._on_liveliness, history=True))
        with self._lock:
            self._alive.add(self.host)

        th = threading.Thread(target=self._timer_loop, name=f"{self.name}-timers", daemon=True)
        th.start()
        self._threads.append(th)
        if self._inbox is not None:
            th = threading.Thread(target=self._inbox_loop, name=f"{self.name}-inbox", daemon=True)
            th.start()
            self._threads.append(th)

        if len(self.placement) == 1:
            self._elect()
        else:
            self._fetch_snapshot()
            grace = 0.0 if self.placement[0] == self.host else ELECTION_GRACE_S
            t = threading.Timer(grace, self._elect)
            t.daemon = True
            t.start()
        return self

    def _declare_output(self, key: str, out) -> tuple[Any, tuple[type, ...], Any]:
        s = self.session
        types = out.types
        enc = zenoh.Encoding(codec.encoding_name(types[0])) if len(types) == 1 else None
        if out.history > 0:
            import zenoh.ext as zext

            pub = zext.declare_advanced_publisher(
                s, key, encoding=enc,
                cache=zext.CacheConfig(max_samples=out.history),
                sample_miss_detection=zext.MissDetectionConfig(heartbeat=0.5),
                publisher_detection=True,
            )
        else:
            pub = s.declare_publisher(
                key, encoding=enc, congestion_control=zenoh.CongestionControl.BLOCK,
                reliability=zenoh.Reliability.RELIABLE,
            )
        self._declared.append(pub)
        per_type = {t: zenoh.Encoding(codec.encoding_name(t)) for t in types} if enc is None else None
        return pub, types, per_type

    # -------------------------------------------------------------- callbacks
    def _input_callback(self, iname: str, inp: Any) -> Callable:
        dec = codec.decoder(inp.type)

        def callback(sample: zenoh.Sample) -> None:
            if self._op is None and not inp.history:
                return  # standby: the active instance serves this input
            key = str(sample.key_expr)
            try:
                msg = dec.decode(sample.payload.to_bytes())
            except (msgspec.DecodeError, msgspec.ValidationError) as exc:
                self.dropped[key] += 1
                self._log_drop(key, exc)
                return
            self.received[key] += 1
            self._dispatch(self._take_input, iname, key, msg)

        return callback

    def _take_input(self, iname: str, key: str, msg: Any) -> None:
        op = self._op
        if op is None:
            self._hold(iname, key, msg)
            return
        with op.lock:
            if self._op is not op:
                self._hold(iname, key, msg)
                return
            self._deliver(op, iname, key, msg)

    def _dispatch(self, fn: Callable, *args) -> None:
        """Run ``fn(*args)`` now, or on the operator's own thread (``Operator.own_thread``)."""
        if self._inbox is None:
            fn(*args)
        else:
            self._inbox.put((fn, args))

    def _inbox_loop(self) -> None:
        """The operator's own thread: inputs, merges and queries in arrival order."""
        while not self._stop.is_set():
            try:
                fn, args = self._inbox.get(timeout=0.2)
            except queue.Empty:
                continue
            try:
                fn(*args)
            except Exception:  # the thread must outlive one bad message
                self.errors[fn.__name__] += 1
                log.exception("%s: error in %s", self.name, fn.__name__)

    def _hold(self, iname: str, key: str, msg: Any) -> None:
        with self._held_lock:
            held = self._held.get((iname, key))
            if held is None or getattr(msg, "t", 0.0) >= getattr(held, "t", 0.0):
                self._held[(iname, key)] = msg

    def _deliver(self, op: Operator, iname: str, key: str, msg: Any) -> None:
        inp = self._inputs[iname]
        handler_name = f"on_{inp.handler or iname}"
        try:
            if inp.with_key:
                getattr(op, handler_name)(msg, key)
            else:
                getattr(op, handler_name)(msg)
        except Exception:
            self.errors[handler_name] += 1
            log.exception("%s: error in %s on %s", self.name, handler_name, key)

    def _query_callback(self, qname: str) -> Callable:
        def callback(query: zenoh.Query) -> None:
            self._dispatch(self._answer_query, qname, query)  # a Query can be answered later

        return callback

    def _answer_query(self, qname: str, query: zenoh.Query) -> None:
        handler_name = f"on_query_{qname}"
        op = self._op
        if op is None:
            return  # standby: the active instance answers
        params = {k: v for k, v in query.selector.parameters}
        try:
            with op.lock:
                replies = getattr(op, handler_name)(str(query.key_expr), params)
            for rkey, payload in replies:
                query.reply(rkey, payload)
        except Exception:
            self.errors[handler_name] += 1
            log.exception("%s: error in %s", self.name, handler_name)

    def query(self, key: str, params: dict, timeout_s: float) -> list:
        sel = keys.resolve(self.boat, key)
        if params:
            sel += "?" + ";".join(f"{k}={v}" for k, v in params.items())
        out = []
        for reply in self.session.get(sel, timeout=timeout_s):
            if reply.ok is not None:
                out.append((str(reply.ok.key_expr), reply.ok.payload.to_bytes()))
        return out

    def _log_drop(self, key: str, exc: Exception) -> None:
        # One line per key per second at most: a flood of garbage must not flood the log.
        now = time.monotonic()
        if now - self._drop_log_at.get(key, -1e9) >= 1.0:
            self._drop_log_at[key] = now
            log.warning("%s: dropped undecodable message on %s (%d so far): %s",
                        self.name, key, self.dropped[key], exc)

    def _on_clock(self, sample: zenoh.Sample) -> None:
        try:
            tick = codec.decode(sample.payload.to_bytes(), ClockTick)
        except (msgspec.DecodeError, msgspec.ValidationError) as exc:
            self.dropped[str(sample.key_expr)] += 1
            self._log_drop(str(sample.key_expr), exc)
            return
        self.clock.tick(tick.t, tick.speedup, tick.running)
        self._timer_wake.set()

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

    def _on_snapshot(self, sample: zenoh.Sample) -> None:
        try:
            snap = codec.decode(sample.payload.to_bytes(), Snapshot)
        except (msgspec.DecodeError, msgspec.ValidationError) as exc:
            self.dropped[str(sample.key_expr)] += 1
            self._log_drop(str(sample.key_expr), exc)
            return
        if snap.host == self.host:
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

    def _on_stats_query(self, query: zenoh.Query) -> None:
        query.reply(query.key_expr, json.dumps(self.stats()))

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

    # ----------------------------------------------------------- placement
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

    def _activate(self, snapshot_after: Optional[float]) -> None:
        self.start_was_takeover = self.role == "standby"
        if snapshot_after is not None and self.cls.State is not None:
            with self._snapshot_cv:
                self._snapshot_cv.wait_for(
                    lambda: self._snapshot_arrival >= snapshot_after, HANDOVER_WAIT_S)
        instance = _Instance(self)
        try:
            op = self.cls(name=self.name, boat=self.boat, host=self.host, params=self.params,
                          seed=self.seed, binding=instance, placement=self.placement,
                          mission=self.mission)
        except Exception as exc:  # a constructor that fails is a start that fails
            self._failed(exc)
            return
        with op.lock:
            snap = self._latest_snapshot
            if snap is not None and self.cls.State is not None:
                try:
                    op.restore(codec.decode(snap.state, self.cls.State))
                    log.info("%s@%s: restored snapshot %d from %s", self.name, self.host,
                             snap.seq, snap.host)
                except (msgspec.DecodeError, msgspec.ValidationError) as exc:
                    log.error("%s: snapshot from %s unusable: %s", self.name, snap.host, exc)
            self._op = op
            self._instance = instance
            # Subscribed before the role says active: whoever waits for the role
            # may publish at once.
            self._live = [self.session.declare_subscriber(key, cb) for key, cb in self._live_inputs]
            self.role = "active"
            self.activations += 1
            log.info("%s@%s: active", self.name, self.host)
            try:
                op.start()
            except Exception as exc:
                # A half-started operator gets no input, timer, query or stop().
                self._op = None
                self._instance = None
                instance.stop_event.set()
                self._failed(exc)
            else:
                with self._held_lock:
                    held, self._held = self._held, {}
                for (iname, key), msg in sorted(held.items(), key=lambda kv: getattr(kv[1], "t", 0.0)):
                    self._deliver(op, iname, key, msg)
        if self.start_error is not None:
            self._undeclare_live()  # not under op.lock: a callback in flight may wait for it
            return
        self._timer_wake.set()

    def _failed(self, exc: BaseException) -> None:
        """The operator could not start: the node stays failed and the worker exits."""
        self.errors["start"] += 1
        self.role = "failed"
        self.start_error = exc

    def _undeclare_live(self) -> None:
        live, self._live = self._live, []
        for sub in live:
            try:
                sub.undeclare()
            except Exception:  # already gone with the session
                pass

    def _deactivate(self) -> None:
        op = self._op
        self._undeclare_live()  # not under op.lock: a callback in flight may wait for it
        with op.lock:
            if self.cls.State is not None:
                self.save_state(op.snapshot())
            self._op = None
            self._instance.stop_event.set()
            try:
                op.stop()
            except Exception:
                log.exception("%s: error in stop", self.name)
        self.role = "standby"
        log.info("%s@%s: standby (handed over)", self.name, self.host)

    # -------------------------------------------------------------- Binding
    def now(self) -> float:
        return self.clock.now()

    def sleep(self, dt_s: float, stop_event: Optional[threading.Event] = None) -> bool:
        until = self.clock.now() + dt_s
        ev = stop_event or self._stop
        while not (self._stop.is_set() or ev.is_set()):
            left = until - self.clock.now()
            if left <= 0:
                return True
            ev.wait(min(self.clock.wall_delay(left), 0.05))
        return False

    def publish(self, output: str, msg: Any) -> None:
        out = self.cls.outputs.get(output)
        if out is None:
            raise KeyError(f"{self.cls.__name__} has no output {output!r}")
        if out.per_boat:
            boat = keys.check_id(getattr(msg, "boat", None), "boat id")
            with self._lock:
                entry = self._publishers.get(f"{output}@{boat}")
                if entry is None:
                    entry = self._declare_output(keys.boat_key(boat, out.key), out)
                    self._publishers[f"{output}@{boat}"] = entry
        else:
            entry = self._publishers[output]
        pub, types, per_type = entry
        if not isinstance(msg, types):
            raise TypeError(f"output {output!r} takes {[t.__name__ for t in types]}, "
                            f"got {type(msg).__name__}")
        payload = codec.encode(msg)
        t0 = time.monotonic()
        if per_type is None:
            pub.put(payload)
        else:
            pub.put(payload, encoding=per_type[type(msg)])
        took = time.monotonic() - t0
        self.sent[output] += 1
        if took > PUT_BLOCKED_S:
            self.blocked[output] += 1
            self.blocked_s += took
            log.warning("%s: a put on %s blocked for %.2f s (%d so far)", self.name, output,
                        took, sum(self.blocked.values()))

    def _make_snapshot(self, state: Any) -> Snapshot:
        self._snapshot_seq += 1
        return Snapshot(boat=self.boat, t=self.clock.now(), operator=self.name, host=self.host,
                        seq=self._snapshot_seq, state=codec.encode(state) if not isinstance(state, bytes) else state)

    def save_state(self, state: Any) -> None:
        if state is None:
            return
        self._snapshot_pub.put(codec.encode(self._make_snapshot(state)))

    def background(self, fn: Callable[[], None], name: str) -> None:
        def run():
            try:
                fn()
            except Exception:
                self.errors[name] += 1
                log.exception("%s: background %s failed", self.name, name)

        th = threading.Thread(target=run, name=f"{self.name}-{name}", daemon=True)
        self._threads.append(th)
        th.start()

    @property
    def stopping(self) -> bool:
        return self._stop.is_set()

    @property
    def operator(self) -> Optional[Operator]:
        """The active operator instance; None on a standby, failed or closed node."""
        return self._op

    def job(self, kind: str):
        return _HoldJob(self, kind)

    def _send_hold(self, holder: str, held: bool) -> None:
        if self._hold_pub is None:
            self._hold_pub = self.session.declare_publisher(
                keys.boat_key(self.boat if self.boat != "*" else keys.FLEET, "sim/hold"),
                encoding=zenoh.Encoding(codec.encoding_name(ClockHold)),
                congestion_control=zenoh.CongestionControl.BLOCK,
                reliability=zenoh.Reliability.RELIABLE)
            self._declared.append(self._hold_pub)
        self._hold_pub.put(codec.encode(ClockHold(boat=self.boat, t=self.clock.now(),
                                                  holder=holder, held=held)))

    # --------------------------------------------------------------- timers
    def _timer_loop(self) -> None:
        periods = self.cls.timers()
        if not periods:
            return
        heap: list[tuple[float, str]] = []
        armed_for: Optional[Operator] = None
        while not self._stop.is_set():
            op = self._op
            if op is None or (isinstance(self.clock, SimClock) and not self.clock.started):
                armed_for = None
                self._timer_wake.wait(0.05)
                self._timer_wake.clear()
                continue
            now = self.clock.now()
            if armed_for is not op:
                heap = [(now + p, m) for m, p in periods.items()]
                heapq.heapify(heap)
                armed_for = op
            due, method = heap[0]
            if due <= now:
                heapq.heapreplace(heap, (max(due + periods[method], now), method))
                with op.lock:
                    if self._op is op:
                        try:
                            getattr(op, method)()
                        except Exception:
                            self.errors[method] += 1
                            log.exception("%s: error in timer %s", self.name, method)
                continue
            self._timer_wake.wait(min(self.clock.wall_delay(due - now), 0.05))
            self._timer_wake.clear()

    # ----------------------------------------------------------------- stats
    def stats(self) -> dict:
        return {
            "operator": self.name, "boat": self.boat, "host": self.host, "role": self.role,
            "activations": self.activations, "received": dict(self.received),
            "dropped": dict(self.dropped), "errors": dict(self.errors), "sent": dict(self.sent),
            "blocked": dict(self.blocked), "blocked_s": round(self.blocked_s, 3),
        }

    # ------------------------------------------------------------------ stop
    def close(self) -> None:
        """Stop the operator (``stop()`` callback) and undeclare everything."""
        if self._stop.is_set():
            return
        with self._lock:
            op = self._op
            self._stop.set()
            self._timer_wake.set()
            if op is not None:
                self._instance.stop_event.set()
                with op.lock:
                    try:
                        op.stop()
                    except Exception:
                        log.exception("%s: error in stop", self.name)
            self._op = None
            self.role = "stopped"
        self._undeclare_live()
        for th in self._threads:
            th.join(timeout=0.5)
        for d in reversed(self._declared):
            try:
                d.undeclare()
            except Exception:  # already gone with the session
                pass
        try:
            self._token.undeclare()
        except Exception:
            pass


class _HoldJob:
    """A declared job in process mode: under the simulator's clock, one that lasts
    over HOLD_AFTER_S of wall time holds the world at 1x until it ends, so that
    it costs the mission what it would cost a real boat (docs/simulator.md)."""

    def __init__(self, node: Node, kind: str):
        self.node, self.job = node, Job(kind)
        self.holder = f"{node.name}@{node.host}:{kind}"
        self._timer: Optional[threading.Timer] = None
        self._held = False
        self._lock = threading.Lock()

    def _begin(self) -> None:
        with self._lock:
            if self._timer is None:
                return  # ended meanwhile
            self._held = True
        try:
            self.node._send_hold(self.holder, True)
        except zenoh.ZError as err:  # session closing
            log.debug("hold not sent: %s", err)

    def __enter__(self) -> Job:
        if isinstance(self.node.clock, SimClock):
            self._timer = threading.Timer(HOLD_AFTER_S, self._begin)
            self._timer.daemon = True
            self._timer.start()
        return self.job

    def __exit__(self, *exc) -> None:
        with self._lock:
            timer, self._timer = self._timer, None
            held = self._held
        if timer is not None:
            timer.cancel()
        if held:
            try:
                self.node._send_hold(self.holder, False)
            except zenoh.ZError as err:
                log.debug("hold release not sent: %s", err)


class _Instance(Binding):
    """One activation of an operator: the node's services plus its own stop flag,
    so a stepped-down instance's background threads end while a new one runs."""

    def __init__(self, node: Node):
        self.node = node
        self.stop_event = threading.Event()

    def now(self) -> float:
        return self.node.clock.now()

    def sleep(self, dt_s: float) -> bool:
        return self.node.sleep(dt_s, self.stop_event)

    def publish(self, output: str, msg: Any) -> None:
        if self.stop_event.is_set():
            return  # a stepped-down instance must not publish beside the new active one
        self.node.publish(output, msg)

    def save_state(self, state: Any) -> None:
        self.node.save_state(state)

    def background(self, fn: Callable[[], None], name: str) -> None:
        self.node.background(fn, name)

    def query(self, key: str, params: dict, timeout_s: float) -> list:
        return self.node.query(key, params, timeout_s)

    def job(self, kind: str):
        return self.node.job(kind)

    @property
    def stopping(self) -> bool:
        return self.stop_event.is_set() or self.node._stop.is_set()
