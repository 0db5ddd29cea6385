"""The pilot's events: (kind, text) pairs its parts raise, taken by the operator."""

from __future__ import annotations


class Events:
    """Events in the order they were raised, until taken."""

    def __init__(self):
        self._items: list[tuple[str, str]] = []

    def add(self, kind: str, text: str) -> None:
        self._items.append((kind, text))

    def take(self) -> list[tuple[str, str]]:
        """The events raised since the last take, and clear them."""
        items, self._items = self._items, []
        return items
