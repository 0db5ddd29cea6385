"""Seeded random instances of every catalogue message (for store and export tests)."""

from __future__ import annotations

import numpy as np
import msgspec

from oboat.messages import ALL_TYPES

_WORDS = ("alpha", "b1", "north bay", "fish, \"quoted\"", "", "ø-unicode", "line\nbreak")


def _value(t, rng: np.random.Generator, depth: int = 0):
    mi = msgspec.inspect
    if isinstance(t, mi.UnionType):
        opts = list(t.types)
        return _value(opts[rng.integers(len(opts))], rng, depth)
    if isinstance(t, mi.NoneType):
        return None
    if isinstance(t, mi.BoolType):
        return bool(rng.integers(2))
    if isinstance(t, mi.IntType):
        return int(rng.integers(-1000, 1000))
    if isinstance(t, mi.FloatType):
        return float(rng.normal(0, 100))
    if isinstance(t, mi.StrType):
        return _WORDS[rng.integers(len(_WORDS))]
    if isinstance(t, mi.BytesType):
        return bytes(rng.integers(0, 256, rng.integers(0, 12)).astype(np.uint8))
    if isinstance(t, mi.LiteralType):
        return t.values[rng.integers(len(t.values))]
    if isinstance(t, mi.ListType):
        return [_value(t.item_type, rng, depth + 1) for _ in range(rng.integers(0, 4))]
    if isinstance(t, mi.DictType):
        return {f"k{i}": _value(t.value_type, rng, depth + 1) for i in range(rng.integers(0, 3))}
    if isinstance(t, mi.StructType):
        return _struct(t.cls, rng, depth + 1)
    raise TypeError(f"no generator for {t}")


def _struct(cls, rng, depth=0, **fixed):
    kw = {}
    for f in msgspec.inspect.type_info(cls).fields:
        kw[f.name] = fixed[f.name] if f.name in fixed else _value(f.type, rng, depth)
    return cls(**kw)


def random_message(rng: np.random.Generator, cls=None, *, boat: str = "b1", t: float = None):
    """A random instance of ``cls`` (default: a random catalogue type)."""
    cls = cls or ALL_TYPES[rng.integers(len(ALL_TYPES))]
    t = float(np.round(rng.uniform(0, 1000), 3)) if t is None else t
    return _struct(cls, rng, boat=boat, t=t)


def key_for(msg) -> str:
    """A plausible key for a message (deterministic per type)."""
    return f"oboat/{msg.boat}/test/{type(msg).__name__.lower()}"
