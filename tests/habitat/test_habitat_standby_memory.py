"""A habitat instance that only buffers samples does not load scikit-learn.

The boat's standby habitat operator buffers every sample while shore is up;
scikit-learn (and pandas, which it imports) is loaded on the first fit only.
"""

import subprocess
import sys

STREAM = """
import sys
import numpy as np
from oboat.harness import Harness
from oboat.messages import FishEvent, GpsFix, MissionStatus, WaterSample
from operators.habitat.habitat_op import OPERATOR

h = Harness(OPERATOR, {"clock_offset_s": 0.0, "label_tolerance_s": 1.0}).start()
h.feed("mission", MissionStatus(boat="b1", t=0.0, stage=1, state="survey"))
rng = np.random.default_rng(0)
for i in range(200):
    t = 1.0 + 2.0 * i
    h.feed("gps", GpsFix(boat="b1", t=t - 0.5, lat_deg=59.0 + 1e-5 * i, lon_deg=10.0))
    h.feed("gps", GpsFix(boat="b1", t=t + 0.5, lat_deg=59.0 + 1e-5 * (i + 0.5), lon_deg=10.0))
    x = rng.normal(size=4)
    h.feed("water", WaterSample(boat="b1", t=t, ph=7 + x[0], temp_c=15 + x[1],
                                do_mgl=8 + x[2], turbidity_ntu=5 + x[3]))
    if x[0] + rng.normal() > 0.5:
        h.feed("sonar", FishEvent(boat="b1", t=t, depth_m=3.0))
print("buffering", "sklearn" in sys.modules)
h.feed("mission", MissionStatus(boat="b1", t=500.0, stage=1, state="survey_done"))
print("fitted", len(h.published["model"]), "sklearn" in sys.modules)
"""


def test_buffering_does_not_load_scikit_learn_and_the_first_fit_does():
    out = subprocess.run([sys.executable, "-c", STREAM], capture_output=True, text=True,
                         timeout=180)
    assert out.returncode == 0, out.stderr
    lines = out.stdout.strip().splitlines()
    assert lines[-2] == "buffering False"
    assert lines[-1] == "fitted 1 True"
