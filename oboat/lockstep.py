"""Lockstep simulation: every operator of a dataflow on one discrete-event
scheduler, so that a seed gives the same mission every time.

Mission time advances only when everything due at the current time has run:
each delivered message, each timer, each background task of every operator.
Nothing ever waits for a core in mission time, and the run goes as fast as the
CPU allows. The operators, drivers and device emulators are the same classes
as in process mode; what differs is the binding:

* :class:`Scheduler` — mission time, a heap of timed events and a queue of
  work due now. Background tasks (a driver's read loop, the simulator's
  physics loop) are greenlets in the scheduler's thread: it switches to one
  and gets control back when the task blocks again (in ``sleep``, or on a
  read from an empty in-memory port) or ends.
* :class:`Bus` — publications go to every matching input (Zenoh key
  expression semantics), encoded and decoded as on the wire, delivered in
  publication order at the publisher's mission time.
* :class:`LockstepNode` — the :class:`~oboat.operator.Binding` of one
  operator: clock, publish, timers, tasks, queries and declared jobs
  (:meth:`~oboat.operator.Operator.job`), which make the operator busy for the
  cost model's mission time.
* the simulator's serial devices are served on an in-memory net
  (:mod:`oboat.memports`) instead of TCP.
* :class:`_SinkProcess` — optionally, the sinks (operators without outputs:
  stores, the viewer) in a forked second process that follows the run:
  nothing they do reaches another operator, so they need no barrier.

What lockstep does not simulate: placement (each operator runs once, on the
first host of its list), liveliness, snapshots and failover, Zenoh itself —
those are tested in process mode. See docs/simulator.md, "Lockstep".
"""

from __future__ import annotations

import heapq
import itertools
import logging
import multiprocessing
import os
import sys
import threading
import time
from collections import Counter, deque
from typing import Any, Callable, Optional

import greenlet
import msgspec

from . import codec, keys, memports
from .dataflow import ComputeCost
from .operator import Binding, Job, MissionContext, Operator

log = logging.getLogger("oboat.lockstep")


class LockstepError(RuntimeError):
    """A dataflow or operator that cannot run in lockstep (message says why)."""


class _Task:
    """A background function of an operator: a greenlet the scheduler switches to.

    Greenlets, not threads: a task runs in the scheduler's own OS thread and
    gives control back only where it blocks, so no switch waits on the OS's
    thread scheduling (bench/lockstep.py measured both).
    """

    def __init__(self, sched: "Scheduler", fn: Callable[[], None], name: str,
                 errors: Optional[Counter] = None):
        self.sched, self.fn, self.name = sched, fn, name
        self.errors = errors
        self.wait_id = 0
        self.g = greenlet.greenlet(self._main)

    @property
    def done(self) -> bool:
        return self.g.dead

    def _main(self) -> None:
        try:
            self.fn()
        except Exception:
            # Counted with its operator's errors, which the run's end reports.
            if self.errors is not None:
                self.errors[self.name] += 1
            log.exception("lockstep: task %s failed", self.name)


