"""The operator API: declarations and the base class (see docs/operators.md).

An operator declares its inputs, outputs, parameters and timers; a *binding*
(the Zenoh runtime in :mod:`oboat.runtime`, or the in-process
:class:`oboat.testing.Harness`) connects it to the world. Nothing here talks
to Zenoh.
"""

from __future__ import annotations

import contextlib
import logging
import threading
import typing
from dataclasses import dataclass
from typing import Any, Callable, ClassVar, Optional, Sequence

import msgspec


@dataclass(frozen=True)
class Input:
    """An input: key (relative to ``oboat/<boat>/`` unless absolute) and message type.

    ``with_key=True`` passes the sample's key too: ``on_<name>(msg, key)``
    (for wildcard inputs such as the recorder's).

    ``history=True`` is for state that is published rarely (the mission
    status, the route, the plans): an instance that starts or takes over
    late still gets the newest message (by ``t``) per key, from the
    publishers' caches (``Output.history``) or as heard while it stood by,
    before any live one. Older messages may still arrive later (another
    publisher's cache), so the operator ignores what is older than it holds.

    ``handler`` names the callback, ``on_<handler>``, when it is not
    ``on_<name>``: inputs made from parameters (``inputs_for``) share one.

    ``pacing=True`` is for a clock source that paces mission time against
    the wall (the simulator waiting for late streams): where the runtime owns
    mission time (lockstep) nothing can be late, and the input is not
    subscribed.
    """

    key: str
    type: Any
    with_key: bool = False
    history: bool = False
    handler: str = ""
    pacing: bool = False


@dataclass(frozen=True)
class Output:
    """An output: key and message type. ``history`` > 0 keeps that many
    samples in an advanced publisher's cache for late joiners and recovery.

    ``per_boat=True`` (a fleet-wide operator) publishes each message under
    its own boat, ``oboat/<msg.boat>/<key>``, rather than under the
    operator's boat; ``key`` is then relative.
    """

    key: str
    type: Any
    history: int = 0
    per_boat: bool = False

    @property
    def types(self) -> tuple[type, ...]:
        """The message types this output takes (the members of a Union)."""
        return tuple(typing.get_args(self.type)) or (self.type,)


class ParamError(ValueError):
    """Parameters that decode but cannot work (a port URL of an unknown scheme, a
    threshold out of range). ``field`` is the path of the parameter in the
    operator's ``with:`` mapping (``port``, ``pilot.los.lookahead_m``), or of a mission
    declaration (``mission.area``) the operator cannot use; ``oboat check``
    turns it into the file's line."""

    def __init__(self, field: str, reason: str):
        super().__init__(f"{field}: {reason}" if field else reason)
        self.field = field
        self.reason = reason


class NoParams(msgspec.Struct, frozen=True, forbid_unknown_fields=True):
    """Parameters of an operator that takes none."""


class MissionContext(msgspec.Struct, frozen=True, forbid_unknown_fields=True):
    """What a dataflow's ``mission:`` declares once for every operator (docs/dataflow.md).

    The runtime hands it to each operator as ``self.mission`` and to
    :meth:`Operator.check`, so no operator has an area or a boat of its own.

    Attributes
    ----------
    name : str
        The mission's name.
    seed : int
        The mission's random seed.
    area : str or None
        The survey area as declared: a simulator lake name or a GeoJSON path
        (relative to the working directory). None when the dataflow declares
        none; an operator that needs one says so in its ``check``.
    boat : str or None
        The boat description file as declared; None: the shipped default.
    """

    name: str = ""
    seed: int = 0
    area: Optional[str] = None
    boat: Optional[str] = None


@dataclass(frozen=True)
class Queryable:
    """A queryable: key (relative or absolute). Queries on it call
    ``on_query_<name>(key, params) -> list[(reply_key, payload_bytes)]``, where
    ``params`` are the selector's parameters (``key?since=12;limit=500``)."""

    key: str


def timer(period_s: float) -> Callable:
    """Mark a method as a timer firing every ``period_s`` of mission time."""
    if not period_s > 0:
        raise ValueError(f"timer period must be > 0 s, got {period_s}")

    def mark(fn):
        fn._oboat_period_s = float(period_s)
        return fn

    return mark


class Job:
    """A declared long computation of an operator (a model fit, a stage plan).

    Made by :meth:`Operator.job`. The operator calls :meth:`charge` once it
    knows the work really happened and how big it was; a binding that runs
    simulated time (lockstep) then charges mission time for it from the
    mission's cost model (``mission.compute``, docs/simulator.md).
    """

    def __init__(self, kind: str):
        self.kind = kind
        self.charged = False
        self.samples = 0

    def charge(self, samples: int = 0) -> None:
        """The job ran, on ``samples`` samples (what its cost grows with)."""
        self.charged = True
        self.samples = int(samples)


