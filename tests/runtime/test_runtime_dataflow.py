
import re

import pytest

from oboat import dataflow as df

GOOD = """
mission: {name: t, seed: 3}
hosts:
  shore: {listen: ["tcp/127.0.0.1:7447"]}
  boat-1: {boat: b1, connect: ["tcp/127.0.0.1:7447"]}
operators:
  src: {run: tests.runtime.opmods.source, on: boat-1, with: {rate_hz: 5}}
  relay: {run: tests.runtime.opmods.relay, on: [shore, boat-1]}
"""


def test_good_dataflow_parses_and_places():
    flow = df.parse(GOOD)
    assert flow.mission.seed == 3
    assert flow.operators["relay"].hosts == ["shore", "boat-1"]
    assert flow.boat_of("relay") == "b1"
    assert df.placement(flow, ["shore"]) == [("relay", "shore")]
    assert sorted(df.placement(flow)) == [("relay", "boat-1"), ("relay", "shore"), ("src", "boat-1")]


BROKEN = {
    "unknown top-level field": (GOOD + "extra: 1\n", "unknown field `extra`"),
    "unknown operator field": (GOOD.replace("with: {rate_hz: 5}", "wiht: {rate_hz: 5}"),
                               "unknown field `wiht`"),
    "niceness out of range": (GOOD.replace("with: {rate_hz: 5}", "nice: 20, with: {rate_hz: 5}"),
                              "flow.yaml:7: operators.src.nice: Expected `int` <= 19"),
    "undeclared host": (GOOD.replace("on: boat-1,", "on: boat-2,"),
                        "flow.yaml:7: operators.src.on: host 'boat-2' is not declared"),
    "missing module": (GOOD.replace("tests.runtime.opmods.source", "operators.nothing_here"),
                       "operators.src.run: no module named 'operators.nothing_here'"),
    "module without OPERATOR": (GOOD.replace("tests.runtime.opmods.source", "oboat.keys"),
                                "has no OPERATOR"),
    "duplicate operator id": (GOOD + "  src: {run: tests.runtime.opmods.relay, on: shore}\n",
                              "flow.yaml:9: duplicate key 'src'"),
    "bad endpoint": (GOOD.replace('listen: ["tcp/127.0.0.1:7447"]', 'listen: ["tcp:127.0.0.1"]'),
                     "hosts.shore.listen[0]: bad endpoint 'tcp:127.0.0.1'"),
    "port out of range": (GOOD.replace('connect: ["tcp/127.0.0.1:7447"]', 'connect: ["tcp/127.0.0.1:99999"]'),
                          "hosts.boat-1.connect[0]: bad endpoint"),
    "bad parameter name": (GOOD.replace("rate_hz: 5", "rate: 5"),
                           "flow.yaml:7: operators.src.with.rate: Object contains unknown field `rate`"),
    "bad parameter value": (GOOD.replace("rate_hz: 5", "rate_hz: -1"),
                            "flow.yaml:7: operators.src.with.rate_hz: rate_hz must be > 0"),
    "bad parameter type": (GOOD.replace("rate_hz: 5", "rate_hz: fast"),
                           "flow.yaml:7: operators.src.with.rate_hz: Expected `float`, got `str`"),
    "bad boat id": (GOOD.replace("boat: b1", "boat: Boat_1"), "hosts.boat-1.boat: bad boat id"),
    "host listed twice": (GOOD.replace("on: [shore, boat-1]", "on: [shore, shore]"),
                          "operators.relay.on: a host is listed twice"),
    "host without network": (GOOD.replace('{boat: b1, connect: ["tcp/127.0.0.1:7447"]}', "{boat: b1}"),
                             "hosts.boat-1: neither listen nor connect"),
    "missing mission": ("\n".join(GOOD.splitlines()[2:]), "missing required field `mission`"),
    "not yaml": ("mission: [unclosed", "flow.yaml:1: not valid YAML"),
    "two hosts, one boat": (GOOD.replace("shore: {listen", "shore: {boat: b1, listen"),
                            "boat 'b1' is already the boat of host"),
}


@pytest.mark.parametrize("case", sorted(BROKEN))
def test_broken_dataflow_gets_its_own_specific_error(case):
    text, expected = BROKEN[case]
    with pytest.raises(df.DataflowError) as info:
        df.parse(text, "flow.yaml")
    assert expected in str(info.value), str(info.value)
    assert re.match(r"flow\.yaml:\d+: ", str(info.value)), str(info.value)


def test_the_errors_are_all_different():
    messages = set()
    for text, _ in BROKEN.values():
        with pytest.raises(df.DataflowError) as info:
            df.parse(text)
        messages.add(str(info.value))
    assert len(messages) == len(BROKEN)


def test_on_is_a_key_not_a_boolean():
    flow = df.parse(GOOD)
    assert "src" in flow.operators  # YAML 1.1 would have read `on:` as True


def test_shipped_dataflows_check(tmp_path, monkeypatch):
    from pathlib import Path

    root = Path(__file__).resolve().parents[2]
    monkeypatch.chdir(root)  # their GeoJSON paths are relative to where `oboat run` starts
    files = [root / "dataflow.yaml", *sorted((root / "dataflows").glob("*.yaml"))]
    for f in files:
        if f.exists():
            df.load(f)