class Scheduler:
    """Mission time and the order of everything that happens in it.

    ``at(t, fn, *args)`` runs ``fn`` at mission time ``t``; ``soon(fn, ...)``
    at the current time, after what is already due. Events at one time run
    in the order they were scheduled, so a run is a function of its inputs.
    """

    def __init__(self) -> None:
        self.t = 0.0
        self._heap: list = []
        self._ready: deque = deque()
        self._seq = itertools.count()
        self.current: Optional[_Task] = None
        self.tasks: list[_Task] = []
        self.stopping = False
        self.switches = 0
        #: Wall seconds spent in each task (its name), for bench/lockstep.py's table.
        self.task_s: Counter = Counter()

    # ------------------------------------------------------------ scheduling
    def now(self) -> float:
        return self.t

    def at(self, t: float, fn: Callable, *args) -> None:
        if t <= self.t:
            self._ready.append((fn, args))
        else:
            heapq.heappush(self._heap, (t, next(self._seq), fn, args))

    def soon(self, fn: Callable, *args) -> None:
        self._ready.append((fn, args))

    def spawn(self, fn: Callable[[], None], name: str, errors: Optional[Counter] = None) -> None:
        task = _Task(self, fn, name, errors)
        self.tasks.append(task)
        self.soon(self._resume, task, task.wait_id)

    def step(self) -> bool:
        """Run one piece of work, advancing time if nothing is due; False when idle for good."""
        if self._ready:
            fn, args = self._ready.popleft()
            fn(*args)
            return True
        if not self._heap:
            return False
        t, _, fn, args = heapq.heappop(self._heap)
        if t > self.t:
            self.t = t
        fn(*args)
        return True

    def advance(self, t: float) -> None:
        """Run everything due before ``t``, then move the clock to ``t``."""
        heap = self._heap
        while self._ready or (heap and heap[0][0] < t):
            self.step()
        if t > self.t:
            self.t = t

    def drain(self, keep: Callable[[Callable], bool]) -> int:
        """Run what is due now, then every scheduled ``fn`` for which ``keep(fn)``
        holds, in time order (time moves on to each), dropping the rest; what
        they schedule in turn is judged the same way. Returns how many ran."""
        ran = 0
        while self._ready or self._heap:
            if self._ready:
                fn, args = self._ready.popleft()
            else:
                t, _, fn, args = heapq.heappop(self._heap)
                if not keep(fn):
                    continue
                self.t = max(self.t, t)
            fn(*args)
            ran += 1
        return ran

    # ----------------------------------------------------------------- tasks
    def _resume(self, task: _Task, wait_id: int) -> None:
        if task.done or wait_id != task.wait_id:
            return  # woken already (data came before the timeout, or the reverse)
        task.wait_id += 1
        self.current = task
        self.switches += 1
        w0 = time.perf_counter()
        try:
            task.g.switch()
        finally:
            self.current = None
            self.task_s[task.name] += time.perf_counter() - w0

    def _block(self, task: _Task) -> None:
        task.g.parent.switch()

    def can_block(self) -> bool:
        return self.current is not None

    def sleep(self, dt_s: float) -> bool:
        """Park the calling task for ``dt_s`` of mission time; False when stopping."""
        task = self.current
        if task is None:
            raise LockstepError("sleep() outside a background task: a callback must not sleep")
        if self.stopping:
            return False
        self.at(self.t + max(0.0, dt_s), self._resume, task, task.wait_id)
        self._block(task)
        return not self.stopping

    def wait_readable(self, link: memports.Link, timeout_s: Optional[float]) -> bool:
        """Park the calling task until ``link`` has bytes, closes, or ``timeout_s`` passes;
        False (at once) when the run is stopping: the read then returns what it has."""
        task = self.current
        if task is None or self.stopping:
            return False
        link.waiter = (task, task.wait_id)
        if timeout_s is not None:
            self.at(self.t + timeout_s, self._resume, task, task.wait_id)
        self._block(task)
        link.waiter = None
        return not self.stopping

    def wake(self, link: memports.Link) -> None:
        w, link.waiter = link.waiter, None
        if w is not None:
            self.soon(self._resume, *w)

    def stop_tasks(self, rounds: int = 20) -> None:
        """Let every task see ``stopping`` and end (a task still blocked after that is left)."""
        self.stopping = True
        for _ in range(rounds):
            live = [t for t in self.tasks if not t.done]
            if not live:
                return
            for task in live:
                self._resume(task, task.wait_id)
        for task in self.tasks:
            if not task.done:
                log.warning("lockstep: task %s did not end at stop", task.name)


class _Sub:
    __slots__ = ("node", "iname", "inp", "expr", "decoder", "handler")

    def __init__(self, node, iname, inp, expr, handler):
        self.node, self.iname, self.inp, self.expr = node, iname, inp, expr
        self.decoder = codec.decoder(inp.type)
        self.handler = handler


class Bus:
    """Key-expression routing of one lockstep run (no network)."""

    def __init__(self, sched: Scheduler):
        import zenoh

        self._zenoh = zenoh
        self.sched = sched
        self.subs: list[_Sub] = []
        self.observers: list[tuple[Any, Any, Callable]] = []
        self.queryables: list[tuple[Any, "LockstepNode", str]] = []
        self._match: dict[str, tuple[list[_Sub], list]] = {}

    def expr(self, key: str):
        return self._zenoh.KeyExpr(key)

    def subscribe(self, sub: _Sub) -> None:
        self.subs.append(sub)
        self._match.clear()

    def observe(self, key: str, typ: Any, handler: Callable[[Any], None]) -> None:
        """Call ``handler(msg)`` for every message on ``key`` that decodes as ``typ``
        (the mission watch); messages of other types on a wildcard are skipped."""
        self.observers.append((self.expr(key), codec.decoder(typ), handler))
        self._match.clear()

    def matching(self, key: str) -> tuple[list[_Sub], list]:
        got = self._match.get(key)
        if got is None:
            ke = self.expr(key)
            got = ([s for s in self.subs if s.expr.intersects(ke)],
                   [o for o in self.observers if o[0].intersects(ke)])
            self._match[key] = got
        return got


