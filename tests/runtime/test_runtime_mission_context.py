"""The mission's declarations (area, boat, seed) reach every operator, in each way it can run."""

import pytest

from oboat import dataflow as df
from oboat.harness import Harness
from oboat.lockstep import LockstepRun
from oboat.operator import MissionContext

from .ops import Failing

FLOW = """
mission: {{name: t, seed: 5{extra}}}
hosts:
  shore: {{listen: ["tcp/127.0.0.1:7447"]}}
operators:
  needy: {{run: tests.runtime.opmods.failing, on: shore, with: {{need_area: true, fail_with: ""}}}}
"""


def test_the_dataflow_hands_its_declarations_over_as_one_context():
    flow = df.parse(FLOW.format(extra=", area: lakes/farm.geojson, boat: boats/b.yaml"))
    assert flow.mission.context() == MissionContext(name="t", seed=5, area="lakes/farm.geojson",
                                                    boat="boats/b.yaml")


def test_an_operator_that_needs_the_area_is_refused_at_the_mission_line_naming_it(tmp_path):
    path = tmp_path / "flow.yaml"
    path.write_text(FLOW.format(extra=""))
    with pytest.raises(df.DataflowError) as err:
        df.load(str(path))
    assert str(err.value) == f"{path}:2: mission.area: no survey area declared (operators.needy)"
    path.write_text(FLOW.format(extra=", area: demo"))
    df.operator_params(df.load(str(path)), "needy")  # declared: accepted


def test_the_harness_and_lockstep_give_the_operator_the_mission():
    mission = MissionContext(name="t", seed=9, area="small", boat=None)
    h = Harness(Failing, {"fail_with": ""}, mission=mission)
    assert h.op.mission == mission
    assert Harness(Failing, {"fail_with": ""}, seed=4).op.mission == MissionContext(seed=4)
    spec = {"cls": Failing, "name": "needy", "boat": "b1", "host": "shore",
            "params": Failing.decode_params({"fail_with": ""}), "placement": ["shore"]}
    run = LockstepRun([spec], seed=9, mission=mission).start()
    try:
        assert run.nodes[0].op.mission == mission
        assert run.nodes[0].op.seed == 9
    finally:
        run.stop()


def test_an_operator_has_one_seed_the_missions():
    with pytest.raises(ValueError, match="not the mission's seed 9"):
        Harness(Failing, {"fail_with": ""}, seed=4, mission=MissionContext(seed=9))
