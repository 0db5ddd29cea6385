"""The habitat operator through the in-process harness, on scripted streams."""

import msgspec
import numpy as np
import pytest
from sklearn.cluster import KMeans

from oboat.harness import Harness
from oboat.messages import (Depth, EchoPing, FishEvent, GpsFix, MissionStatus, Roi, RoiSet,
                            WaterSample)
from operators.habitat.habitat_op import OPERATOR
from operators.habitat.mission import HabitatParams, State
from operators.habitat.model import HabitatClassifier
from operators.sim.synthetic_habitat import FEATURES, FRAME, Lake, sample_route, zigzag

OFFSET_S = 6.3  # sonar clock minus GPS clock


def leg(lake, rng, waypoints, t0, dt_sample=3.0):
    """Fixes every 1 s, samples 0.4 s after every third fix, fish events for label-1 samples."""
    tf, e, n = sample_route(waypoints, 1.5, 1.0, t0)
    lat, lon = FRAME.to_geodetic(e, n)
    fixes = [("gps", GpsFix(boat="b1", t=float(a), lat_deg=float(b), lon_deg=float(c)))
             for a, b, c in zip(tf, lat, lon)]
    ts = tf[:-1:int(dt_sample)] + 0.4
    k = np.searchsorted(tf, ts)
    w = ts - tf[k - 1]
    se = e[k - 1] + w * (e[k] - e[k - 1]) * 1.0
    sn = n[k - 1] + w * (n[k] - n[k - 1])
    X = lake.fields(se, sn)
    y = (rng.random(ts.size) < lake.p_fish(se, sn)).astype(int)
    water = [("water", WaterSample(boat="b1", t=float(t), ph=x[0], temp_c=x[1], do_mgl=x[2],
                                   turbidity_ntu=x[3])) for t, x in zip(ts, X)]
    jitter = rng.uniform(-0.5, 0.5, ts.size)
    fish = [("sonar", FishEvent(boat="b1", t=float(t + j + OFFSET_S), depth_m=3.0))
            for t, j, lab in zip(ts, jitter, y) if lab]
    temps = [("sonar", Depth(boat="b1", t=float(t + OFFSET_S), depth_m=8.0,
                             water_temp_c=float(x[1]))) for t, x in zip(ts, X)]
    msgs = sorted(fixes + water + fish + temps, key=lambda m: m[1].t)
    return msgs, ts, y, se, sn, X, tf[-1]


@pytest.fixture(scope="module")
def mission():
    lake = Lake(0, w=(3.0, -2.0, 4.0, -1.6), b=-3.0)
    rng = np.random.default_rng(1)
    s1, ts1, y1, e1, n1, X1, t_end = leg(lake, rng, zigzag(0, 0, 300, 200, 11), 0.0)
    hot = HabitatClassifier(FEATURES, calibration="none").fit(X1, y1).p_fish(X1) > 0.6
    centres = KMeans(3, n_init=4, random_state=0).fit(
        np.column_stack([e1[hot], n1[hot]])).cluster_centers_
    rois = []
    s2 = []
    t = t_end + 10
    for i, (ce, cn) in enumerate(centres):
        lat, lon = FRAME.to_geodetic(ce, cn)
        rois.append(Roi(roi_id=i + 1, lat_deg=float(lat), lon_deg=float(lon), radius_m=30.0))
        msgs, *_, t = leg(lake, rng, zigzag(ce - 25, cn - 25, ce + 25, cn + 25, 8), t, 2.0)
        s2 += msgs
        t += 10
    return dict(s1=s1, y1=y1, s2=s2, rois=RoiSet(boat="b1", t=t_end, rois=rois,
                                                threshold=0.6, k=3), t_end=t)


def run(h, msgs):
    for name, msg in msgs:
        h.feed(name, msg)


def stage1_published(mission, params):
    """What a harness with ``params`` (over PARAMS) published at the end of stage 1."""
    h = Harness(OPERATOR, {**PARAMS, **params}).start()
    h.feed("mission", status(1, "survey", 0.0))
    run(h, mission["s1"])
    h.feed("mission", status(1, "survey_done", 1.0))
    h.stop()
    return h.published


def status(stage, state, t):
    return MissionStatus(boat="b1", t=t, stage=stage, state=state)