def lockstep_inputs(cls: type[Operator], params: Any, boat: str):
    """An operator's subscriptions in lockstep, in order: ``(name, Input, key)``
    for each input but the pacing ones (nothing is late in lockstep)."""
    for iname, inp in cls.inputs_for(params).items():
        if not inp.pacing:
            yield iname, inp, keys.resolve(boat, inp.key)


class LockstepNode(Binding):
    """One operator instance in a lockstep run (see the module docstring)."""

    clock_driven = True
    hands_over = False

    def __init__(self, run: "LockstepRun", cls: type[Operator], *, name: str, boat: str,
                 host: str, params: Any, mission: MissionContext, placement: list[str]):
        cls.check_declarations()
        self.run, self.sched, self.bus = run, run.sched, run.bus
        self.cls, self.name, self.boat, self.host = cls, name, boat, host
        self.params = params
        self.busy_until = 0.0
        #: Wall seconds in this operator's callbacks and timers (not its tasks).
        self.busy_s = 0.0
        self.received: Counter = Counter()
        self.dropped: Counter = Counter()
        self.errors: Counter = Counter()
        self.sent: Counter = Counter()
        #: Names of this operator's background tasks (their wall time is in ``sched.task_s``).
        self.task_names: list[str] = []
        self.op = cls(name=name, boat=boat, host=host, params=params, seed=mission.seed,
                      binding=self, placement=placement, mission=mission)
        self._outputs: dict[str, tuple[str, tuple]] = {}
        for oname, out in cls.outputs.items():
            key = "" if out.per_boat else keys.resolve(boat, out.key)
            self._outputs[oname] = (key, out.types)

    # ------------------------------------------------------------ wiring
    def subscribe(self) -> None:
        for iname, inp, key in lockstep_inputs(self.cls, self.params, self.boat):
            handler = getattr(self.op, f"on_{inp.handler or iname}")
            self.bus.subscribe(_Sub(self, iname, inp, self.bus.expr(key), handler))
        for qname, q in self.cls.queryables.items():
            self.bus.queryables.append((self.bus.expr(keys.resolve(self.boat, q.key)), self, qname))

    def start(self) -> None:
        with self.op.lock:
            self.op.start()
        t = self.sched.t
        for method, period in sorted(self.cls.timers().items()):
            self.sched.at(t + period, self._fire, method, period, t + period)

    def stop(self) -> None:
        with self.op.lock:
            try:
                self.op.stop()
            except Exception:
                self.errors["stop"] += 1
                log.exception("%s: error in stop", self.name)

    # ---------------------------------------------------------- delivery
    def deliver(self, sub: _Sub, key: str, payload: bytes) -> None:
        if self.busy_until > self.sched.t:
            self.sched.at(self.busy_until, self.deliver, sub, key, payload)
            return
        try:
            msg = sub.decoder.decode(payload)
        except (msgspec.DecodeError, msgspec.ValidationError) as exc:
            self.dropped[key] += 1
            if self.dropped[key] == 1:
                log.warning("%s: dropped undecodable message on %s: %s", self.name, key, exc)
            return
        self.received[key] += 1
        w0 = time.perf_counter()
        with self.op.lock:
            try:
                if sub.inp.with_key:
                    sub.handler(msg, key)
                else:
                    sub.handler(msg)
            except Exception:
                self.errors[f"on_{sub.iname}"] += 1
                log.exception("%s: error in on_%s on %s", self.name, sub.iname, key)
        self.busy_s += time.perf_counter() - w0

    def _fire(self, method: str, period: float, due: float) -> None:
        if self.sched.stopping:
            return
        t = self.sched.t
        if self.busy_until > t:
            self.sched.at(self.busy_until, self._fire, method, period, due)
            return
        nxt = max(due + period, t)
        self.sched.at(nxt if nxt > t else t + period, self._fire, method, period, nxt)
        w0 = time.perf_counter()
        with self.op.lock:
            try:
                getattr(self.op, method)()
            except Exception:
                self.errors[method] += 1
                log.exception("%s: error in timer %s", self.name, method)
        self.busy_s += time.perf_counter() - w0

    # ----------------------------------------------------------- Binding
    def now(self) -> float:
        t = self.sched.t
        return self.busy_until if self.busy_until > t else t

    def sleep(self, dt_s: float) -> bool:
        return self.sched.sleep(dt_s)

    def publish(self, output: str, msg: Any) -> None:
        entry = self._outputs.get(output)
        if entry is None:
            raise KeyError(f"{self.cls.__name__} has no output {output!r}")
        key, types = entry
        if not isinstance(msg, types):
            raise TypeError(f"output {output!r} takes {[t.__name__ for t in types]}, "
                            f"got {type(msg).__name__}")
        if not key:  # per_boat
            key = keys.boat_key(keys.check_id(getattr(msg, "boat", None), "boat id"),
                                self.cls.outputs[output].key)
        payload = codec.encode(msg)
        self.sent[output] += 1
        self.run.publish(key, payload, self.now())

    def save_state(self, state: Any) -> None:
        """Nothing to hand over: a lockstep operator has no standby."""

    def background(self, fn: Callable[[], None], name: str) -> None:
        self.task_names.append(f"{self.name}-{name}")
        self.sched.spawn(fn, self.task_names[-1], self.errors)

    def wall_s(self) -> float:
        """Wall seconds in this operator so far: its callbacks, timers and tasks."""
        return self.busy_s + sum(self.sched.task_s[n] for n in self.task_names)

    def query(self, key: str, params: dict, timeout_s: float) -> list:
        return self.run.query(keys.resolve(self.boat, key), params)

    @property
    def stopping(self) -> bool:
        return self.sched.stopping

    def job(self, kind: str):
        return _JobContext(self, kind)


