"""Small operators the runtime tests run as real processes."""

import os

import msgspec

from oboat.messages import Ping
from oboat.operator import Input, Operator, Output, timer


class SourceParams(msgspec.Struct, frozen=True, forbid_unknown_fields=True):
    rate_hz: float = 50.0
    crash_after: int = 0  # exit the process (code 3) after this many messages; 0 = never

    def __post_init__(self):
        if self.rate_hz <= 0:
            raise ValueError("rate_hz must be > 0")


class Source(Operator):
    """Publishes Ping on test/ping at rate_hz."""

    Params = SourceParams
    outputs = {"ping": Output("test/ping", Ping)}

    def start(self):
        self.seq = 0
        self.background(self.loop)

    def loop(self):
        while self.sleep(1.0 / self.params.rate_hz):
            self.seq += 1
            self.publish("ping", Ping(boat=self.boat, t=self.now(), seq=self.seq, sent_ns=0))
            if self.params.crash_after and self.seq >= self.params.crash_after:
                os._exit(3)


class Relay(Operator):
    """Echoes test/ping to test/pong (same seq)."""

    inputs = {"ping": Input("test/ping", Ping)}
    outputs = {"pong": Output("test/pong", Ping)}

    def on_ping(self, msg: Ping):
        self.publish("pong", msg)


class Ticker(Operator):
    """Publishes a Ping every 0.1 s of mission time from a timer; keeps a counter as state."""

    State = Ping
    outputs = {"tick": Output("test/tick", Ping)}

    def start(self):
        if not hasattr(self, "seq"):
            self.seq = 0

    def restore(self, state: Ping):
        self.seq = state.seq

    def snapshot(self):
        return Ping(boat=self.boat, t=self.now(), seq=self.seq, sent_ns=0)

    @timer(0.1)
    def tick(self):
        self.seq += 1
        self.publish("tick", Ping(boat=self.boat, t=self.now(), seq=self.seq, sent_ns=0, data=self.host.encode()))
        self.save_state()


OPERATOR = Relay


class Announcer(Operator):
    """Publishes Ping seq 1..3 once at start on test/state, kept in a cache of 1."""

    outputs = {"state": Output("test/state", Ping, history=1)}

    def start(self):
        for seq in (1, 2, 3):
            self.publish("state", Ping(boat=self.boat, t=float(seq), seq=seq, sent_ns=0))


class Follower(Operator):
    """Keeps every test/state Ping it is given (a history input)."""

    inputs = {"state": Input("test/state", Ping, history=True)}

    def start(self):
        self.seen: list[int] = []

    def on_state(self, msg: Ping):
        self.seen.append(msg.seq)


class Merger(Ticker):
    """A Ticker that takes the higher count of another active instance's snapshot."""

    def start(self):
        super().start()
        self.merged: list[int] = []

    def merge(self, state: Ping):
        self.merged.append(state.seq)
        self.seq = max(self.seq, state.seq)


class Dispatcher(Operator):
    """A fleet-wide op: each Ping on test/ping is sent on to the boat it names (``per_boat``)."""

    inputs = {"ping": Input("test/ping", Ping)}
    outputs = {"order": Output("test/order", Ping, history=1, per_boat=True)}

    def on_ping(self, msg: Ping):
        # The payload names the boat: b<seq>, or an invalid id for seq 0.
        self.publish("order", msgspec.structs.replace(msg, boat=f"b{msg.seq}" if msg.seq else "B!"))


class FailingParams(msgspec.Struct, frozen=True, forbid_unknown_fields=True):
    #: What start() raises: "value" (a configuration error), "os" (a port busy), "" (none).
    fail_with: str = "value"
    #: Rejected by ``check`` (the meaning check before start) when True.
    reject: bool = False
    #: ``check`` asks for a declared ``mission.area`` when True.
    need_area: bool = False


class Failing(Operator):
    """An operator whose start() fails half-way (``_wake`` is made after the failure)."""

    Params = FailingParams
    outputs = {"tick": Output("test/tick", Ping)}

    @classmethod
    def check(cls, params: FailingParams, mission) -> None:
        from oboat.operator import ParamError

        if params.reject:
            raise ParamError("reject", "this operator refuses to run")
        if params.need_area and mission.area is None:
            raise ParamError("mission.area", "no survey area declared")

    def start(self):
        if self.params.fail_with == "value":
            raise ValueError("no lake 'demoo'")
        if self.params.fail_with == "os":
            raise OSError(98, "Address already in use")
        self._wake = True

    def stop(self):
        assert self._wake  # an AttributeError when stop() follows a failed start()


class FailingInit(Failing):
    """An operator whose constructor fails (the planner loads its lake there)."""

    def __init__(self, **kw):
        super().__init__(**kw)
        raise ValueError("area polygon is invalid")