PARAMS = {"clock_offset_s": OFFSET_S, "label_tolerance_s": 1.0, "save_every": 100,
          "grid_cell_m": 6.0, "n_draws": 16, "map_max_points": 120}


def test_full_mission_outputs(mission):
    h = Harness(OPERATOR, PARAMS).start()
    h.feed("mission", status(1, "survey", 0.0))
    run(h, mission["s1"])
    h.feed("mission", status(1, "survey_done", 1.0))
    pub = h.published
    assert [m.version for m in pub["model"]] == [1]
    sites = pub["sites"][0]
    assert sites.stage == 1 and len(sites.p_fish) == len(mission["y1"])
    # Label alignment is exact: offset and jitter are undone.
    assert sites.observed == mission["y1"].tolist()
    names = [m.name for m in pub["metrics"]]
    assert names == ["cv_grouped", "cv_random"]
    assert all(np.isfinite(m.values["auc"]) for m in pub["metrics"])
    assert np.array_equal(np.sign(pub["model"][0].coef), [1, -1, 1, -1])

    h.feed("mission", status(2, "running", 2.0))
    h.feed("rois", mission["rois"])
    run(h, mission["s2"])
    assert len(pub["model"]) == 1  # nothing more before stage 3
    h.feed("mission", status(3, "returning", 3.0))
    names = [m.name for m in pub["metrics"]]
    assert names == ["cv_grouped", "cv_random", "heldout_rois", "final"]
    held = pub["metrics"][2]
    assert held.values["auc"] >= 0.8 and held.values["model_version"] == 1
    assert [m.version for m in pub["model"]] == [1, 2]
    assert "stages 1-2" in pub["model"][1].trained_on
    assert sorted(m.roi_id for m in pub["map"]) == [1, 2, 3]
    for m in pub["map"]:
        assert len(m.p_fish) == m.nx * m.ny == len(m.sd)
    assert pub["sites"][1].stage == 2
    # Stage 4 "done" after the final evaluation publishes nothing twice.
    n = {k: len(v) for k, v in pub.items()}
    h.feed("mission", status(4, "done", 4.0))
    assert {k: len(v) for k, v in pub.items()} == n
    assert h.states, "state snapshots were saved"
    h.stop()


@pytest.mark.parametrize("weights", ["density", "sqrt_density", "capped_density", "decluster",
                                     "stage2_capped_density"])
def test_refit_weights_down_weight_the_dense_rois(mission, weights):
    def refined(params):
        h = Harness(OPERATOR, params).start()
        h.feed("mission", status(1, "survey", 0.0))
        run(h, mission["s1"])
        h.feed("mission", status(1, "survey_done", 1.0))
        h.feed("rois", mission["rois"])
        h.feed("mission", status(2, "running", 2.0))
        run(h, mission["s2"])
        h.feed("mission", status(3, "returning", 3.0))
        model = h.published["model"][-1]
        h.stop()
        return model

    plain = refined({**PARAMS, "calibration": "prior", "refit_weights": "none"})
    weighted = refined({**PARAMS, "calibration": "prior", "refit_weights": weights})
    assert plain.version == weighted.version == 2 and plain.n_train == weighted.n_train
    assert plain.coef != weighted.coef  # the weights changed the fit
    assert np.array_equal(np.sign(weighted.coef), [1, -1, 1, -1])


def test_auto_block_size_is_derived_and_published(mission):
    cv = stage1_published(mission, {"block_m": "auto"})["metrics"][0]
    # 300 x 200 m: between extent / 20 and extent / (2 folds).
    extent = np.hypot(300, 200)
    assert extent / 20 <= cv.values["block_m"] <= extent / 10 + 1e-9
    assert cv.values["block_m"] != 50.0 and cv.values["n_unscored"] == 0


def test_rois_after_stage3_still_trigger_final(mission):
    h = Harness(OPERATOR, PARAMS).start()
    h.feed("mission", status(1, "survey", 0.0))
    run(h, mission["s1"])
    h.feed("mission", status(2, "running", 1.0))  # stage-1 "survey_done" was missed
    run(h, mission["s2"])
    h.feed("mission", status(4, "done", 2.0))
    assert h.published["model"] == []
    h.feed("rois", mission["rois"])
    assert [m.version for m in h.published["model"]] == [1, 2]
    assert len(h.published["map"]) == 3