class _JobContext:
    def __init__(self, node: LockstepNode, kind: str):
        self.node, self.job = node, Job(kind)

    def __enter__(self) -> Job:
        self.wall0 = time.perf_counter()
        return self.job

    def __exit__(self, *exc) -> None:
        wall_s = time.perf_counter() - self.wall0
        if exc[0] is not None or not self.job.charged:
            return
        node = self.node
        cost_s = node.run.cost_of(self.job, wall_s)
        start = node.now()
        node.busy_until = start + cost_s
        node.run.jobs.append({"operator": node.name, "kind": self.job.kind,
                              "samples": self.job.samples, "t_s": round(start, 3),
                              "wall_s": round(wall_s, 4), "charged_s": round(cost_s, 3)})


class LockstepRun:
    """Run some operators of a dataflow in lockstep.

    Parameters
    ----------
    specs : list of dict
        One per operator: ``cls``, ``name``, ``boat``, ``host``, ``params``
        (decoded), ``placement``.
    seed : int
        The mission's seed (``mission.seed`` when ``mission`` is given).
    charge : {"model", "free", "measured"}
        How declared jobs cost mission time: the cost model ``costs`` (the
        default: repeatable), nothing, or the wall time they took (which
        breaks repeatability).
    costs : dict of str to ComputeCost
        Per job kind; kind ``default`` covers the others.
    mission : MissionContext, optional
        The mission's declarations handed to every operator.
    sink_process : bool
        Run the sinks (operators without outputs: the stores, the viewer) in
        a second process, fed every message they subscribe to in delivery
        order (:class:`_SinkProcess`). Their nodes in ``nodes`` are then
        :class:`RemoteNode` reports, filled in by :meth:`stop`.
    """

    def __init__(self, specs: list[dict], seed: int, charge: str = "model",
                 costs: Optional[dict[str, ComputeCost]] = None,
                 mission: Optional[MissionContext] = None, sink_process: bool = False):
        if charge not in ("model", "free", "measured"):
            raise LockstepError(f"compute charge must be model, free or measured, got {charge!r}")
        self.seed = seed
        self.sink_process = sink_process
        self.sinks: Optional[_SinkProcess] = None
        self.charge = charge
        self.costs = dict(costs or {})
        self.sched = Scheduler()
        self.bus = Bus(self.sched)
        self.jobs: list[dict] = []
        self._defaulted: set[str] = set()
        self.net = memports.MemoryNet(self.sched)
        self.nodes: list[LockstepNode] = []
        self.published = 0
        self._specs = specs
        self._mission = mission if mission is not None else MissionContext(seed=seed)
        self._started = False

    def cost_of(self, job: Job, wall_s: float) -> float:
        if self.charge == "free":
            return 0.0
        if self.charge == "measured":
            return wall_s
        c = self.costs.get(job.kind)
        if c is None and job.kind not in self._defaulted:
            # Not silent: a kind the cost table does not know is charged the default.
            self._defaulted.add(job.kind)
            log.warning("lockstep: no compute cost for job kind %r: charged the 'default' one",
                        job.kind)
        c = c or self.costs.get("default")
        if c is None:
            raise LockstepError(f"no compute cost for job kind {job.kind!r} "
                                f"(mission.compute.costs has {sorted(self.costs)})")
        return c.job_s + c.per_sample_s * job.samples

    # -------------------------------------------------------------- routing
    def publish(self, key: str, payload: bytes, t: float) -> None:
        self.published += 1
        subs, observers = self.bus.matching(key)
        for sub in subs:  # a sink's in the sink process too (_SinkProcess.deliver)
            self.sched.at(t, sub.node.deliver, sub, key, payload)
        for _, dec, handler in observers:
            try:
                msg = dec.decode(payload)
            except (msgspec.DecodeError, msgspec.ValidationError):
                continue
            handler(msg)

    def query(self, selector: str, params: dict) -> list:
        ke = self.bus.expr(selector)
        out = []
        for expr, node, qname in self.bus.queryables:
            if expr.intersects(ke):
                with node.op.lock:
                    out += getattr(node.op, f"on_query_{qname}")(selector, params)
        return out

    # ------------------------------------------------------------ lifecycle
    def start(self) -> "LockstepRun":
        specs = self._specs
        remote = [s for s in specs if not s["cls"].outputs] if self.sink_process else []
        if remote:
            self.sinks = _SinkProcess(self, remote)
        memports.install(self.net)
        try:
            here = {}
            for i, s in enumerate(specs):
                if any(s is r for r in remote):
                    continue
                here[i] = LockstepNode(self, s["cls"], name=s["name"], boat=s["boat"],
                                       host=s["host"], params=s["params"],
                                       mission=self._mission, placement=s["placement"])
                self.nodes.append(here[i])
            # Every input is wired before any operator starts: what a start()
            # publishes (the simulator's t = 0 epoch) reaches everyone. In the
            # operators' order, the sinks' too: what is due at one instant is
            # delivered in the order of the subscriptions, in either process.
            for i, s in enumerate(specs):
                if i in here:
                    here[i].subscribe()
                else:
                    self.sinks.subscribe(s)
            if self.sinks is not None:
                self.sinks.wait_started()
            for node in self.nodes:
                node.start()
        except Exception:
            memports.install(None)
            if self.sinks is not None:
                self.sinks.kill()
            raise
        self._started = True
        return self

    def run(self, until: Optional[Callable[[], bool]] = None, max_mission_s: float = 0.0,
            timeout_wall_s: float = 0.0, tick: Optional[Callable[[], None]] = None) -> str:
        """Run until ``until()`` holds (checked whenever mission time moves), the mission
        time limit, the wall-time limit, or nothing is left to run. Returns the reason."""
        sched = self.sched
        wall0 = time.monotonic()
        last_t = sched.t
        checks = 0
        while True:
            if not sched.step():
                return "idle"
            if sched.t != last_t:
                last_t = sched.t
                if until is not None and until():
                    return "done"
                if max_mission_s and sched.t >= max_mission_s:
                    return "mission time limit"
                checks += 1
                if checks % 256 == 0:
                    if tick is not None:
                        tick()
                    if timeout_wall_s and time.monotonic() - wall0 > timeout_wall_s:
                        return "timeout"

    def stop(self) -> None:
        if not self._started:
            return
        self._started = False
        # Nothing published is lost at the end: every message sent reaches its
        # subscribers, also one stamped later than now (a busy operator's, sent
        # as its charged job ends, which the mission watch has already seen),
        # and one a busy subscriber deferred. Timers do not fire any more.
        sched = self.sched
        if self.sinks is not None:
            self.sinks.stopping()
        sched.drain(_is_delivery)
        sched.stop_tasks()
        # Sinks (stores, the viewer) last, so they keep what the others send as they stop.
        ordered = sorted(self.nodes, key=lambda n: not n.cls.outputs)
        for node in ordered:
            node.stop()
            sched.drain(_is_delivery)
        memports.install(None)
        if self.sinks is not None:
            self.nodes += self.sinks.finish()

    def follow(self, conn) -> None:
        """The sink process's loop: deliver the main run's forwarded messages, in
        their order and at their mission times, until it ends (see _SinkProcess)."""
        sched, subs = self.sched, self.bus.subs
        draining = False
        while True:
            kind, t, frames = _BATCH.decode(conn.recv_bytes())
            for ft, i, key, payload in frames:
                if draining:  # as the main run stops: deliveries only, no timer
                    sched.t = max(sched.t, ft)
                else:
                    sched.advance(ft)
                sub = subs[i]
                sub.node.deliver(sub, key, payload)
            if kind == "stop":
                sched.advance(t)
                draining = True
            elif kind == "end":
                self.stop()
                return


