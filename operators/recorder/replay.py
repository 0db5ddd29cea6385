"""Replay schedule: a mission store read back as a time-ordered stream of messages.

Pure: reads a :class:`~operators.recorder.store.MissionStore` and does
arithmetic on mission times; no Zenoh, no operator API, no clock. The
replay operator (``replay_op.py``) paces through what this yields.
"""

from __future__ import annotations

from collections import Counter
from typing import Any, Iterable, Iterator, Optional, Sequence

import msgspec

from oboat import keys

from .keyfilter import KeyFilter, key_matches
from .store import MissionStore

#: Recorded keys replayed by default (relative to ``oboat/<boat>/``).
DEFAULT_KEYS = ("sensor/**", "state/nav")
#: Keys the re-run operators produce themselves (planner, habitat, pilot
#: commands) or that belong to the runtime/simulator: never replayed,
#: whatever ``keys`` asks for — a replayed plan beside a re-computed one
#: would make the re-run meaningless.
PRODUCED_KEYS = ("state/mission", "plan/**", "habitat/**", "cmd/**", "sim/**", "op/**")


class ReplayItem(msgspec.Struct, frozen=True):
    """One message to replay: its mission time (s), key relative to its boat, and the message."""

    t: float
    key: str
    msg: Any


def check_patterns(patterns: Sequence[str]) -> None:
    """Raise ValueError unless every pattern is a relative key expression.

    Absolute patterns are refused: the replay publishes on its own boat's keys.
    """
    if not patterns:
        raise ValueError("keys must list at least one key pattern")
    for p in patterns:
        if p.startswith(keys.ROOT + "/"):
            raise ValueError(f"key pattern {p!r} must be relative to oboat/<boat>/")
        try:
            keys.resolve("b1", p)
        except ValueError as exc:
            raise ValueError(f"bad key pattern {p!r}: {exc}") from None


def is_produced(rel_key: str) -> bool:
    """True when ``rel_key`` is one of :data:`PRODUCED_KEYS` (never replayed)."""
    return any(key_matches(p, rel_key) for p in PRODUCED_KEYS)


def iter_schedule(store: MissionStore, boat: str, patterns: Sequence[str] = DEFAULT_KEYS,
                  skipped: Optional[Counter] = None, t_min: Optional[float] = None
                  ) -> Iterator[ReplayItem]:
    """The boat's recorded messages on ``patterns``, in mission-time order (then arrival).

    Parameters
    ----------
    store : MissionStore
        An open store (read in the caller's thread, lazily).
    boat : str
        The recorded boat whose messages are replayed.
    patterns : sequence of str
        Key patterns relative to ``oboat/<boat>/``; :data:`PRODUCED_KEYS`
        are dropped even when a pattern matches them.
    skipped : Counter, optional
        Counts the dropped messages by relative key.
    t_min : float, optional
        Skip messages before this mission time (s).
    """
    check_patterns(patterns)
    prefix = f"{keys.ROOT}/{keys.check_id(boat, 'boat id')}/"
    keep = KeyFilter(tuple(patterns), PRODUCED_KEYS)
    for rec in store.records(key_glob=prefix + "*", t_min=t_min):
        rel = rec.key[len(prefix):]
        if keep(rel):
            yield ReplayItem(float(rec.msg.t), rel, rec.msg)
        elif skipped is not None:
            skipped[rel] += 1


def read_schedule(store: MissionStore, boat: str, patterns: Sequence[str] = DEFAULT_KEYS,
                  skipped: Optional[Counter] = None) -> list[ReplayItem]:
    """:func:`iter_schedule` as a list (small stores, tests)."""
    return list(iter_schedule(store, boat, patterns, skipped))


def mission_time_s(t0_s: float, wall0_s: float, wall_now_s: float, speedup: float) -> float:
    """Mission time reached after ``wall_now_s - wall0_s`` wall seconds at ``speedup``."""
    return t0_s + max(0.0, wall_now_s - wall0_s) * speedup


def wall_until_s(t0_s: float, wall0_s: float, t_s: float, speedup: float) -> float:
    """Wall time (s, same origin as ``wall0_s``) at which mission time ``t_s`` is reached."""
    return wall0_s + (t_s - t0_s) / speedup


def output_for(rel_key: str, outputs: Iterable[tuple[str, str]]) -> Optional[str]:
    """The output name declared for a relative key, from ``(name, key)`` pairs, or None."""
    for name, key in outputs:
        if key == rel_key:
            return name
    return None
