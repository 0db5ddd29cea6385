"""The boat description: the loader, the shipped boat, and one file driving the
simulator and the pilot alike."""

import math
from pathlib import Path

import numpy as np
import pytest
import yaml

from oboat import dataflow as df
from oboat.harness import Harness
from oboat.operator import MissionContext
from operators.control.pilot_op import PilotOperator
from operators.domain.boat import (DOMAIN_DIR, SHIPPED_BOAT, BoatError, default_boat, load_boat,
                                   thrust_matrix)
from operators.sim.world_op import WorldOp

SHIPPED = DOMAIN_DIR / SHIPPED_BOAT
EPHEMERAL = {k: 0 for k in ("gps", "heading", "sonar", "motor", "ph", "do", "ec", "rtd",
                            "turbidity")}


def write_boat(tmp_path, name="b.yaml", edit=None) -> Path:
    """The shipped file, edited by ``edit(dict)``, written to ``tmp_path / name``."""
    data = yaml.safe_load(SHIPPED.read_text())
    if edit is not None:
        edit(data)
    path = tmp_path / name
    path.write_text(yaml.safe_dump(data))
    return path


def test_the_shipped_boat_is_todays_round_hull():
    boat = default_boat()
    assert boat.name == "oboat-round" and load_boat(SHIPPED_BOAT) == boat
    assert boat.hull.mass_kg == 15.0 and boat.hull.inertia_kgm2 == 1.2
    assert boat.battery.capacity_wh == 250.0
    # Three thrusters 0.35 m from the centre, pushing at 30 + 120 i deg, each 90 deg
    # ahead of its rim position: the thrust matrix of the former built-in layout, bit for bit.
    rim = []
    for i, th in enumerate(boat.thrusters):
        pos = math.radians(30.0 + 120.0 * i - 90.0)
        rim.append((0.35 * math.cos(pos), 0.35 * math.sin(pos)))
        assert th.angle_deg == 30.0 + 120.0 * i
        assert (th.min_thrust_n, th.max_thrust_n) == (-10.0, 20.0)
    a = np.radians([th.angle_deg for th in boat.thrusters])
    x, y = np.array(rim).T
    ref = np.array([np.cos(a), np.sin(a), x * np.sin(a) - y * np.cos(a)])
    assert np.array_equal(thrust_matrix(boat.thrusters), ref)


