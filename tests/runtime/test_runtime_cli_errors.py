"""No traceback reaches a user: every `oboat` command, on each bad input, ends
with one `error:` line and its exit code (2 a bad argument, 1 the work failed)."""

import signal
import socket
import subprocess
import sys
import textwrap

import pytest

from oboat import cli
from tests.viz.synth_mission import write_store


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _oboat(*args, timeout=60):
    return subprocess.run([sys.executable, "-m", "oboat.cli", *args], capture_output=True,
                          text=True, timeout=timeout, stdin=subprocess.DEVNULL)


@pytest.fixture(scope="module")
def busy_port():
    """A port something else listens on."""
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        s.listen()
        yield s.getsockname()[1]


@pytest.fixture(scope="module")
def files(tmp_path_factory, busy_port):
    d = tmp_path_factory.mktemp("bad")
    (d / "typo.yaml").write_text(textwrap.dedent("""\
        mission: {name: t, area: demoo}
        hosts: {shore: {listen: ["tcp/127.0.0.1:0"]}}
        operators:
          world: {run: operators.sim.world_op, on: shore}
        """))
    (d / "syntax.yaml").write_text("mission: {name: t\nhosts:\n")
    (d / "report.yaml").write_text(textwrap.dedent("""\
        mission: {name: t, report: {store: x.db, lake: demo}}
        hosts: {shore: {listen: ["tcp/127.0.0.1:0"]}}
        operators: {relay: {run: tests.runtime.opmods.relay, on: shore}}
        """))
    (d / "busy.yaml").write_text(textwrap.dedent(f"""\
        mission: {{name: t, end_when_done: false}}
        hosts: {{shore: {{listen: ["tcp/127.0.0.1:{busy_port}"]}}}}
        operators: {{relay: {{run: tests.runtime.opmods.relay, on: shore}}}}
        """))
    (d / "text.db").write_text("not a database\n")
    write_store(d / "sim.db", 0)  # a simulated mission's store (it has the true poses)
    (d / "binary.yaml").write_bytes(b"\xff\xfe\x00garbage")
    return d


def _cases(d, nobody):
    """(command line, exit code, what the error line says)."""
    down = ["--connect", f"tcp/127.0.0.1:{nobody}"]
    return [
        (["check", str(d / "typo.yaml")], 1, "typo.yaml:1: mission.area: no lake 'demoo'"),
        (["check", str(d / "syntax.yaml")], 1, "syntax.yaml:2: not valid YAML"),
        # The report draws the mission's area: it has no lake of its own.
        (["check", str(d / "report.yaml")], 1, "report.yaml:1: mission.report.lake: Object contains "
                                              "unknown field `lake`"),
        (["check", str(d / "binary.yaml")], 1, "not a text file"),
        (["check", str(d / "missing.yaml")], 1, "cannot read: No such file or directory"),
        (["check", str(d)], 1, "cannot read: Is a directory"),
        (["run", str(d / "typo.yaml")], 1, "no lake 'demoo'"),
        (["run", str(d / "missing.yaml")], 1, "cannot read"),
        (["run", str(d / "busy.yaml"), "--host", "nowhere"], 1, "--host 'nowhere': not declared"),
        (["run", str(d / "busy.yaml"), "--timeout", "10"], 1, "the router of host shore cannot listen"),
        (["echo", "a//b", *down], 2, "bad key expression 'a//b'"),
        (["echo", "oboat/ BAD /**", *down], 2, "chunk ' BAD ' is not a lower-case word"),
        (["hz", "a//b", *down], 2, "bad key expression 'a//b'"),
        (["hz", "oboat/b*/x", *down], 2, "bad key expression 'oboat/b*/x'"),
        (["echo", "oboat/**", "--connect", "nonsense"], 2, "--connect: bad endpoint 'nonsense'"),
        (["echo", "oboat/**", *down], 1, f"no router at tcp/127.0.0.1:{nobody} within 3 s"),
        (["hz", "oboat/**", *down], 1, f"no router at tcp/127.0.0.1:{nobody}"),
        (["ls", *down], 1, f"no router at tcp/127.0.0.1:{nobody}"),
        (["migrate", "planner", "--to", "boat-1", *down], 1, f"no router at tcp/127.0.0.1:{nobody}"),
        (["migrate", "Bad Op", "--to", "boat-1", *down], 2, "bad operator id 'Bad Op'"),
        (["migrate", "planner", "--to", "boat-1", "--boat", "B1", *down], 2, "bad boat id 'B1'"),
        (["replay", str(d / "missing.db")], 1, "no mission store"),
        (["replay", str(d / "text.db")], 1, "not a mission store"),
        # The store does not say which water it was: no replay plans on a default lake.
        (["replay", str(d / "sim.db")], 1, "is a simulated mission: give its survey area with --area"),
        (["report", str(d / "missing.db")], 2, "no mission store"),
        (["report", str(d / "text.db"), "--out", str(d / "r")], 2, "file is not a database"),
        (["certs"], 1, "name hosts or give --dataflow"),
        (["certs", "--dataflow", str(d / "typo.yaml")], 1, "no lake 'demoo'"),
    ]