def test_standby_takes_over_from_snapshot_without_data_loss(mission):
    ref = Harness(OPERATOR, PARAMS).start()
    ref.feed("mission", status(1, "survey", 0.0))
    run(ref, mission["s1"])
    ref.feed("mission", status(1, "survey_done", 1.0))

    active = Harness(OPERATOR, PARAMS).start()
    active.feed("mission", status(1, "survey", 0.0))
    half = len(mission["s1"]) // 2
    snap_at = None
    for i, (name, msg) in enumerate(mission["s1"][:half]):
        n_states = len(active.states)
        active.feed(name, msg)
        if len(active.states) > n_states:
            snap_at = i
    assert snap_at is not None
    wire = msgspec.msgpack.encode(active.states[-1])
    m = active.op.logic
    rows = len(m.gps) + len(m.water) + len(m.events) + len(m.sonar_temp)
    assert len(wire) < 40 * rows  # compact: raw float64 rows, not per-field maps
    # The active host dies; the standby restores and the boat's store replays
    # what came after the snapshot.
    standby = Harness(OPERATOR, PARAMS, host="boat")
    standby.op.restore(msgspec.msgpack.decode(wire, type=State))
    standby.start()
    run(standby, mission["s1"][snap_at + 1:])
    standby.feed("mission", status(1, "survey_done", 1.0))
    assert standby.published["model"][0].coef == ref.published["model"][0].coef
    assert standby.published["sites"][0].observed == ref.published["sites"][0].observed
    assert standby.published["sites"][0].p_fish == ref.published["sites"][0].p_fish


def test_detects_fish_from_pings_and_publishes_them():
    h = Harness(OPERATOR, {"detect_from_pings": True}).start()
    rng = np.random.default_rng(3)
    for i in range(20):
        amp = -75 + rng.normal(0, 1.5, 200)
        amp[160:] = -20.0
        if 8 <= i <= 10:
            amp[60:63] = -45.0
        h.feed("sonar", EchoPing(boat="b1", t=float(i), bin_m=0.05, amplitude_db=amp.tolist()))
    h.feed("sonar", EchoPing(boat="b1", t=21.0, bin_m=0.0, amplitude_db=[1.0, 2.0, 3.0]))
    fish = h.published["fish"]
    assert len(fish) == 1 and fish[0].source == "echogram" and fish[0].t in (8.0, 9.0, 10.0)
    assert abs(fish[0].depth_m - 3.07) < 0.1
    assert h.op.logic.dropped["ping_bad"] == 1
    assert len(h.op.logic.events) == 1


def test_clock_offset_estimated_from_temperatures(mission):
    pub = stage1_published(mission, {"clock_offset_s": "estimate"})
    assert abs(pub["metrics"][0].values["clock_offset_s"] - OFFSET_S) < 0.2
    assert pub["sites"][0].observed == mission["y1"].tolist()


def test_bad_inputs_are_dropped_and_counted():
    h = Harness(OPERATOR).start()
    h.feed("gps", GpsFix(boat="b1", t=0.0, lat_deg=0.0, lon_deg=0.0, fix_quality=0))
    h.feed("gps", GpsFix(boat="b1", t=float("nan"), lat_deg=59.9, lon_deg=10.7))
    h.feed("water", WaterSample(boat="b1", t=1.0))
    h.feed("mission", status(1, "survey_done", 2.0))  # no data: no fit, no crash
    d = h.op.logic.dropped
    assert d["gps_no_fix"] == 1 and d["gps_bad"] == 1 and d["water_empty"] == 1
    assert h.published["model"] == []


def test_a_stage_1_without_fish_still_answers_the_planner_with_no_sites(mission):
    # No fish heard: no model can be fitted, but the planner waits for sites
    # at the end of stage 1; empty ones make it plan no ROIs and go home.
    h = Harness(OPERATOR, PARAMS).start()
    h.feed("mission", status(1, "survey", 0.0))
    run(h, [(name, msg) for name, msg in mission["s1"] if name != "sonar"])
    h.feed("mission", status(1, "survey_done", 1.0))
    assert h.published["model"] == []
    [sites] = h.published["sites"]
    assert sites.stage == 1 and sites.model_version == 0 and sites.p_fish == []


@pytest.mark.parametrize("bad", [{"features": ["ph", "salinity"]}, {"c": 0},
                                 {"clock_offset_s": "later"}, {"cv_folds": 1},
                                 {"unknown": 1}, {"refit_weights": "magic"}, {"block_m": 0},
                                 {"block_m": "big"},
                                 {"density_cell_m": 0}])
