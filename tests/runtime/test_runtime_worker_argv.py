"""The worker's command line is written and read by oboat.worker alone."""

import sys

from oboat.worker import command_line, parse_args, worker_of


def test_a_workers_command_line_reads_back():
    argv = command_line("/m/flow.yaml", "pilot", "boat-1", ["tcp/10.0.0.2:7447", "tcp/[::1]:7447"])
    assert argv[:3] == [sys.executable, "-m", "oboat.worker"]
    w = worker_of(argv)
    assert (w.dataflow, w.operator, w.host) == ("/m/flow.yaml", "pilot", "boat-1")
    assert w.connect == ["tcp/10.0.0.2:7447", "tcp/[::1]:7447"]
    assert parse_args(argv[3:]) == w


def test_without_connect_the_hosts_own_endpoints_are_used():
    assert worker_of(command_line("f.yaml", "gps", "boat-1")).connect is None


def test_other_processes_are_not_workers():
    assert worker_of([sys.executable, "-m", "oboat.cli", "run", "f.yaml"]) is None
    assert worker_of([sys.executable, "-m", "oboat.worker"]) is None
    assert worker_of([]) is None