def _is_delivery(fn: Callable) -> bool:
    f = getattr(fn, "__func__", None)
    return f is LockstepNode.deliver or f is _SinkProcess.deliver


#: One batch from the main run to its sink process: kind ("frames", "stop" at a
#: mission time, "end"), that time, and per delivery (mission s, the index of the
#: subscription in the sink process, key, payload).
_BATCH = msgspec.msgpack.Decoder(tuple[str, float, list[tuple[float, int, str, bytes]]])
_BATCH_ENC = msgspec.msgpack.Encoder()


class RemoteNode:
    """A sink that ran in the sink process: its name, class and what it reported."""

    def __init__(self, spec: dict, report: Optional[dict] = None, failed: str = ""):
        self.name, self.cls = spec["name"], spec["cls"]
        report = report or {}
        self.received = Counter(report.get("received", {}))
        self.dropped = Counter(report.get("dropped", {}))
        self.errors = Counter(report.get("errors", {}))
        self.sent = Counter(report.get("sent", {}))
        if failed:
            self.errors[failed] += 1
        self._wall_s = float(report.get("wall_s", 0.0))

    def wall_s(self) -> float:
        return self._wall_s


class _ForwardSub:
    """A sink's subscription as the main run sees it: deliveries go to the sink process."""

    __slots__ = ("node", "index", "expr")

    def __init__(self, sinks: "_SinkProcess", index: int, expr):
        self.node, self.index, self.expr = sinks, index, expr


