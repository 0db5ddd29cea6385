"""The boat's standby habitat process does not load scikit-learn; the first fit does.

The runtime builds an operator instance only when it becomes active, and the
habitat operator imports its scikit-learn parts (and pandas, which
scikit-learn imports) where it fits a model.
"""

import subprocess
import sys

from oboat.testing import running, wait_until
from operators.habitat.habitat_op import OPERATOR

STANDBY = """
import sys, time
import numpy as np
from oboat.session import open_client
from oboat.runtime import Node
from operators.habitat.habitat_op import OPERATOR

session = open_client([sys.argv[1]])
node = Node(session, OPERATOR, name="habitat", boat="b1", host="boat-1",
            placement=["shore", "boat-1"]).start()
deadline = time.monotonic() + 60
while node.role != "standby" and time.monotonic() < deadline:
    time.sleep(0.05)
print(node.role, "sklearn" in sys.modules, flush=True)
while node.role != "active" and time.monotonic() < deadline + 60:
    time.sleep(0.05)
print(node.role, "sklearn" in sys.modules, flush=True)
# The first fit imports it.
node._op.logic._fit(np.random.default_rng(0).normal(size=(40, 4)), np.arange(40) % 2, "test")
print("fitted", "sklearn" in sys.modules, flush=True)
node.close()
session.close()
"""


def test_standby_process_without_scikit_learn_until_it_takes_over(router):
    with running(router, OPERATOR, name="habitat", host="shore",
                 placement=["shore", "boat-1"]) as shore:
        wait_until(lambda: shore.role == "active", 10, what="the shore instance active")
        boat = subprocess.Popen([sys.executable, "-c", STANDBY, router.endpoint],
                                stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        try:
            first = wait_until(boat.stdout.readline, 60, what="the standby's report")
        except BaseException:
            boat.kill()
            raise
    # The shore instance has closed: the boat takes over.
    out, err = boat.communicate(timeout=90)
    assert boat.returncode == 0, err
    assert first.split() == ["standby", "False"]
    assert out.split() == ["active", "False", "fitted", "True"]
