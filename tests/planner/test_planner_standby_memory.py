"""A standby planner does not load scikit-learn: only clustering the ROIs needs it."""

import subprocess
import sys


def _modules_after(code: str) -> str:
    out = subprocess.run([sys.executable, "-c", code + "; print('sklearn' in sys.modules)"],
                         capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    return out.stdout.strip().splitlines()[-1]


def test_planner_operator_and_its_mission_load_without_scikit_learn():
    code = ("import sys; from oboat.harness import Harness; "
            "from oboat.operator import MissionContext; "
            "from operators.planner.planner_op import OPERATOR; "
            "Harness(OPERATOR, {}, mission=MissionContext(area='small')).start()")
    assert _modules_after(code) == "False"


def test_clustering_loads_it():
    code = ("import sys, numpy as np; from operators.planner.roi import extract_rois; "
            "extract_rois(np.random.default_rng(0).uniform(0, 50, (40, 2)), np.ones(40), 0.5, 3)")
    assert _modules_after(code) == "True"
