"""Fish truth, schools and the sonar model."""

import math

import numpy as np
import pytest

from operators.domain.area import make_lake
from operators.sim.fish import FEATURES, FishParams, FishSchools, make_truth, sigmoid
from operators.sim.sonar import SonarParams, detect_fish, echogram_ping, schools_in_beam
from operators.sim.world import World


@pytest.fixture(scope="module")
def worlds():
    return {seed: World(make_lake("demo", seed), seed=seed) for seed in (0, 1, 2)}


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_truth_base_rate_hotspots_and_mixed_signs(worlds, seed):
    w = worlds[seed]
    t = w.truth
    assert t.feature_names == list(FEATURES)
    assert 0.10 <= t.frac_above_half <= 0.25
    assert len(t.hotspots_en) >= 3
    assert min(t.coef) < 0 < max(t.coef)
    assert all(1.2 <= abs(c) <= 2.8 for c in t.coef)
    # Every hotspot centre is in the water and the truth is high there.
    for e, n in t.hotspots_en:
        assert w.area.contains(e, n)
    g = w.truth_grid
    p = g["p"][g["water"]]
    assert np.all((p >= 0) & (p <= 1)) and np.all(np.isnan(g["p"][~g["water"]]))
    # The truth is not trivial: clear lows and highs.
    assert np.quantile(p, 0.05) < 0.1 and np.quantile(p, 0.98) > 0.8


def test_truth_probability_matches_the_grid(worlds):
    w = worlds[0]
    g = w.truth_grid
    sel = g["water"]
    vals = w.fields.sample(g["east_m"][sel], g["north_m"][sel], 0.0)
    assert np.allclose(w.truth.probability(vals), g["p"][sel])
    z = [(vals[k] - m) / s for k, m, s in zip(FEATURES, w.truth.mean, w.truth.scale)]
    assert np.allclose(sigmoid(np.dot(w.truth.coef, z) + w.truth.intercept), g["p"][sel])


def test_same_seed_same_truth_and_schools_different_seed_different(worlds):
    a, b = worlds[1], World(make_lake("demo", 1), seed=1)
    assert a.truth == b.truth
    assert np.array_equal(a.schools.home_e, b.schools.home_e)
    assert a.truth.coef != worlds[2].truth.coef


def test_schools_follow_the_truth(worlds):
    w = worlds[0]
    s = w.schools
    assert len(s) > 30
    g = w.truth_grid
    # p at each school's home (nearest grid cell) vs p of the lake in general.
    cell = w.fish_params.cell_m
    ix = np.clip(((s.home_e - g["east_m"][0, 0]) / cell).round().astype(int), 0, g["p"].shape[1] - 1)
    iy = np.clip(((s.home_n - g["north_m"][0, 0]) / cell).round().astype(int), 0, g["p"].shape[0] - 1)
    p_school = np.nan_to_num(g["p"][iy, ix])
    p_lake = g["p"][g["water"]]
    assert p_school.mean() > 0.5 > p_lake.mean()
    # Between the surface and the bottom, and in the water.
    bottom = w.bathymetry.depth_m(s.home_e, s.home_n)
    assert np.all(s.depth_m > 0) and np.all(s.depth_m < bottom)
    assert np.all(w.area.contains(s.home_e, s.home_n))


def test_schools_drift_slowly_and_stay_in_the_water(worlds):
    s = worlds[2].schools
    e0, n0 = s.positions(0.0)
    e1, n1 = s.positions(10.0)
    eh, nh = s.positions(3600.0)
    assert np.allclose(e0, s.home_e) and np.allclose(n0, s.home_n)
    assert np.hypot(e1 - e0, n1 - n0).max() < 1.0  # < 0.1 m/s
    moved = np.hypot(eh - e0, nh - n0)
    assert moved.max() > 1.0 and moved.max() <= 2 * 6.0 * math.sqrt(2) + 1e-9
    assert np.all(worlds[2].area.contains(eh, nh))