def test_bad_params_are_rejected(bad):
    with pytest.raises((ValueError, msgspec.ValidationError)):
        Harness(OPERATOR, bad)


def test_params_accept_integers_and_estimate():
    p = msgspec.convert({"clock_offset_s": 5, "features": ["ph", "do_mgl"]}, HabitatParams)
    assert p.clock_offset_s == 5.0 and p.features == ("ph", "do_mgl")


def test_after_a_partition_the_active_instance_merges_what_the_other_heard(mission):
    s1 = mission["s1"]
    ref = Harness(OPERATOR, PARAMS).start()
    ref.feed("mission", status(1, "survey", 0.0))
    run(ref, s1)
    ref.feed("mission", status(1, "survey_done", 1.0))

    shore = Harness(OPERATOR, PARAMS).start()
    shore.feed("mission", status(1, "survey", 0.0))
    cut = 2 * len(s1) // 3
    snap_at = None
    for i, (name, msg) in enumerate(s1[:cut]):
        n_states = len(shore.states)
        shore.feed(name, msg)
        if len(shore.states) > n_states:
            snap_at = i
    assert snap_at is not None and snap_at < cut - 1
    # The link is cut: the boat's standby takes over from the shore's last
    # snapshot and hears the rest; the shore hears nothing more.
    boat = Harness(OPERATOR, PARAMS, host="boat")
    boat.op.restore(msgspec.msgpack.decode(msgspec.msgpack.encode(shore.states[-1]), type=State))
    boat.start()
    run(boat, s1[cut:])
    # The link is back: the boat hands over; the shore merges its final state (twice: idempotent).
    final = msgspec.msgpack.decode(msgspec.msgpack.encode(boat.op.snapshot()), type=State)
    shore.op.merge(final)
    shore.op.merge(final)
    shore.feed("mission", status(1, "survey_done", 1.0))
    assert len(shore.op.logic.water) == len(ref.op.logic.water)
    assert shore.published["model"][0].coef == ref.published["model"][0].coef
    assert shore.published["sites"][0].p_fish == ref.published["sites"][0].p_fish


def test_a_late_status_of_an_earlier_stage_is_ignored(mission):
    h = Harness(OPERATOR, PARAMS).start()
    h.feed("mission", status(1, "survey", 0.0))
    run(h, mission["s1"])
    h.feed("mission", status(2, "fine_survey", 2.0))
    h.feed("mission", status(1, "survey_done", 1.0))  # from a cache, after the newer one
    assert h.op.logic.stage == 2 and not h.published.get("model")


def test_what_a_fit_publishes_is_stamped_when_it_is_sent(mission):
    # A fit charged to mission time: 3300 s pass while it runs (55 s of wall time at 60x).
    h = Harness(OPERATOR, PARAMS).start()
    h.feed("mission", status(1, "survey", 0.0))
    run(h, mission["s1"])
    h.jump(4548.0)
    fit = h.op.logic._stage1

    def slow_fit(now_s):
        out = fit(now_s)
        h.jump(now_s + 3300.0)
        return out

    h.op.logic._stage1 = slow_fit
    h.feed("mission", status(1, "survey_done", 4548.0))
    sent = [m for name in ("model", "sites", "metrics") for m in h.published[name]]
    assert sent and all(m.t == 4548.0 + 3300.0 for m in sent), sorted({m.t for m in sent})


def with_salinity(msgs, every=10):
    """The stream with turbidity moved into WaterSample.extra as salinity_psu (a stand-in
    water variable that drives the fish as turbidity does); every ``every``-th sample
    lacks it. Returns the stream and how many samples lack it."""
    out, lacking, k = [], 0, 0
    for name, msg in msgs:
        if name == "water":
            extra = {} if k % every == 0 else {"salinity_psu": msg.turbidity_ntu}
            lacking += k % every == 0
            k += 1
            msg = msgspec.structs.replace(msg, turbidity_ntu=None, extra=extra)
        out.append((name, msg))
    return out, lacking


