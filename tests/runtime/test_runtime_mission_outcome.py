"""Stage 2 as a whole, and a mission that ends "done" without doing its job is degraded."""

from oboat import dataflow as df
from oboat.messages import MissionStatus, Roi, RoiSet, StagePlan
from oboat.mission_outcome import outcome_lines, stage2_outcome
from oboat.mission_watch import MissionWatch

OVER = "over the energy budget"


def _roi(i):
    return Roi(roi_id=i, lat_deg=59.91, lon_deg=10.75, radius_m=10.0)


def _plan(t, route_id, rois, dropped, reason, done=()):
    return StagePlan(boat="b1", t=t, stage=2, route_id=route_id, waypoints=[], length_m=100.0,
                     energy_wh=5.0, rois=[_roi(i) for i in rois], dropped_rois=list(dropped),
                     reason=reason, done_rois=list(done), dropped_why=[OVER] * len(dropped))


def _status(t, stage, state, done=()):
    return MissionStatus(boat="b1", t=t, stage=stage, state=state, rois_done=list(done))


ROIS = RoiSet(boat="b1", t=1000.0, rois=[_roi(i) for i in range(8)], threshold=0.7, k=8)


def test_the_whole_of_stage_2_with_its_replan():
    # The default mission's case: the summary printed only the replan, "ROIs [], dropped [3, 4, 5, 7]".
    plans = [_plan(1000.0, 2, [0, 6, 1, 2, 3, 4, 5, 7], [], "8 ROIs"),
             _plan(5000.0, 4, [], [3, 4, 5, 7], "replan 1: battery 30.0 Wh, plan expected 60.0 Wh",
                   done=[0, 6, 1, 2])]
    statuses = [_status(900.0, 1, "survey_done"), _status(1000.0, 2, "fine_survey"),
                _status(5200.0, 4, "done", done=[0, 6, 1, 2])]
    o = stage2_outcome(plans, statuses, ROIS)
    assert o.visited == [0, 6, 1, 2] and o.not_reached == [] and not o.degraded
    assert sorted(o.dropped) == [3, 4, 5, 7]
    assert o.dropped[3] == f"{OVER} (plan 2: replan 1: battery 30.0 Wh, plan expected 60.0 Wh)"
    lines = outcome_lines(o)
    assert lines[0] == ("stage 2: 8 ROIs, 2 plan(s) (1 replans), first planned 100 s after "
                        "stage 1 ended; surveyed [0, 6, 1, 2]")
    assert lines[1].startswith("stage 2 plan 1 (route 2, t 1000 s)") and "8 ROIs" in lines[1]
    assert lines[2].startswith("stage 2 plan 2 (route 4, t 5000 s)") and "replan 1" in lines[2]
    assert len([ln for ln in lines if ln.startswith("stage 2 dropped ROI")]) == 4


def test_a_stage_2_that_came_too_late_to_survey_anything_is_degraded():
    plans = [_plan(4300.0, 2, [], range(8), "8 ROIs")]
    statuses = [_status(1000.0, 1, "survey_done"), _status(4300.0, 2, "fine_survey"),
                _status(4400.0, 4, "done")]
    o = stage2_outcome(plans, statuses, ROIS)
    assert o.degraded.startswith("stage 2 surveyed no ROI of 8, planned 3300 s after stage 1 ended: "
                                 "ROI 0 over the energy budget (plan 1: 8 ROIs)")


def test_no_roi_above_the_threshold_is_not_degraded_but_no_stage_2_is():
    none = RoiSet(boat="b1", t=1000.0, rois=[], threshold=0.7, k=0)
    statuses = [_status(900.0, 1, "survey_done"), _status(1200.0, 4, "done")]
    assert not stage2_outcome([_plan(1000.0, 2, [], [], "0 ROIs")], statuses, none).degraded
    assert stage2_outcome([], statuses, None).degraded == \
        "stage 2 was never planned (no ROIs came from the habitat model)"
    running = statuses[:1]
    assert not stage2_outcome([], running, None).degraded  # not over yet


def test_the_launcher_summary_names_every_plan_and_says_degraded():
    flow = df.parse("""
mission: {name: t}
hosts: {shore: {boat: b1, listen: ["tcp/127.0.0.1:0"]}}
operators: {relay: {run: tests.runtime.opmods.relay, on: shore}}
""")
    w = MissionWatch(flow)
    w._on_roiset(ROIS)
    w._on_plan(StagePlan(boat="b1", t=0.0, stage=1, route_id=1, waypoints=[], length_m=900.0,
                         energy_wh=30.0))
    w._on_plan(_plan(4300.0, 2, [], range(8), "8 ROIs"))
    for st in (_status(1000.0, 1, "survey_done"), _status(4400.0, 4, "done")):
        w._on_status(st)
    text = "\n".join(w.summary_lines())
    assert "boat b1: stage 4 DEGRADED (planner: done)" in text
    assert "  degraded: stage 2 surveyed no ROI of 8, planned 3300 s after stage 1 ended" in text
    assert "  stage 1 plan: 900 m, 30.0 Wh" in text
    assert "  stage 2 plan 1 (route 2, t 4300 s)" in text
