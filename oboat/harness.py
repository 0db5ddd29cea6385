"""Run an operator in-process with a manual clock: scripted inputs, captured outputs."""

from __future__ import annotations

import threading
from typing import Any, Callable, Optional, Sequence

from .operator import Binding, MissionContext, Operator


def seed_of(seed: Optional[int], mission: Optional[MissionContext]) -> int:
    """The seed given, else the mission's (the operator refuses two that differ)."""
    if seed is not None:
        return seed
    return mission.seed if mission is not None else 0


class Harness(Binding):
    """An in-process binding for tests (no Zenoh).

    Parameters
    ----------
    cls : Operator subclass
    params : dict, optional
        The dataflow's ``with:`` mapping.
    boat, host, name : str
    seed : int, optional
        The mission's seed; default ``mission.seed``, else 0.
    t0_s : float
        Mission time at start.
    mission : MissionContext, optional
        The mission's declarations (area, boat); default: the seed alone.
    """

    def __init__(self, cls: type[Operator], params: Optional[dict] = None, *,
                 boat: str = "b1", host: str = "test", name: str = "",
                 seed: Optional[int] = None, t0_s: float = 0.0, placement: Sequence[str] = (),
                 mission: Optional[MissionContext] = None):
        cls.check_declarations()
        self.cls = cls
        self._t = float(t0_s)
        self._cv = threading.Condition()
        self._stop = threading.Event()
        self._threads: list[threading.Thread] = []
        self.published: dict[str, list[Any]] = {k: [] for k in cls.outputs}
        self.states: list[Any] = []
        self.op = cls(name=name or cls.__name__.lower(), boat=boat, host=host,
                      params=cls.decode_params(params), seed=seed_of(seed, mission), binding=self,
                      placement=placement, mission=mission)
        self._next_fire = {m: self._t + p for m, p in cls.timers().items()}

    # Binding -------------------------------------------------------------
    def now(self) -> float:
        with self._cv:
            return self._t

    def sleep(self, dt_s: float) -> bool:
        with self._cv:
            until = self._t + dt_s
            while self._t < until and not self._stop.is_set():
                self._cv.wait(0.05)
        return not self._stop.is_set()

    def publish(self, output: str, msg: Any) -> None:
        if output not in self.published:
            raise KeyError(f"{self.cls.__name__} has no output {output!r}")
        want = self.cls.outputs[output].type
        if isinstance(want, type) and not isinstance(msg, want):
            raise TypeError(f"output {output!r} takes {want.__name__}, got {type(msg).__name__}")
        with self._cv:
            self.published[output].append(msg)
            self._cv.notify_all()

    def save_state(self, state: Any) -> None:
        self.states.append(state)

    def background(self, fn: Callable[[], None], name: str) -> None:
        th = threading.Thread(target=fn, name=name, daemon=True)
        self._threads.append(th)
        th.start()

    @property
    def stopping(self) -> bool:
        return self._stop.is_set()

    # Test driver ---------------------------------------------------------
    def start(self) -> "Harness":
        with self.op.lock:
            self.op.start()
        return self

    def feed(self, input_name: str, msg: Any, key: Optional[str] = None) -> None:
        """Deliver ``msg`` to ``on_<input_name>`` as the runtime would.

        ``key`` is the sample's key for a ``with_key`` input (default: the
        input's key resolved for the operator's boat).
        """
        inputs = self.cls.inputs_for(self.op.params)
        if input_name not in inputs:
            raise KeyError(f"{self.cls.__name__} has no input {input_name!r} with these parameters")
        inp = inputs[input_name]
        handler = getattr(self.op, f"on_{inp.handler or input_name}")
        with self.op.lock:
            if inp.with_key:
                from .keys import resolve

                handler(msg, key or resolve(self.op.boat, inp.key))
            else:
                handler(msg)

    def advance(self, dt_s: float, step_s: Optional[float] = None) -> None:
        """Advance mission time by ``dt_s``, firing due timers in time order."""
        end = self._t + dt_s
        while True:
            due = [(t, m) for m, t in self._next_fire.items() if t <= end]
            if not due:
                break
            t, method = min(due)
            with self._cv:
                self._t = max(self._t, t)
                self._cv.notify_all()
            self._next_fire[method] = t + self.cls.timers()[method]
            with self.op.lock:
                getattr(self.op, method)()
        with self._cv:
            self._t = end
            self._cv.notify_all()

    def jump(self, t_s: float) -> None:
        """Set mission time to ``t_s`` without firing the timers due before it
        (what a SimClock does at its first tick); each fires next at ``t_s``."""
        with self._cv:
            self._t = max(self._t, float(t_s))
            self._cv.notify_all()
        self._next_fire = {m: max(t, self._t) for m, t in self._next_fire.items()}

    def wait_published(self, output: str, count: int, timeout_s: float = 5.0) -> list[Any]:
        """Wait (wall time) until ``output`` has ``count`` messages; raise on timeout."""
        with self._cv:
            ok = self._cv.wait_for(lambda: len(self.published[output]) >= count, timeout_s)
        if not ok:
            raise TimeoutError(f"{output!r}: {len(self.published[output])} of {count} messages")
        return self.published[output]

    def stop(self) -> None:
        self._stop.set()
        with self._cv:
            self._cv.notify_all()
        for th in self._threads:
            th.join(timeout=2.0)
        with self.op.lock:
            self.op.stop()
