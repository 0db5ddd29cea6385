"""Key-expression builders and validation (DESIGN §3).

All traffic of one boat lives under ``oboat/<boat>/``. Ids (boat, operator,
host) are lower-case words: letters, digits, ``-`` and ``_``, starting with a
letter, at most 32 characters. ``fleet`` is reserved for fleet-wide keys.
"""

from __future__ import annotations

import re

ROOT = "oboat"
FLEET = "fleet"
_ID = re.compile(r"^[a-z][a-z0-9_-]{0,31}$")
_CHUNK = re.compile(r"^([a-z0-9_-]+|\*|\*\*)$")


class KeyError_(ValueError):
    """A malformed key expression or id."""


def check_id(value: str, what: str = "id") -> str:
    """Return ``value`` if it is a valid id, else raise with a clear message."""
    if not isinstance(value, str) or not _ID.match(value):
        raise KeyError_(
            f"bad {what} {value!r}: expected a lower-case word of letters, digits, "
            "'-' or '_', starting with a letter, at most 32 characters"
        )
    return value


def check_boat(boat: str) -> str:
    """Validate a boat id (``*`` allowed for subscriptions across the fleet)."""
    if boat == "*":
        return boat
    return check_id(boat, "boat id")


def check_suffix(suffix: str) -> str:
    """Validate a relative key such as ``sensor/gps`` or ``habitat/**``."""
    chunks = suffix.split("/")
    if not suffix or any(not _CHUNK.match(c) for c in chunks):
        raise KeyError_(
            f"bad key {suffix!r}: chunks must be lower-case words, '*' or '**', "
            "separated by single '/'"
        )
    return suffix


_SELECTOR_CHUNK = re.compile(r"^(\*\*|@?[a-z0-9_$*-]+)$")


def check_selector(expr: str) -> str:
    """Validate a key expression typed by a user (``oboat echo oboat/*/sensor/gps``):
    chunks are lower-case words, ``*``, ``**`` or ``$*`` patterns, as Oboat publishes
    nothing else; Zenoh's own syntax is checked by Zenoh."""
    chunks = expr.split("/") if isinstance(expr, str) else [""]
    bad = [c for c in chunks if not _SELECTOR_CHUNK.match(c)]
    if bad:
        raise KeyError_(
            f"bad key expression {expr!r}: chunk {bad[0]!r} is not a lower-case word, '*' or '**' "
            "(e.g. oboat/*/sensor/gps)")
    return expr


def boat_key(boat: str, suffix: str) -> str:
    """``oboat/<boat>/<suffix>``."""
    return f"{ROOT}/{check_boat(boat)}/{check_suffix(suffix)}"


def sensor(boat: str, name: str) -> str:
    return boat_key(boat, f"sensor/{check_id(name, 'sensor name')}")


def cmd(boat: str, name: str) -> str:
    return boat_key(boat, f"cmd/{check_id(name, 'command name')}")


def state(boat: str, name: str) -> str:
    return boat_key(boat, f"state/{check_id(name, 'state name')}")


def op_token(boat: str, operator: str, host: str) -> str:
    """Liveliness token of a running operator: ``oboat/<boat>/op/<operator>/<host>``."""
    return f"{ROOT}/{check_boat(boat)}/op/{check_id(operator, 'operator id')}/{check_id(host, 'host name')}"


def op_service(boat: str, operator: str, host: str, what: str) -> str:
    """Queryable/publication of a running instance: ``…/op/<operator>/<host>/@<what>``.

    The ``@`` chunk keeps these keys out of ``op/<operator>/*`` liveliness
    queries (verbatim chunks only match themselves).
    """
    return f"{op_token(boat, operator, host)}/@{check_id(what, 'service')}"


def snapshot(boat: str, operator: str) -> str:
    """Where an operator's active instance publishes its state snapshots."""
    return f"{ROOT}/{check_boat(boat)}/op/{check_id(operator, 'operator id')}/@snapshot"


def resolve(boat: str, key: str) -> str:
    """Resolve an operator's key: absolute (``oboat/...``) or relative to its boat."""
    if key.startswith(ROOT + "/"):
        check_suffix(key[len(ROOT) + 1 :])
        return key
    return boat_key(boat, key)


def parse_op_token(key: str) -> tuple[str, str, str]:
    """``oboat/<boat>/op/<operator>/<host>`` -> (boat, operator, host)."""
    parts = key.split("/")
    if len(parts) != 5 or parts[0] != ROOT or parts[2] != "op":
        raise KeyError_(f"not an operator liveliness key: {key!r}")
    return parts[1], parts[3], parts[4]


def boat_of(key: str) -> str:
    """The boat segment of an ``oboat/<boat>/...`` key."""
    parts = key.split("/")
    if len(parts) < 2 or parts[0] != ROOT:
        raise KeyError_(f"not an oboat key: {key!r}")
    return parts[1]