def test_beam_footprint_grows_with_depth(worlds):
    w = worlds[0]
    s = w.schools
    sp = SonarParams(beam_deg=20.0)
    i = int(np.argmax(s.depth_m))
    e, n = s.home_e[i], s.home_n[i]
    r_in = s.depth_m[i] * math.tan(math.radians(10.0)) + s.radius_m[i]
    hits = {d.school for d in schools_in_beam(e + 0.95 * r_in, n, 0.0, s, w.bathymetry, sp)}
    assert i in hits
    hits = {d.school for d in schools_in_beam(e + 1.05 * r_in, n, 0.0, s, w.bathymetry, sp)}
    assert i not in hits
    # Far from every school: nothing.
    far = [d for d in schools_in_beam(e, n, 0.0, s, w.bathymetry, SonarParams(beam_deg=1.0))
           if d.offset_m > s.radius_m[d.school] + 1.0]
    assert far == []


def test_detection_probability_drops_pings(worlds):
    w = worlds[0]
    s = w.schools
    e, n = s.home_e[0], s.home_n[0]
    rng = np.random.default_rng(0)
    got = sum(bool(detect_fish(e, n, 0.0, s, w.bathymetry, rng, SonarParams(p_detect=0.5)))
              for _ in range(400))
    assert 140 < got < 330  # at least school 0, seen on about half the pings (or more schools)
    none = [detect_fish(e, n, 0.0, s, w.bathymetry, rng, SonarParams(p_detect=0.0))
            for _ in range(20)]
    assert all(d == [] for d in none)


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_echogram_has_bottom_at_bathymetry_and_fish_at_school_depth(worlds, seed):
    w = worlds[seed]
    s = w.schools
    sp = SonarParams()
    rng = np.random.default_rng(seed)
    for i in range(0, len(s), max(1, len(s) // 8)):
        e, n = s.home_e[i], s.home_n[i]
        amp = echogram_ping(e, n, 0.0, s, w.bathymetry, rng, sp)
        assert amp.shape == (round(sp.max_range_m / sp.bin_m),)
        assert np.all(amp <= 0.0)  # dB re full scale: the emulator's encoding needs <= 0
        bottom = float(w.bathymetry.depth_m(e, n))
        k_bottom = int(np.argmax(amp))
        assert abs((k_bottom + 0.5) * sp.bin_m - bottom) <= sp.bin_m
        k_fish = int(s.depth_m[i] / sp.bin_m)
        if abs(s.depth_m[i] - bottom) > 0.8:
            assert amp[k_fish] > sp.noise_floor_db + 20.0
    # Over open water without fish, the column between surface and bottom is noise.
    g = w.truth_grid
    low = np.argwhere(g["water"] & (np.nan_to_num(g["p"], nan=1.0) < 0.01))
    for iy, ix in low[:: max(1, len(low) // 10)]:
        e, n = g["east_m"][iy, ix], g["north_m"][iy, ix]
        if schools_in_beam(e, n, 0.0, s, w.bathymetry, sp):
            continue
        amp = echogram_ping(e, n, 0.0, s, w.bathymetry, rng, sp)
        bottom = float(w.bathymetry.depth_m(e, n))
        mid = amp[int(1.0 / sp.bin_m): int((bottom - 0.5) / sp.bin_m)]
        if mid.size:
            assert mid.max() < sp.noise_floor_db + 12.0


def test_bad_fish_params_rejected():
    with pytest.raises(ValueError, match="target_frac"):
        FishParams(target_frac=1.5)
    with pytest.raises(ValueError, match="school_radius_m"):
        FishParams(school_radius_m=(3.0, 1.0))


def test_no_fish_params_give_an_empty_lake(worlds):
    w = worlds[0]
    s = FishSchools(w.truth_grid, w.bathymetry, FishParams(schools_per_ha=0.0), 0)
    assert len(s) == 0
    assert schools_in_beam(0.0, 0.0, 0.0, s, w.bathymetry) == []
    truth, _ = make_truth(w.area, w.fields, FishParams(target_frac=0.2), 0)
    assert 0.18 <= truth.frac_above_half <= 0.22
