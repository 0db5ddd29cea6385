"""docs/walkthrough.md, step by step: a typo, `oboat check`, the fix, the run.

The outputs the page quotes are taken from the page and compared with what
the commands print. The default dataflow is used as the page says, with its
router and device ports moved to free ones (the same lines, so the same
line numbers in the error), in a temporary folder (its out/ files too).
"""

import os
import re
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from operators.sim.missions import _DEVICES, free_ports

pytestmark = pytest.mark.timeout(300)

ROOT = Path(__file__).resolve().parents[2]
PAGE = (ROOT / "docs" / "walkthrough.md").read_text()
DEFAULT_PORTS = {"gps": 5601, "heading": 5602, "sonar": 5603, "motor": 5604, "ph": 5610,
                 "do": 5611, "ec": 5612, "rtd": 5613, "turbidity": 5614}


def _quoted(after: str) -> list[str]:
    """The output lines the page shows for the command line ``after`` (up to the next `$`)."""
    block = PAGE[PAGE.index(f"$ {after}\n") + len(after) + 3:]
    lines = []
    for line in block.splitlines():
        if line.startswith(("$ ", "```")):
            break
        lines.append(line)
    return lines


def _sed(path: Path, command: str) -> None:
    """Apply one of the page's `sed -i 's/OLD/NEW/'` commands."""
    old, new = re.match(r"sed -i 's/(.*)/(.*)/' \S+$", command).groups()
    text = path.read_text()
    assert old in text, command
    path.write_text(text.replace(old, new, 1))


def _on_free_ports(text: str) -> str:
    ports = dict(zip(["router", *_DEVICES], free_ports(1 + len(_DEVICES))))
    text = text.replace("tcp/127.0.0.1:7447", f"tcp/127.0.0.1:{ports['router']}")
    for dev, port in DEFAULT_PORTS.items():
        text = text.replace(f"socket://127.0.0.1:{port}", f"socket://127.0.0.1:{ports[dev]}")
    devices = ", ".join(f"{d}: {ports[d]}" for d in _DEVICES)
    old = "world: {physics_dt_s: 0.1}}}"
    assert old in text
    text = text.replace(old, f"world: {{physics_dt_s: 0.1}}, devices: {{{devices}}}}}}}")
    old = "water:    {run: operators.sensors.water,     on: boat-1}"
    assert old in text
    urls = ", ".join(f"{d}_url: 'socket://127.0.0.1:{ports[d]}'" for d in ("ph", "do", "ec", "rtd", "turbidity"))
    return text.replace(old, f"water:    {{run: operators.sensors.water,     on: boat-1, with: {{{urls}}}}}")


def _oboat(cwd, *args, **kw):
    env = dict(os.environ, PYTHONPATH=os.pathsep.join([str(ROOT), os.environ.get("PYTHONPATH", "")]))
    return subprocess.run([sys.executable, "-m", "oboat.cli", *args], cwd=cwd, env=env,
                          capture_output=True, text=True, timeout=120, **kw)


def test_the_walkthrough(tmp_path):
    # 1. The user's own dataflow, with the page's typo.
    steps = re.findall(r"^(sed -i .*)$", PAGE, re.M)
    path = tmp_path / "my-lake.yaml"
    path.write_text(_on_free_ports((ROOT / "dataflow.yaml").read_text()))
    _sed(path, steps[0])

    # 2. oboat check names the file, line, field and reason; exit 1.
    p = _oboat(tmp_path, "check", "my-lake.yaml")
    assert p.returncode == 1 and _quoted("echo $?") == ["1"]
    assert p.stderr.splitlines() == _quoted("oboat check my-lake.yaml")[:1]
    assert p.stdout == ""
    # ... and oboat run says the same and starts nothing.
    p = _oboat(tmp_path, "run", "my-lake.yaml")
    assert p.returncode == 1 and p.stderr.splitlines()[-1] == _quoted("oboat check my-lake.yaml")[0]
    assert not (tmp_path / "out").exists()

    # 3. The fix; the check prints what runs where.
    _sed(path, re.search(r"^\$ (sed -i .*)$", PAGE, re.M).group(1))
    p = _oboat(tmp_path, "check", "my-lake.yaml")
    assert p.returncode == 0, p.stderr
    quoted = PAGE.split("$ oboat check my-lake.yaml\n")[2].splitlines()
    got = p.stdout.splitlines()
    assert got[0] == quoted[0] and got[2] == quoted[2]
    assert re.sub(r":\d+$", ":7447", got[1]) == quoted[1]

    # 4. The run: the router, the operators, then the survey under way; Ctrl-C ends it.
    env = dict(os.environ, PYTHONPATH=os.pathsep.join([str(ROOT), os.environ.get("PYTHONPATH", "")]))
    proc = subprocess.Popen([sys.executable, "-m", "oboat.cli", "run", "my-lake.yaml"], cwd=tmp_path,
                            env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    lines = []
    try:
        deadline = time.monotonic() + 180
        survey = re.compile(r"^mission\s+\| boat b1: t\s+\d+ s, stage 1 survey, route\s+\d+ %")
        for line in proc.stdout:
            lines.append(line.rstrip())
            if survey.match(line) or time.monotonic() > deadline:
                break
        assert any(survey.match(ln) for ln in lines), "\n".join(lines[-40:])
        assert lines[0].startswith("router shore listening on tcp/127.0.0.1:")
        proc.send_signal(signal.SIGINT)
        rest, _ = proc.communicate(timeout=120)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    out = "\n".join(lines) + "\n" + rest
    assert proc.returncode == 0, out[-3000:]
    assert "Traceback" not in out and "cannot start" not in out
    assert re.search(r"^mission demo-lake: \d+ s of mission time", rest, re.M), rest[-2000:]
