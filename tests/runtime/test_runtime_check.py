"""`oboat check` validates meaning, not only shape: one broken dataflow per rule,
each error naming the file, the line and the operator or host."""

import json
import re

import pytest

from oboat import dataflow as df

GOOD = """\
mission: {name: lake-survey, seed: 7, area: demo}
hosts:
  shore: {listen: ["tcp/0.0.0.0:7547"]}
  boat-1: {boat: b1, connect: ["tcp/192.168.1.10:7547"]}
operators:
  world: {run: operators.sim.world_op, on: shore, with: {speedup: 30}}
  gps: {run: operators.sensors.gps, on: boat-1, with: {port: "socket://127.0.0.1:5701"}}
  water: {run: operators.sensors.water, on: boat-1, with: {ph_url: "socket://127.0.0.1:5710"}}
  pilot: {run: operators.control.pilot_op, on: boat-1, with: {nav_period_s: 0.5}}
  planner: {run: operators.planner.planner_op, on: [shore, boat-1], with: {threshold: 0.7}}
  viz: {run: operators.viz.viz_op, on: shore, with: {save: "", live: true}}
"""


def _geojson(tmp_path, name, ring, dock=None):
    props = {"dock": dock} if dock else {}
    doc = {"type": "Feature", "geometry": {"type": "Polygon", "coordinates": [ring]},
           "properties": props}
    path = tmp_path / name
    path.write_text(json.dumps(doc))
    return path


SQUARE = [[10.75, 59.91], [10.752, 59.91], [10.752, 59.911], [10.75, 59.911], [10.75, 59.91]]
BOWTIE = [[10.75, 59.91], [10.752, 59.911], [10.752, 59.91], [10.75, 59.911], [10.75, 59.91]]