class Binding:
    """What a running operator needs from its host; implemented by the runtime and the harness."""

    #: True where the runtime advances mission time itself (lockstep): an
    #: operator that is a clock source steps in mission time, not against the wall.
    clock_driven = False
    #: False where no other instance can take over (lockstep): snapshots are not made.
    hands_over = True

    @contextlib.contextmanager
    def job(self, kind: str):
        """A long computation (see :class:`Job`); costs nothing where time is real."""
        yield Job(kind)

    def now(self) -> float:  # pragma: no cover - interface
        raise NotImplementedError

    def sleep(self, dt_s: float) -> bool:  # pragma: no cover - interface
        raise NotImplementedError

    def publish(self, output: str, msg: Any) -> None:  # pragma: no cover - interface
        raise NotImplementedError

    def save_state(self, state: Any) -> None:  # pragma: no cover - interface
        raise NotImplementedError

    def background(self, fn: Callable[[], None], name: str) -> None:  # pragma: no cover
        raise NotImplementedError

    def query(self, key: str, params: dict, timeout_s: float) -> list:  # pragma: no cover
        raise NotImplementedError

    @property
    def stopping(self) -> bool:  # pragma: no cover - interface
        raise NotImplementedError


class Operator:
    """Base class of every operator.

    Subclasses set ``Params``, ``inputs``, ``outputs`` (and optionally
    ``State``), and define ``on_<input>`` callbacks and ``@timer`` methods.
    """

    Params: ClassVar[type] = NoParams
    State: ClassVar[Optional[type]] = None
    inputs: ClassVar[dict[str, Input]] = {}
    outputs: ClassVar[dict[str, Output]] = {}
    queryables: ClassVar[dict[str, Queryable]] = {}
    #: Run the input handlers, snapshot merges and query handlers on a thread
    #: of the operator's own, in arrival order, instead of on Zenoh's threads.
    #: For operators whose handlers can take seconds (a model fit, a plan): a
    #: Zenoh thread held that long stops the session reading its link, the
    #: link is dropped after its lease, and the operator's liveliness token
    #: with it, so a standby would take over from a live instance.
    own_thread: ClassVar[bool] = False

    def __init__(self, *, name: str, boat: str, host: str, params: Any, seed: int,
                 binding: Binding, placement: Sequence[str] = (),
                 mission: Optional[MissionContext] = None):
        self.name = name
        self.boat = boat
        self.host = host
        #: The hosts this operator is placed on, in preference order (this host alone if one).
        self.placement = list(placement) or [host]
        self.params = params
        if mission is None:
            mission = MissionContext(seed=seed)
        elif seed != mission.seed:  # one seed: the lake's shape and the clustering agree
            raise ValueError(f"seed {seed} is not the mission's seed {mission.seed}")
        #: The mission's declarations (area, boat, seed): :class:`MissionContext`.
        self.mission = mission
        self.seed = mission.seed
        self.lock = threading.RLock()
        self.dropped: dict[str, int] = {}
        self.log = logging.getLogger(f"oboat.{name}")
        self._binding = binding

    # ------------------------------------------------------------ declarations
    @classmethod
    def timers(cls) -> dict[str, float]:
        """Timer method names -> period (s of mission time)."""
        out = {}
        for attr in dir(cls):
            fn = getattr(cls, attr, None)
            period = getattr(fn, "_oboat_period_s", None)
            if period is not None:
                out[attr] = period
        return out

    @classmethod
    def inputs_for(cls, params: Any) -> dict[str, Input]:
        """The inputs subscribed with these parameters (default: every declared one).

        An operator that needs an input only in some set-ups leaves it out
        here, so its process is not woken by messages it would throw away.
        """
        return cls.inputs

    @classmethod
    def mission_files(cls, params: Any) -> list[str]:
        """Files this operator writes for one mission (default: none).

        ``oboat run`` moves an existing one aside before it starts the
        operator, so that a new mission does not append to an earlier one's.
        """
        return []

    @classmethod
    def check_declarations(cls) -> None:
        """Raise TypeError when a declared input has no ``on_<name>`` callback."""
        for name, inp in cls.inputs.items():
            handler = inp.handler or name
            if not callable(getattr(cls, f"on_{handler}", None)):
                raise TypeError(f"{cls.__name__}: input {name!r} has no on_{handler} method")
        for name in cls.queryables:
            if not callable(getattr(cls, f"on_query_{name}", None)):
                raise TypeError(f"{cls.__name__}: queryable {name!r} has no on_query_{name} method")
        if not (isinstance(cls.Params, type) and issubclass(cls.Params, msgspec.Struct)):
            raise TypeError(f"{cls.__name__}: Params must be a msgspec Struct")

    @classmethod
    def decode_params(cls, raw: Optional[dict]) -> Any:
        """Decode the dataflow's ``with:`` mapping into ``Params`` (raises on bad fields)."""
        return msgspec.convert(raw or {}, cls.Params)

    @classmethod
    def check(cls, params: Any, mission: MissionContext) -> None:
        """Check what decoded parameters mean; raise :class:`ParamError` when they cannot work.

        Called by ``oboat check`` and by the worker before the operator
        starts, so a configuration that would fail in ``start()`` (a lake
        name that resolves to nothing, a GeoJSON that does not parse, a port
        URL of an unknown scheme) is reported before any mission runs. It
        reads files but opens no port and starts nothing. ``mission`` holds
        the mission's declarations (seed, area, boat). The default accepts
        everything the ``Params`` type does.
        """

    @classmethod
    def wall_limit_s(cls, params: Any, mission: MissionContext) -> Optional[float]:
        """The longest wall time (s) the mission can need for this operator, or
        None when it sets no limit (the default). ``oboat run`` derives the
        mission's default ``timeout_s`` from it (``launcher.mission_timeout_s``);
        ``mission`` holds the mission's declarations (the boat's battery)."""
        return None

    # -------------------------------------------------------------- lifecycle
    def start(self) -> None:
        """Called once before any input or timer.

        A ``ValueError`` raised here is a configuration error: the worker
        exits with ``EXIT_CONFIG`` and the mission ends. Any other exception
        is a crash of this run, restarted with back-off (docs/runtime.md).
        """

    def stop(self) -> None:
        """Called once at shutdown, after the last callback."""

    def snapshot(self) -> Any:
        """Return the state to hand over (an instance of ``State``)."""
        return None

    def restore(self, state: Any) -> None:
        """Take over from a snapshot made by another instance."""

    def merge(self, state: Any) -> None:
        """Reconcile with another instance that was active at the same time.

        Called on the active instance with a snapshot from another host's
        instance, which only happens after a partition (both sides elected
        themselves while the link was cut) or during a handover. The default
        keeps this instance's own state; operators whose state the other side
        may have advanced meanwhile override it (idempotent: the same state
        may arrive twice).
        """

    # --------------------------------------------------------------- services
    def now(self) -> float:
        """Mission time, seconds."""
        return self._binding.now()

    def sleep(self, dt_s: float) -> bool:
        """Sleep ``dt_s`` of mission time; False when the operator is stopping."""
        return self._binding.sleep(dt_s)

    def publish(self, output: str, msg: Any) -> None:
        """Publish ``msg`` on the declared output ``output`` (thread-safe)."""
        self._binding.publish(output, msg)

    def save_state(self) -> None:
        """Publish a snapshot of the current state for standby instances."""
        if self.State is not None and self._binding.hands_over:
            self._binding.save_state(self.snapshot())

    def job(self, kind: str):
        """Context manager around a long computation (a fit, a plan) of kind ``kind``.

        ``with self.job("habitat-fit") as job: ...; job.charge(samples=n)``.
        In lockstep the operator is then busy for the modelled cost of the
        job in mission time: what it publishes after the job, and what it
        receives meanwhile, comes that much later, as on a real computer.
        """
        return self._binding.job(kind)

    @property
    def clock_driven(self) -> bool:
        """True in lockstep, where the runtime advances mission time."""
        return self._binding.clock_driven

    def background(self, fn: Callable[[], None], name: str = "") -> None:
        """Run ``fn`` in its own thread; it should return when ``self.stopping``."""
        self._binding.background(fn, name or fn.__name__)

    def query(self, key: str, params: Optional[dict] = None, timeout_s: float = 5.0) -> list:
        """Query ``key`` (relative or absolute); returns ``[(reply_key, payload_bytes)]``.

        Blocking: call it from a ``background`` thread, not a callback.
        """
        return self._binding.query(key, params or {}, timeout_s)

    @property
    def stopping(self) -> bool:
        return self._binding.stopping


def find_operator(module: Any) -> type[Operator]:
    """The ``OPERATOR`` class of an operator module."""
    cls = getattr(module, "OPERATOR", None)
    if not (isinstance(cls, type) and issubclass(cls, Operator)):
        raise TypeError(
            f"module {module.__name__} has no OPERATOR = <Operator subclass>"
        )
    return cls