def test_a_relative_path_is_looked_up_in_the_working_directory_then_beside_the_module(
        tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    assert load_boat("boats/oboat-round.yaml") == default_boat()  # the shipped one, from anywhere
    (tmp_path / "boats").mkdir()
    write_boat(tmp_path / "boats", "oboat-round.yaml", lambda d: d.update(name="local"))
    assert load_boat("boats/oboat-round.yaml").name == "local"  # the working directory first
    with pytest.raises(BoatError, match="'boats/none.yaml' not found"):
        load_boat("boats/none.yaml")


@pytest.mark.parametrize("edit, message", [
    (lambda d: d["hull"].update(mass_kgg=1.0), "unknown field `mass_kgg` - at `$.hull`"),
    (lambda d: d["hull"].update(mass_kg=-2.0), "mass_kg must be > 0, got -2.0 - at `$.hull`"),
    (lambda d: d["hull"].update(mass_kg="heavy"),
     "Expected `float`, got `str` - at `$.hull.mass_kg`"),
    (lambda d: d["battery"].pop("capacity_wh"),
     "missing required field `capacity_wh` - at `$.battery`"),
    (lambda d: d["thrusters"][1].update(max_thrust_n=0.0),
     "max_thrust_n must be > 0 N, got 0.0 - at `$.thrusters[1]`"),
    (lambda d: d.update(thrusters=[{"x_m": x, "y_m": 0.0, "angle_deg": 0.0, "max_thrust_n": 20.0,
                                    "min_thrust_n": -10.0} for x in (-0.3, 0.3)]),
     "collinear"),
    (lambda d: d["thrusters"][0].update(x_m=0.9), "thrusters[0] at 0.9"),
    (lambda d: d.pop("sensors"), "missing required field `sensors`"),
    (lambda d: d["sensors"]["gps_antenna"].update(x_m=0.5), "sensors.gps_antenna at 0.500 m"),
    (lambda d: d["sensors"]["sounder"].update(depth_m=-0.1),
     "depth_m must be in [0, 5] m, got -0.1 - at `$.sensors.sounder`"),
])
def test_a_bad_file_names_the_file_and_the_field(tmp_path, edit, message):
    path = write_boat(tmp_path, edit=edit)
    with pytest.raises(BoatError) as err:
        load_boat(str(path))
    assert str(err.value).startswith(f"{path}: ") and message in str(err.value)


def test_a_file_that_is_not_yaml_is_refused(tmp_path):
    path = tmp_path / "b.yaml"
    path.write_text("hull: [\n")
    with pytest.raises(BoatError, match="not YAML"):
        load_boat(str(path))


def _moved(d):
    # Thruster 2 moves from the stern to 0.3 m to port of the centre line.
    d["thrusters"][2].update(x_m=-0.1, y_m=-0.3)


def test_one_description_drives_the_simulator_and_the_pilot(tmp_path):
    path = str(write_boat(tmp_path, edit=_moved))
    mission = MissionContext(seed=3, area="small", boat=path)
    world = Harness(WorldOp, {"devices": EPHEMERAL, "paced": False},
                    seed=3, mission=mission).start()
    pilot = Harness(PilotOperator, {}, seed=3, mission=mission).start()
    try:
        moved = thrust_matrix(load_boat(path).thrusters)
        assert not np.array_equal(moved, thrust_matrix(default_boat().thrusters))
        assert np.array_equal(thrust_matrix(world.op.world.description.thrusters), moved)
        assert np.array_equal(pilot.op.pilot.B, moved)
        assert np.array_equal(pilot.op.pilot.allocator.B, moved)
        # The yaw moment per newton of thruster 2 is what the pilot allocates with.
        t = pilot.op.pilot.allocator.allocate([0.0, 0.0, 1.0], [0, 2])
        assert moved[2] @ t == pytest.approx(1.0, abs=1e-6)
    finally:
        world.stop()
        pilot.stop()


def test_the_simulator_may_run_another_boat_deliberately_and_says_so(tmp_path, caplog):
    heavy = str(write_boat(tmp_path, "heavy.yaml",
                           lambda d: (d.update(name="heavy"), d["hull"].update(mass_kg=30.0))))
    mission = MissionContext(seed=3, area="small")  # the pilot's: the shipped boat
    with caplog.at_level("WARNING"):
        world = Harness(WorldOp, {"devices": EPHEMERAL, "paced": False,
                                  "boat": heavy}, seed=3, mission=mission).start()
    try:
        assert world.op.world.description.hull.mass_kg == 30.0
        assert "deliberate mismatch" in caplog.text and "heavy" in caplog.text
    finally:
        world.stop()
    pilot = Harness(PilotOperator, {}, seed=3, mission=mission).start()
    assert pilot.op.pilot.motion.mass_kg == 15.0 + 5.0  # the mission's hull, not the simulator's
    pilot.stop()
    with pytest.raises(Exception, match="not found"):
        WorldOp.check(WorldOp.decode_params({"boat": "nope.yaml"}), mission)


def test_a_dataflow_with_a_bad_boat_is_refused_at_the_mission_line(tmp_path):
    flow = tmp_path / "flow.yaml"
    flow.write_text(
        "mission: {name: t, area: small, boat: boats/missing.yaml}\n"
        "hosts: {shore: {listen: [\"tcp/127.0.0.1:7447\"]}}\n"
        "operators:\n"
        "  pilot: {run: operators.control.pilot_op, on: shore}\n")
    with pytest.raises(df.DataflowError) as err:
        df.operator_params(df.load(str(flow)), "pilot")
    assert str(err.value).startswith(f"{flow}:1: mission.boat: boat file 'boats/missing.yaml' "
                                     "not found")
    assert str(err.value).endswith("(operators.pilot)")


def test_every_shipped_dataflow_declares_the_shipped_boat_once():
    root = Path(__file__).resolve().parents[2]
    for path in [root / "dataflow.yaml", *sorted((root / "dataflows").glob("*.yaml"))]:
        text = path.read_text()
        assert text.count("boat: boats/oboat-round.yaml") == 1, path
        assert df.load(str(path)).mission.boat == "boats/oboat-round.yaml", path