class _SinkProcess:
    """The sinks of a lockstep run (operators without outputs) in a forked child.

    Nothing a sink does reaches another operator, so it can run on the other
    core without changing the mission. Each subscription of a sink has a
    stand-in in the main run (:class:`_ForwardSub`, in the operators'
    order), whose deliveries are scheduled like anyone's and forwarded when
    they fall due (mission time, which subscription); the child runs the
    sinks on its own scheduler and delivers each to that subscription, in
    that order, at that time. Its stores and its viewer get what they would
    have got in one process, row for row. Queries from the main run's
    operators do not reach a sink here.
    """

    #: Messages per pipe write: large enough that the pipe costs little per message.
    BATCH = 256
    #: Wall seconds the child may take to start its sinks, and to finish after the run.
    START_S, FINISH_S = 120.0, 600.0

    def __init__(self, run: LockstepRun, specs: list[dict]):
        self.run, self.specs = run, specs
        self._n_subs = 0
        self._frames: list[tuple[float, int, str, bytes]] = []
        self.failed = ""
        self.cpu_s = 0.0
        # Fork: the child has the operator classes and parameters as they are
        # here, and no Zenoh session exists in a lockstep run. Buffered output
        # is flushed first, or both processes would print it.
        sys.stdout.flush()
        sys.stderr.flush()
        ctx = multiprocessing.get_context("fork")
        self.conn, child = ctx.Pipe()
        self.proc = ctx.Process(target=_sink_main, name="oboat-lockstep-sinks", daemon=True,
                                args=(child, specs, run.seed, run.charge, run.costs,
                                      run._mission))
        self.proc.start()
        child.close()

    def subscribe(self, spec: dict) -> None:
        """Stand-ins for a sink's subscriptions, numbered as the child makes them
        (LockstepNode.subscribe)."""
        for _, _, key in lockstep_inputs(spec["cls"], spec["params"], spec["boat"]):
            self.run.bus.subscribe(_ForwardSub(self, self._n_subs, self.run.bus.expr(key)))
            self._n_subs += 1

    def deliver(self, sub: "_ForwardSub", key: str, payload: bytes) -> None:
        self._frames.append((self.run.sched.t, sub.index, key, payload))
        if len(self._frames) >= self.BATCH:
            self._send("frames", 0.0)

    def _send(self, kind: str, t: float) -> None:
        frames, self._frames = self._frames, []
        if self.failed:
            return
        try:
            self.conn.send_bytes(_BATCH_ENC.encode((kind, t, frames)))
        except OSError as exc:  # BrokenPipeError among them: the child is gone
            self._fail(f"sink process lost ({type(exc).__name__})")

    def _fail(self, why: str) -> None:
        if not self.failed:
            self.failed = why
            log.error("lockstep: %s: nothing more is kept by %s", why,
                      ", ".join(s["name"] for s in self.specs))

    def _reply(self, timeout_s: float):
        """The child's next message, ``("ended", why)`` if it is gone, None if it is silent."""
        try:
            return self.conn.recv() if self.conn.poll(timeout_s) else None
        except (EOFError, OSError) as exc:
            return ("ended", f"it ended ({type(exc).__name__})")

    def wait_started(self) -> None:
        reply = self._reply(self.START_S)
        if reply is None or reply[0] != "ready":
            why = reply[1] if reply else f"no answer in {self.START_S:.0f} s"
            raise LockstepError(f"the sink process could not start its operators: {why}")

    def stopping(self) -> None:
        """The main run stops at its current time: no timer fires after it."""
        self._send("stop", self.run.sched.t)

    def finish(self) -> list[RemoteNode]:
        """Send what is left, wait for the sinks to stop, and return their reports."""
        self._send("end", self.run.sched.t)
        reply = None if self.failed else self._reply(self.FINISH_S)
        if reply is None or reply[0] != "report":
            self._fail(self.failed or (f"sink process lost: {reply[1]}" if reply else
                                       f"sink process gave no report in {self.FINISH_S:.0f} s"))
            self.kill()
            return [RemoteNode(s, failed=self.failed) for s in self.specs]
        self.proc.join(30)
        by_name, self.cpu_s = reply[1], reply[2]
        return [RemoteNode(s, by_name.get(s["name"])) for s in self.specs]

    def kill(self) -> None:
        if self.proc.is_alive():
            self.proc.kill()
        self.proc.join(10)


