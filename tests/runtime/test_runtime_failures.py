"""Failures are loud and final: a failed start() ends its process, a
configuration error ends the mission with the reason, a crash is restarted."""

import subprocess
import sys
import textwrap
import time

from oboat import dataflow as df, launcher
from oboat.testing import running, wait_until
from oboat.worker import EXIT_CONFIG, EXIT_START_CRASHED
from tests.runtime.ops import Failing, FailingInit, Relay


def _flow(tmp_path, router, operators: str):
    text = textwrap.dedent(f"""
        mission: {{name: t, clock: utc, end_when_done: false}}
        hosts:
          shore: {{connect: ["{router.endpoint}"]}}
        operators:
        """) + textwrap.indent(textwrap.dedent(operators), "  ")
    path = tmp_path / "flow.yaml"
    path.write_text(text)
    return df.load(path, check_modules=False)


def test_a_failed_start_leaves_the_node_failed_not_active_and_stop_is_not_called(router, caplog):
    with running(router, Failing, name="failing", host="shore") as node:
        assert isinstance(node.start_error, ValueError) and not node.start_was_takeover
        assert node.role == "failed" and node._op is None
        node._elect()  # a liveliness change later must not start it again
        assert node.activations == 1 and node._op is None
    # running() closed the node: Failing.stop() would have raised AttributeError('_wake').
    assert "error in stop" not in caplog.text


def test_a_failing_constructor_is_a_failed_start(router):
    with running(router, FailingInit, name="failing", host="shore") as node:
        assert isinstance(node.start_error, ValueError) and node.role == "failed"
        assert node._op is None and node.errors["start"] == 1


def test_a_configuration_error_in_start_exits_the_worker_with_one_line(tmp_path, router):
    flow = _flow(tmp_path, router, "bad: {run: tests.runtime.opmods.failing, on: shore}")
    proc = subprocess.run([sys.executable, "-m", "oboat.worker", flow.source, "bad", "shore"],
                          capture_output=True, text=True, timeout=60)
    assert proc.returncode == EXIT_CONFIG
    lines = [ln for ln in proc.stderr.splitlines() if "ERROR" in ln]
    assert lines == ["ERROR oboat.worker: bad@shore cannot start: no lake 'demoo'"], proc.stderr
    assert "Traceback" not in proc.stderr and "_wake" not in proc.stderr


def test_a_crash_in_start_is_a_crash_restarted_with_back_off(tmp_path, router, launched):
    flow = _flow(tmp_path, router,
                 "bad: {run: tests.runtime.opmods.failing, on: shore, with: {fail_with: os}, max_restarts: 1}")
    la = launched(flow)
    wait_until(lambda: any(f"exit code {EXIT_START_CRASHED}); restart 1/1 in 0.5 s" in e
                           for e in la.events), 30, what="a restart")
    wait_until(lambda: any("gave up after 1 restarts" in e for e in la.events), 30, what="give up")
    assert not la.fatal


def test_a_configuration_error_ends_the_mission_within_seconds_with_the_reason(tmp_path, router):
    flow = _flow(tmp_path, router, """
        bad: {run: tests.runtime.opmods.failing, on: shore, with: {reject: true}}
        src: {run: tests.runtime.opmods.source, on: shore}
        """)
    reasons = []
    t0 = time.monotonic()
    code = launcher.run(flow, timeout_s=60, reasons=reasons)
    assert code == EXIT_CONFIG
    assert time.monotonic() - t0 < 15
    assert len(reasons) == 1 and reasons[0].startswith("bad@shore cannot start: "), reasons
    assert reasons[0].endswith("flow.yaml:7: operators.bad.with.reject: this operator refuses to run")


def test_oboat_run_prints_the_reason_and_exits_non_zero(tmp_path, router):
    flow = _flow(tmp_path, router, "bad: {run: tests.runtime.opmods.failing, on: shore}")
    proc = subprocess.run([sys.executable, "-m", "oboat.cli", "run", flow.source],
                          capture_output=True, text=True, timeout=60)
    assert proc.returncode == EXIT_CONFIG, proc.stdout + proc.stderr
    assert "mission ended early: bad@shore cannot start: no lake 'demoo'" in proc.stdout
    assert "Traceback" not in proc.stdout + proc.stderr


def test_the_default_timeout_is_finite_and_follows_the_simulated_battery(tmp_path):
    text = textwrap.dedent("""
        mission: {name: t, area: small, final_wait_s: 100}
        hosts: {shore: {listen: ["tcp/127.0.0.1:0"]}}
        operators:
          world: {run: operators.sim.world_op, on: shore, with: {speedup: 50, world: {battery_wh: 100}}}
        """)
    (tmp_path / "f.yaml").write_text(text)
    flow = df.load(tmp_path / "f.yaml")
    # 100 Wh at the default 6 W hotel load: 60 000 mission s, 1200 wall s at 50x.
    assert launcher.mission_timeout_s(flow) == 1200 + 100 + launcher.STARTUP_ALLOWANCE_S
    (tmp_path / "g.yaml").write_text(text.replace("final_wait_s: 100", "timeout_s: 0"))
    assert launcher.mission_timeout_s(df.load(tmp_path / "g.yaml")) == 0  # asked for: no limit
    (tmp_path / "h.yaml").write_text(text.replace("operators.sim.world_op", "tests.runtime.opmods.relay")
                                     .replace(", with: {speedup: 50, world: {battery_wh: 100}}", ""))
    assert launcher.mission_timeout_s(df.load(tmp_path / "h.yaml")) == launcher.DEFAULT_TIMEOUT_S


def test_a_standby_that_cannot_take_over_is_not_a_configuration_error(router):
    placement = ["shore", "boat-1"]
    with running(router, Relay, name="op", host="shore", placement=placement) as shore:
        wait_until(lambda: shore.role == "active", 20, what="the shore active")
        with running(router, Failing, name="op", host="boat-1", placement=placement) as boat:
            wait_until(lambda: boat.role == "standby", 20, what="the boat standing by")
            shore.close()  # the shore goes: the boat takes over, and its start() fails
            wait_until(lambda: boat.start_error is not None, 20, what="the takeover")
            assert boat.start_was_takeover and boat.role == "failed"
