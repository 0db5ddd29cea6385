"""Read gpsd's regression reports (``NAME.log.chk``) as per-epoch reference fixes.

gpsd prints a TPV after many sentences of one epoch, refining it as more
sentences arrive. The reference for an epoch is gpsd's *last* TPV of it;
an epoch is keyed by the UTC time of day of the newest sentence that
carried one (GSA/VTG/GSV carry none and belong to the current epoch).
"""

from __future__ import annotations

import calendar
import json
import os
from dataclasses import dataclass
from pathlib import Path
from typing import Optional

#: Where each time-bearing sentence type keeps its hhmmss field (field index after the address).
TIME_FIELD = {"GGA": 0, "RMC": 0, "GLL": 4, "ZDA": 0, "GST": 0, "GBS": 0, "GNS": 0}
PROPRIETARY_TIME_FIELD = {"PGRMF": 3}

DATA_DIR = Path(__file__).resolve().parents[2] / ".." / "shared" / "data" / "nmea"
FIELD_DIR = DATA_DIR.parent / "nmea-field"


def require_shared(path: Path) -> Path:
    """``path`` in ``../shared``: a missing file fails under CI (``CI=true``) and skips
    only on a developer's bare checkout."""
    import pytest

    if not path.exists():
        msg = f"{path} not found (the shared data directory is absent)"
        if os.environ.get("CI", "").lower() == "true":
            pytest.fail(msg)
        pytest.skip(msg)
    return path


@dataclass
class RefEpoch:
    key: str            # hhmmss[.ss] as the receiver wrote it
    utc_s: Optional[float]
    mode: int
    lat_deg: Optional[float]
    lon_deg: Optional[float]
    speed_mps: Optional[float] = None
    course_deg: Optional[float] = None


def _tod_key(sentence: str) -> Optional[str]:
    body = sentence[1:].split("*")[0].split(",")
    addr = body[0]
    idx = PROPRIETARY_TIME_FIELD.get(addr) if addr.startswith("P") else TIME_FIELD.get(addr[2:])
    if idx is None or idx + 1 >= len(body) or body[idx + 1] == "":
        return None
    return body[idx + 1]


def tod_seconds(key: str) -> float:
    return int(key[:2]) * 3600 + int(key[2:4]) * 60 + float(key[4:])


def _utc(text: Optional[str]) -> Optional[float]:
    if text is None:
        return None
    whole, _, frac = text.rstrip("Z").partition(".")
    base = calendar.timegm(__import__("time").strptime(whole, "%Y-%m-%dT%H:%M:%S"))
    return base + (float("0." + frac) if frac else 0.0)


def read_reference(chk: Path) -> list[RefEpoch]:
    """gpsd's last TPV of every epoch, in stream order."""
    epochs: list[RefEpoch] = []
    key: Optional[str] = None
    for line in chk.read_text(errors="replace").splitlines():
        line = line.strip()
        if line.startswith("$"):
            k = _tod_key(line)
            if k is not None:
                key = k
        elif line.startswith("{"):
            rep = json.loads(line)
            if rep.get("class") != "TPV" or rep.get("mode", 0) == 0 or key is None:
                continue
            ref = RefEpoch(key, _utc(rep.get("time")), rep["mode"], rep.get("lat"), rep.get("lon"),
                           rep.get("speed"), rep.get("track"))
            if epochs and epochs[-1].key == key:
                epochs[-1] = ref
            else:
                epochs.append(ref)
    return epochs


def read_reports(chk: Path, cls: str) -> list[dict]:
    """Every report of one class (e.g. ``"ATT"``), in order."""
    out = []
    for line in chk.read_text(errors="replace").splitlines():
        if line.startswith("{"):
            rep = json.loads(line)
            if rep.get("class") == cls:
                out.append(rep)
    return out


def read_capture(log: Path) -> bytes:
    """The bytes the device sent: the log without its ``#`` comment lines."""
    keep = [ln for ln in log.read_bytes().splitlines(keepends=True) if not ln.startswith(b"#")]
    return b"".join(keep)