def _sink_main(conn, specs, seed, charge, costs, mission) -> None:
    """The sink process: start the sinks, follow the main run, report, exit."""
    code = 0
    try:
        run = LockstepRun(specs, seed, charge=charge, costs=costs, mission=mission)
        try:
            run.start()
        except Exception as exc:
            conn.send(("error", f"{type(exc).__name__}: {exc}"))
            return
        conn.send(("ready", ""))
        run.follow(conn)
        conn.send(("report", {n.name: {"wall_s": n.wall_s(), "received": dict(n.received),
                                        "dropped": dict(n.dropped), "errors": dict(n.errors),
                                        "sent": dict(n.sent)} for n in run.nodes},
                   time.process_time()))
    except (EOFError, OSError):
        code = 1  # the main run is gone: nothing to report to
        log.error("lockstep sink process: the main run went away")
    except Exception:
        code = 1  # the main run sees no report and says so
        log.exception("lockstep sink process failed")
    finally:
        sys.stdout.flush()
        sys.stderr.flush()
        # No interpreter shutdown: the forked copy must not run the parent's
        # exit handlers or finalizers.
        os._exit(code)


# ------------------------------------------------------------------ dataflows
#: Port URLs that name real hardware or a remote bridge: nothing to emulate in lockstep.
_REAL_PORT = ("/dev/", "rfc2217://", "spy://", "hwgrep://", "alt://", "cp2110://")


def _strings(value: Any, path: str):
    if isinstance(value, str):
        yield path, value
    elif isinstance(value, dict):
        for k, v in value.items():
            yield from _strings(v, f"{path}.{k}")
    elif isinstance(value, list):
        for i, v in enumerate(value):
            yield from _strings(v, f"{path}[{i}]")


def check_runnable(flow, skip: tuple[str, ...] = ()) -> None:
    """Raise LockstepError (one line) when ``flow`` cannot run in lockstep."""
    src = flow.source or "<dataflow>"
    if flow.mission.clock == "utc":
        raise LockstepError(f"{src}: mission.clock is utc: a field mission cannot run in lockstep")
    if not any(op.run.startswith("operators.sim") for op in flow.operators.values()):
        raise LockstepError(f"{src}: no operator runs the simulator (operators.sim...): "
                            "lockstep needs simulated devices")
    for name in skip:
        if name not in flow.operators:
            raise LockstepError(f"{src}: cannot leave out {name!r}: no such operator")
    for name, op in flow.operators.items():
        for path, value in _strings(op.with_, f"operators.{name}.with"):
            low = value.lower()
            if low.startswith(_REAL_PORT) or (low.startswith("socket://") and not
                                              low.startswith(("socket://127.0.0.1:",
                                                              "socket://localhost:"))):
                raise LockstepError(f"{src}: {path}: {value!r} is not an emulated device "
                                    "(lockstep serves only the simulator's socket://127.0.0.1 ports)")