def test_a_feature_from_extra_is_fitted_and_samples_lacking_it_are_counted(mission):
    s1, lacking = with_salinity(mission["s1"])
    params = {**PARAMS, "features": ["ph", "temp_c", "do_mgl", "salinity_psu"]}
    h = Harness(OPERATOR, params).start()
    h.feed("mission", status(1, "survey", 0.0))
    run(h, s1)
    h.feed("mission", status(1, "survey_done", 1.0))
    [model] = h.published["model"]
    assert model.feature_names == ["ph", "temp_c", "do_mgl", "salinity_psu"]
    # Left out, not zero-filled: the fit saw only the samples that have salinity.
    assert lacking > 10 and model.n_train == len(mission["y1"]) - lacking
    assert len(h.published["sites"][0].p_fish) == model.n_train
    assert h.op.logic.dropped["missing_salinity_psu"] == lacking
    assert np.array_equal(np.sign(model.coef), [1, -1, 1, -1])
    # A standby restored from the snapshot has the extra column too.
    other = Harness(OPERATOR, params)
    other.op.restore(h.op.snapshot())
    np.testing.assert_array_equal(other.op.logic.dataset()["X"], h.op.logic.dataset()["X"])
    h.stop()


def test_a_snapshot_without_the_extra_column_restores_it_as_missing(mission):
    old = Harness(OPERATOR, PARAMS)
    for name, msg in with_salinity(mission["s1"][:200])[0]:
        if name == "water":
            old.op.logic.add_water(msg)
    state = msgspec.structs.replace(old.op.snapshot(), water_columns=[])  # an older snapshot
    new = Harness(OPERATOR, {**PARAMS, "features": ["ph", "salinity_psu"]})
    new.op.restore(state)
    rows = np.array(new.op.logic.water)
    assert rows.shape[1] == 2 + 6 + 1 and np.isnan(rows[:, -1]).all()
    np.testing.assert_array_equal(rows[:, :8], np.array(old.op.logic.water))


@pytest.mark.parametrize("features", [["ph", "nitrate_xyz"], ["salinity"]])
def test_check_names_an_unknown_feature(features):
    from oboat.operator import MissionContext, ParamError

    params = OPERATOR.decode_params({"features": features})
    with pytest.raises(ParamError) as err:
        OPERATOR.check(params, MissionContext())
    assert err.value.field == "features" and features[-1] in str(err.value)
    OPERATOR.check(OPERATOR.decode_params({"features": ["ph", "chlorophyll_ugl"]}), MissionContext())


def test_replaying_a_recorded_mission_refits_what_the_operator_fitted(mission, tmp_path):
    """replay_store (bench/refined_map.py's refits) gives the live operator's models."""
    from oboat import keys
    from operators.habitat.replay import replay_store
    from operators.recorder.store import MissionStore

    params = {**PARAMS, "refit_weights": "none"}
    stream = [("mission", status(1, "survey", 0.0))] + mission["s1"] \
        + [("mission", status(1, "survey_done", mission["s1"][-1][1].t + 0.5)),
           ("rois", mission["rois"]),
           ("mission", status(2, "running", mission["s1"][-1][1].t + 1.0))] + mission["s2"] \
        + [("mission", status(3, "returning", mission["t_end"]))]
    h = Harness(OPERATOR, params).start()
    run(h, stream)
    live = h.published["model"]
    h.stop()
    key = {"gps": keys.sensor("b1", "gps"), "water": keys.sensor("b1", "water"),
           "sonar": keys.sensor("b1", "sonar"), "mission": keys.boat_key("b1", "state/mission"),
           "rois": keys.boat_key("b1", "plan/rois")}
    store = MissionStore(tmp_path / "m.db")
    for name, msg in stream:  # the synthetic streams carry numpy floats: as plain floats
        plain = msgspec.msgpack.decode(msgspec.msgpack.encode(msg, enc_hook=float), type=type(msg))
        store.insert(plain, key[name])
    store.close()
    replayed = replay_store(tmp_path / "m.db", msgspec.convert(params, HabitatParams),
                            until_final=True)
    assert [m.version for m in live] == [1, 2]
    for a, b in ((live[0], replayed.model1), (live[1], replayed.model)):
        np.testing.assert_allclose(a.coef, b.coef)
        assert a.n_train == b.n_train
    refit = replayed.fit_refined("none")
    np.testing.assert_allclose(refit.coef_, HabitatClassifier.from_message(live[1]).coef_)
    assert not np.allclose(replayed.fit_refined("decluster").coef_, refit.coef_)
