"""Key-expression matching for the recorder's include/exclude patterns.

Zenoh's wildcard rules on ``/``-separated chunks: ``*`` matches exactly one
chunk, ``**`` matches zero or more chunks, any other chunk matches itself.
(Partial-chunk wildcards such as ``a*b`` are not used by Oboat's keys.)
"""

from __future__ import annotations

from functools import lru_cache


@lru_cache(maxsize=4096)
def key_matches(pattern: str, key: str) -> bool:
    """True when the concrete ``key`` matches the key expression ``pattern``."""
    return _match(tuple(pattern.split("/")), tuple(key.split("/")))


def _match(pat: tuple, key: tuple) -> bool:
    if not pat:
        return not key
    head = pat[0]
    if head == "**":
        # Zero chunks, or swallow one and try again.
        return _match(pat[1:], key) or (bool(key) and _match(pat, key[1:]))
    if not key:
        return False
    return (head == "*" or head == key[0]) and _match(pat[1:], key[1:])


class KeyFilter:
    """Keep a key when it matches some ``include`` pattern and no ``exclude`` one.

    Parameters
    ----------
    include, exclude : sequence of str
        Absolute key expressions (``oboat/b1/sensor/**``).
    """

    def __init__(self, include, exclude):
        self.include = tuple(include)
        self.exclude = tuple(exclude)
        self._verdicts: dict[str, bool] = {}  # a mission has a few dozen keys

    def __call__(self, key: str) -> bool:
        verdict = self._verdicts.get(key)
        if verdict is None:
            verdict = any(key_matches(p, key) for p in self.include) and not any(
                key_matches(p, key) for p in self.exclude)
            if len(self._verdicts) >= 4096:
                self._verdicts.clear()  # bounded, whatever keys arrive
            self._verdicts[key] = verdict
        return verdict