def test_each_command_on_each_bad_input_says_one_line_and_exits_non_zero(files):
    nobody = _free_port()
    failures = []
    for argv, code, says in _cases(files, nobody):
        p = _oboat(*argv)
        err = p.stderr.strip().splitlines()
        lines = [ln for ln in err if not ln.startswith(("usage:", "INFO", "WARNING"))]
        if (p.returncode != code or len(lines) != 1 or says not in lines[0]
                or "Traceback" in p.stdout + p.stderr):
            failures.append(f"oboat {' '.join(argv)} -> {p.returncode}: {p.stderr or p.stdout}")
    assert not failures, "\n".join(failures)


def test_echo_with_a_timeout_says_when_nothing_came(router):
    p = _oboat("echo", "oboat/b1/nothing/here", "--timeout", "1", "--connect", router.endpoint)
    assert p.returncode == 1
    assert p.stderr.strip() == "error: 0 messages on oboat/b1/nothing/here in 1 s, wanted a message"


def test_check_into_head_ends_quietly(tmp_path):
    # More than a pipe holds (64 KiB): the writer is still writing when `head` leaves.
    ops = "".join(f"  relay-{i}: {{run: tests.runtime.opmods.relay, on: shore}}\n" for i in range(2000))
    path = tmp_path / "big.yaml"
    path.write_text('mission: {name: t}\nhosts: {shore: {listen: ["tcp/127.0.0.1:0"]}}\n'
                    f"operators:\n{ops}")
    p = subprocess.run(f"{sys.executable} -m oboat.cli check {path} | head -1",
                       shell=True, capture_output=True, text=True, timeout=60)
    assert p.stdout.count("\n") == 1 and "ok" in p.stdout
    assert p.stderr == "", p.stderr  # no BrokenPipeError


def test_main_called_in_a_process_leaves_its_sigpipe_alone(tmp_path):
    # Only the `oboat` command itself dies quietly on a closed pipe: a test runner
    # (or any program) that calls main() must not be killed by a later broken pipe.
    before = signal.getsignal(signal.SIGPIPE)
    path = tmp_path / "f.yaml"
    path.write_text('mission: {name: t}\nhosts: {shore: {listen: ["tcp/127.0.0.1:0"]}}\n'
                    "operators: {relay: {run: tests.runtime.opmods.relay, on: shore}}\n")
    assert cli.main(["check", str(path)]) == 0
    assert signal.getsignal(signal.SIGPIPE) == before


def test_run_into_head_goes_on_quietly(tmp_path):
    path = tmp_path / "f.yaml"
    path.write_text('mission: {name: t, end_when_done: false}\n'
                    'hosts: {shore: {boat: b1, listen: ["tcp/127.0.0.1:0"]}}\n'
                    'operators: {src: {run: tests.runtime.opmods.source, on: shore}}\n')
    p = subprocess.run(f"{sys.executable} -m oboat.cli run {path} --timeout 4 | head -1; "
                       "echo rc=${PIPESTATUS[0]} >&2",
                       shell=True, executable="/bin/bash", capture_output=True, text=True, timeout=60)
    assert p.stdout.startswith("router shore listening on")
    assert p.stderr.strip().splitlines()[-1] == "rc=2", p.stderr  # its timeout, not a crash
    assert "BrokenPipe" not in p.stderr and "Traceback" not in p.stderr, p.stderr