def specs_of(flow, skip: tuple[str, ...] = ()) -> list[dict]:
    """One operator spec per operator of ``flow``, on the first host of its placement."""
    from . import dataflow as df

    specs = []
    for name, op in flow.operators.items():
        if name in skip:
            continue
        cls = df.operator_class(flow, name)
        try:
            params = cls.decode_params(op.with_)
        except (msgspec.ValidationError, ValueError, TypeError) as exc:
            raise LockstepError(f"operators.{name}.with: {exc}") from None
        specs.append({"cls": cls, "name": name, "boat": flow.boat_of(name), "host": op.hosts[0],
                      "params": params, "placement": op.hosts[:1]})
    return specs


def run_flow(flow, *, skip: tuple[str, ...] = (), charge: Optional[str] = None,
             timeout_s: Optional[float] = None, end_when_done: bool = True,
             max_mission_s: float = 0.0, sink_process: bool = True,
             out: Callable[[str], None] = print):
    """Run a whole dataflow in lockstep until its mission is done.

    Returns ``(exit_code, run, watch)``: 0 done (or stopped by Ctrl-C), 1 the
    mission could not go on (nothing left to run), 2 the wall-time limit,
    3 the mission-time limit ``max_mission_s`` (0: none). ``sink_process``:
    the stores and the viewer in a second process (LockstepRun).
    """
    from .mission_watch import MissionWatch

    check_runnable(flow, skip)
    compute = flow.mission.compute
    run = LockstepRun(specs_of(flow, skip), flow.mission.seed,
                      charge=charge or compute.charge, costs=compute.costs,
                      mission=flow.mission.context(), sink_process=sink_process)
    watch = MissionWatch(flow, clock=run.sched.now)
    watch.attach(run.bus.observe)

    class _Say:
        def say(self, line: str) -> None:
            out(line)

    interrupted = []
    import signal

    def on_signal(signum, frame):
        interrupted.append(signum)

    old = {}
    if threading.current_thread() is threading.main_thread():
        old = {s: signal.signal(s, on_signal) for s in (signal.SIGINT, signal.SIGTERM)}
    sayer = _Say()
    wall0 = time.monotonic()
    cpu0, main_cpu0 = time.process_time(), time.thread_time()
    try:
        run.start()
        limit = flow.mission.timeout_s if timeout_s is None else timeout_s
        reason = run.run(until=lambda: bool(interrupted) or (end_when_done and watch.done()),
                         timeout_wall_s=limit, max_mission_s=max_mission_s,
                         tick=lambda: watch.progress(sayer))
    finally:
        run.stop()
        for s, h in old.items():
            signal.signal(s, h)
    wall = time.monotonic() - wall0
    other_cpu = (time.process_time() - cpu0) - (time.thread_time() - main_cpu0)
    out(f"{'lockstep':<22}| {reason} at t = {run.sched.t:.1f} s after {wall:.1f} s of wall time "
        f"({run.sched.t / max(wall, 1e-9):.0f}x), {run.published} messages, "
        f"{run.sched.switches} task switches")
    per_ms = 1000.0 / max(run.sched.t, 1e-9)
    here = [n for n in run.nodes if not isinstance(n, RemoteNode)]
    by_op = sorted(((n.wall_s(), n.name) for n in here), reverse=True)
    out(f"{'lockstep':<22}| wall ms per mission s by operator: "
        + ", ".join(f"{name} {s * per_ms:.2f}" for s, name in by_op)
        + f"; the rest (scheduler, bus, decoding, start and stop) {(wall - sum(s for s, _ in by_op)) * per_ms:.2f}"
        + f"; CPU of other threads (BLAS, OpenMP) {other_cpu * per_ms:.2f}")
    if run.sinks is not None:
        remote = sorted(((n.wall_s(), n.name) for n in run.nodes if isinstance(n, RemoteNode)),
                        reverse=True)
        out(f"{'lockstep':<22}| sink process (its own core): wall ms per mission s "
            + ", ".join(f"{name} {s * per_ms:.2f}" for s, name in remote)
            + f"; its CPU {run.sinks.cpu_s * per_ms:.2f}")
    for j in run.jobs:
        out(f"{'lockstep':<22}| job {j['kind']} by {j['operator']} at t = {j['t_s']:.1f} s: "
            f"{j['samples']} samples, {j['wall_s']:.3f} s of wall time, charged {j['charged_s']:.3f} s")
    for node in run.nodes:
        if node.errors or node.dropped:
            out(f"{'lockstep':<22}| {node.name}: errors {dict(node.errors)}, "
                f"dropped {dict(node.dropped)}")
    code = {"done": 0, "idle": 1, "timeout": 2, "mission time limit": 3}.get(reason, 0)
    if reason == "idle":
        out(f"{'lockstep':<22}| nothing left to run before the mission ended")
    return code, run, watch
