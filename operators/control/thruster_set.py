"""Which thrusters the pilot uses: failure detection bookkeeping and reconfiguration.

:class:`ThrusterSet` is pure: it holds the boat's thrust matrix and limits,
the two failure detectors (``redundancy``), the failed thrusters, the active
set and its facing direction, and re-admits every thruster when no working
set is left for a while. The pilot restarts its heading control whenever a
call here reports a new active set.
"""

from __future__ import annotations

import math
from typing import Optional

import numpy as np

from oboat.messages import ThrusterStatus
from operators.domain.boat import Boat, thrust_matrix

from .allocation import ThrustAllocator, facing_direction
from .events import Events
from .redundancy import (EscFailureDetector, EscParams, MotionFailureDetector, MotionParams,
                         choose_active_set)


class ThrusterSet:
    """The thrusters in use and the verdicts on them.

    Parameters
    ----------
    description : Boat
        Thrusters (thrust matrix and limits) and hull (the motion test's model).
    active_thrusters : list of int
        The set used while every thruster works (and after a re-admission).
    esc, motion : EscParams, MotionParams
    retry_after_s : float
        With no working set left, re-admit every thruster after this long (s; 0 = never).
    events : Events
    """

    def __init__(self, description: Boat, active_thrusters: list[int], esc: EscParams,
                 motion: MotionParams, retry_after_s: float, events: Events):
        self.B = thrust_matrix(description.thrusters)
        n = self.B.shape[1]
        self.t_min = np.array([t.min_thrust_n for t in description.thrusters], dtype=float)
        self.t_max = np.array([t.max_thrust_n for t in description.thrusters], dtype=float)
        self.allocator = ThrustAllocator(self.B, self.t_min, self.t_max)
        if max(active_thrusters) >= n:
            raise ValueError(f"active_thrusters {active_thrusters} but only {n} thrusters")
        self.default_active = sorted(active_thrusters)
        self.retry_after_s = retry_after_s
        self.events = events
        self.esc = EscFailureDetector(n, esc)
        self.motion = MotionFailureDetector(self.B, motion, description.hull)
        self.failed: set[int] = set()
        self.active: Optional[list[int]] = list(self.default_active)
        self._no_set_since: Optional[float] = None
        self.offset_rad = self.facing(self.active, 0.0)
        self.last_telemetry_t: Optional[float] = None

    def facing(self, active, prefer_rad: float) -> float:
        """Body angle (rad) the set ``active`` pushes along."""
        return facing_direction(self.B, self.t_min, self.t_max, active, prefer_rad)[0]

    def fail(self, k: int, why: str) -> bool:
        """Declare thruster ``k`` failed; True when a new active set was chosen."""
        if k in self.failed:
            return False
        self.failed.add(k)
        self.events.add("thruster_failure", f"thruster {k} failed ({why})")
        n = self.B.shape[1]
        healthy = [i for i in range(n) if i not in self.failed]
        new = choose_active_set(self.B, self.t_min, self.t_max, healthy, self.active or [],
                                self.offset_rad)
        if new is None:
            self.active = None
            self.events.add("failsafe",
                            f"no working thruster set left (failed {sorted(self.failed)})")
            return False
        if new == self.active:
            return False
        self.active = new
        self.offset_rad = self.facing(new, self.offset_rad)
        self.motion.reset()
        self.events.add("reconfigured", f"active thrusters {new}; they face "
                        f"{math.degrees(self.offset_rad):.0f} deg from the bow")
        return True

    def retry(self, t_s: float) -> bool:
        """With no working set left, re-admit every failed thruster after ``retry_after_s``.

        A stopped boat has nothing to lose by trying, and the verdicts may be
        wrong: a motor link outage or late data look like dead thrusters to
        the motion test, and a fouled propeller can clear. A thruster that is
        really dead is declared failed again by the detectors. True when
        re-admitted (a new active set).
        """
        if self._no_set_since is None:
            self._no_set_since = t_s
        if not self.retry_after_s > 0 or t_s - self._no_set_since < self.retry_after_s:
            return False
        failed = sorted(self.failed)
        self.failed.clear()
        self.esc.failed.clear()
        self.esc.score_s[:] = 0.0
        self.motion.reset()
        self._no_set_since = None
        self.active = list(self.default_active)
        self.offset_rad = self.facing(self.active, 0.0)
        self.events.add("reconfigured", f"no working set for {self.retry_after_s:.0f} s: "
                        f"thrusters {failed} re-admitted, active thrusters {self.active}")
        return True

    def on_telemetry(self, status: ThrusterStatus, t: float, last_thrust: np.ndarray) -> bool:
        """ESC telemetry judged against the command it answers (else ``last_thrust``);
        True when a new active set was chosen."""
        self.last_telemetry_t = t
        cmd = status.commanded_n if len(status.commanded_n) == len(last_thrust) else last_thrust
        changed = False
        for k in self.esc.update(t, cmd, status.rpm, status.current_a):
            changed |= self.fail(k, "ESC telemetry: no rpm/current for the command")
        return changed

    def motion_test(self, t_s: float, heading_rad: float, thrust: np.ndarray,
                    telemetry_timeout_s: float) -> bool:
        """Run the motion test while ESC telemetry is stale, then log the command
        (it applies from ``t_s`` on); True when a new active set was chosen."""
        changed = False
        telemetry_fresh = self.last_telemetry_t is not None and \
            t_s - self.last_telemetry_t <= telemetry_timeout_s
        if not telemetry_fresh and self.active:
            k = self.motion.update(t_s, self.active)
            if k is not None:
                changed = self.fail(
                    k, f"motion: lost {100 * self.motion.loss[k]:.0f} % of its thrust")
        self.motion.command(t_s, heading_rad, thrust)
        return changed
