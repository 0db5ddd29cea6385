import os
import sys
from pathlib import Path

import pytest

from oboat.testing import Router

ROOT = Path(__file__).resolve().parents[1]
SHARED = ROOT.parent / "shared"

# Worker processes import test operators from `tests.*`.
os.environ["PYTHONPATH"] = os.pathsep.join(
    [str(ROOT)] + [p for p in os.environ.get("PYTHONPATH", "").split(os.pathsep) if p])


@pytest.fixture
def router():
    """A Zenoh router inside the pytest process, ephemeral loopback port, multicast off."""
    r = Router()
    yield r
    r.close()
