import os
from pathlib import Path

import pytest

from oboat.launcher import Launcher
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


@pytest.fixture
def launched(tmp_path):
    """Start Launchers (``launched(flow, hosts=None)``); each keeps its forwarded
    lines in ``.lines`` and writes them to ``launcher.log`` in the test's tmp dir.
    All are stopped at the end of the test."""
    started = []
    log = open(tmp_path / "launcher.log", "w", buffering=1)

    def start(flow, hosts=None):
        lines = []

        def out(line):
            lines.append(line)
            log.write(line + "\n")

        la = Launcher(flow, hosts, out=out)
        la.lines = lines
        started.append(la)
        return la.start()

    yield start
    for la in started:
        la.stop()
    log.close()