def _broken(tmp_path):
    bowtie = _geojson(tmp_path, "bowtie.geojson", BOWTIE)
    dry_dock = _geojson(tmp_path, "dry.geojson", SQUARE, dock=[10.76, 59.92])
    (tmp_path / "notjson.geojson").write_text("{not json")
    return {
        # rule: the mission's area resolves, for every operator that needs it
        "area lake name": (("area: demo}", "area: demoo}"),
                           ":1: mission.area: no lake 'demoo' (demo, small, big or a .geojson path) "
                           "(operators.world)"),
        "area not declared": ((", area: demo}", "}"),
                              ":1: mission.area: no survey area declared (demo, small, big or a "
                              ".geojson path) (operators.world)"),
        "geojson missing": (("area: demo}", f"area: {tmp_path}/none.geojson}}"),
                            f":1: mission.area: no GeoJSON file '{tmp_path}/none.geojson'"),
        "geojson not json": (("area: demo}", f"area: {tmp_path}/notjson.geojson}}"),
                             ":1: mission.area: cannot read area GeoJSON"),
        "polygon invalid": (("area: demo}", f"area: {bowtie}}}"),
                            ":1: mission.area: area GeoJSON: the polygon is invalid"),
        "dock on land": (("area: demo}", f"area: {dry_dock}}}"),
                         ":1: mission.area: area GeoJSON: dock [10.76, 59.92] is not on the water "
                         "(operators.world)"),
        "planner area off the water": (("with: {threshold: 0.7}", "with: {threshold: 0.7, area: "
                                        "[[60.9, 10.7], [60.9, 10.8], [61.0, 10.8]]}"),
                                       ":10: operators.planner.with.area: area: the polygon is not "
                                       "on the water of 'demo'"),
        "an operator's own lake": (("with: {nav_period_s: 0.5}", "with: {lake: demo}"),
                                   ":9: operators.pilot.with.lake: Object contains unknown field `lake`"),
        # rule: parameter ranges
        "threshold out of range": (("threshold: 0.7", "threshold: 2"),
                                   ":10: operators.planner.with.threshold: threshold must be in [0, 1)"),
        # rule: port URL schemes
        "port scheme": (('"socket://127.0.0.1:5701"', '"nonsense://x"'),
                        ":7: operators.gps.with.port: 'nonsense://x': invalid URL, protocol 'nonsense' not known"),
        "socket without port": (('"socket://127.0.0.1:5701"', '"socket://127.0.0.1"'),
                                ":7: operators.gps.with.port: 'socket://127.0.0.1': expected socket://HOST:PORT"),
        "probe url": (('"socket://127.0.0.1:5710"', '"tcp://127.0.0.1:5710"'),
                      ":8: operators.water.with.ph_url: 'tcp://127.0.0.1:5710': invalid URL"),
        # rule: every connect reaches a listen
        "connect to nobody": (('connect: ["tcp/192.168.1.10:7547"]', 'connect: ["tcp/192.168.1.10:7548"]'),
                              ":4: hosts.boat-1.connect[0]: no host listens on 'tcp/192.168.1.10:7548'"),
        "connect other protocol": (('connect: ["tcp/192.168.1.10:7547"]', 'connect: ["tls/192.168.1.10:7547"]'),
                                   ":4: hosts.boat-1.connect[0]: no host listens on 'tls/192.168.1.10:7547'"),
        "external not in connect": (('boat: b1, connect', 'boat: b1, external: ["tcp/10.0.0.1:7447"], connect'),
                                    ":4: hosts.boat-1.external[0]: 'tcp/10.0.0.1:7447' is not in connect"),
        # rule: safe mission names
        "mission name with ..": (("name: lake-survey", "name: x/../../etc"),
                                 ":1: mission.name: 'x/../../etc' is not a safe mission name"),
        "mission name dots": (("name: lake-survey", "name: a..b"),
                              ":1: mission.name: 'a..b' is not a safe mission name"),
        # rule: YAML syntax errors name the file and line
        "yaml syntax": (("  gps: {run", "  gps: {run: [unclosed\n  x: {run"),
                        ":8: not valid YAML"),
        # rule: schema errors name the operator, not `operators[...]`
        "schema error names the operator": (("on: boat-1, with: {port", "on: boat-1, max_restarts: many, with: {port"),
                                            ":7: operators.gps.max_restarts: Expected `int`, got `str`"),
    }


def test_the_good_dataflow_checks():
    flow = df.parse(GOOD, "dataflow.yaml")
    assert set(flow.operators) == {"world", "gps", "water", "pilot", "planner", "viz"}


def test_an_external_router_is_accepted_when_marked():
    text = GOOD.replace('boat: b1, connect: ["tcp/192.168.1.10:7547"]',
                        'boat: b1, connect: ["tcp/10.0.0.1:7447"], external: ["tcp/10.0.0.1:7447"]')
    df.parse(text, "dataflow.yaml")


CASES = ("area lake name", "area not declared", "geojson missing", "geojson not json",
         "polygon invalid", "dock on land", "planner area off the water", "an operator's own lake",
         "threshold out of range", "port scheme", "socket without port", "probe url",
         "connect to nobody", "connect other protocol", "external not in connect",
         "mission name with ..", "mission name dots", "yaml syntax", "schema error names the operator")


def test_every_case_is_run(tmp_path):
    assert sorted(_broken(tmp_path)) == sorted(CASES)


@pytest.mark.parametrize("case", CASES)
def test_each_broken_dataflow_gets_an_error_naming_file_line_and_field(tmp_path, case):
    (old, new), expected = _broken(tmp_path)[case]
    assert old in GOOD
    text = GOOD.replace(old, new, 1)
    path = tmp_path / "dataflow.yaml"
    path.write_text(text)
    with pytest.raises(df.DataflowError) as info:
        df.load(path)
    msg = str(info.value)
    assert msg.startswith(f"{path}{expected}"), msg
    assert "\n" not in msg and re.match(rf"{re.escape(str(path))}:\d+: ", msg)
