"""The concerns' commands come from entry points (``oboat.commands``): one that
does not load says so in one line when run, and every other command still works."""

import tomllib
from importlib.metadata import EntryPoint
from pathlib import Path

import pytest

from oboat import cli

ROOT = Path(__file__).resolve().parents[2]


def declared(group: str) -> dict[str, str]:
    return tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]["entry-points"][group]


def test_the_installed_commands_are_the_declared_ones():
    # Stale metadata (pyproject.toml changed, not reinstalled) loses or keeps old commands.
    installed = {ep.name: ep.value for ep in cli._plugins(cli.COMMANDS_GROUP)}
    assert installed == declared(cli.COMMANDS_GROUP), "reinstall: pip install -e ."


@pytest.mark.parametrize("name, value", sorted(declared(cli.COMMANDS_GROUP).items()))
def test_each_declared_command_loads_and_adds_itself(name, value):
    ap = cli.build_parser(name)
    cmd = ap.commands[name]
    assert cmd.get_default("fn") or cmd.get_default("passthrough")
    assert "unavailable" not in ap.format_help()


@pytest.fixture
def one_broken(monkeypatch):
    """The installed commands, with ``export``'s module gone."""
    eps = [ep for ep in cli._plugins(cli.COMMANDS_GROUP) if ep.name != "export"]
    eps.append(EntryPoint("export", "operators.recorder.no_such_cli:add_export_command",
                          cli.COMMANDS_GROUP))
    monkeypatch.setattr(cli, "_plugins", lambda group: eps if group == cli.COMMANDS_GROUP else [])


def test_a_command_that_does_not_load_says_so_in_one_line(one_broken, capsys):
    assert cli.main(["export", "m.db", "--csv", "out"]) == 1
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "Traceback" not in err, err
    assert err.startswith("error: command 'export' is unavailable: "
                          "operators.recorder.no_such_cli:add_export_command does not load "
                          "(ModuleNotFoundError"), err


def test_the_other_commands_still_work(one_broken, capsys, tmp_path):
    assert cli.main(["check", str(ROOT / "dataflow.yaml")]) == 0
    assert "ok" in capsys.readouterr().out
    assert cli.main(["report", str(tmp_path / "missing.db")]) == 2
    assert "no mission store" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        cli.main(["--help"])
    out = capsys.readouterr().out
    assert "export" in out and "(unavailable)" in out and "report" in out


def test_no_installed_commands_says_to_reinstall(monkeypatch, capsys):
    monkeypatch.setattr(cli, "_plugins", lambda group: [])
    assert cli.main(["export", "m.db"]) == 2
    assert "reinstall with `pip install -e .`" in capsys.readouterr().err
