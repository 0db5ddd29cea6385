"""The operators that stand by on the boat load no heavy library until they take over.

The boat's memory budget (issue #7, 500 MB for the boat-side operators) has
room for standbys only if they hold the parameter and state Structs, not
scikit-learn, SciPy and shapely.
"""

import subprocess
import sys

import pytest

HEAVY = ("sklearn", "scipy", "shapely", "ortools")


@pytest.mark.parametrize("module", ["operators.planner.planner_op", "operators.habitat.habitat_op"])
def test_operator_module_imports_no_heavy_library(module):
    code = (f"import sys, {module} as m; "
            f"m.OPERATOR.decode_params({{}}); "
            f"print(sorted(k for k in {HEAVY!r} if k in sys.modules))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip() == "[]"


def test_taking_over_loads_the_mission_logic():
    code = ("import sys; from oboat.harness import Harness; "
            "from operators.habitat.habitat_op import OPERATOR; "
            "Harness(OPERATOR, {}).start(); print('sklearn' in sys.modules)")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip().splitlines()[-1] == "True"
