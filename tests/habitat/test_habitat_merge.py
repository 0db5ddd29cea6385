"""The habitat model's standby merge keeps every row: identity, not time."""

from collections import Counter

import msgspec
import numpy as np
import pytest

from oboat.messages import FishEvent, GpsFix, WaterSample
from operators.habitat.mission import HabitatMission, HabitatParams, State, merge_rows


def _survey(rng, n_seconds=50, per_second=4):
    """A real survey's shape: four samples a second stamped with the same whole second."""
    m = HabitatMission(HabitatParams(), "b1")
    m.stage = 1
    for s in range(n_seconds):
        for _ in range(per_second):
            m.add_fix(GpsFix(boat="b1", t=float(s), lat_deg=59.91 + rng.normal(0, 1e-5),
                             lon_deg=10.75 + rng.normal(0, 1e-5)))
            m.add_water(WaterSample(boat="b1", t=float(s), ph=float(rng.normal(7, 0.1)),
                                    temp_c=float(rng.normal(15, 1)), do_mgl=None))
        m.add_sonar(FishEvent(boat="b1", t=float(s), depth_m=2.0, strength_db=-40.0))
    return m


def _roundtrip(state: State) -> State:
    return msgspec.msgpack.decode(msgspec.msgpack.encode(state), type=State)


def test_a_self_merge_with_repeated_timestamps_loses_nothing():
    m = _survey(np.random.default_rng(1))
    before = (len(m.gps), len(m.water), len(m.events))
    assert before == (200, 200, 50)
    m.merge(_roundtrip(m.snapshot()))  # once dropped 3 of every 4 rows sharing a timestamp
    m.merge(_roundtrip(m.snapshot()))
    assert (len(m.gps), len(m.water), len(m.events)) == before


def test_a_partition_merge_keeps_both_sides_rows_once():
    rng = np.random.default_rng(2)
    full = _survey(rng)
    shore = HabitatMission(HabitatParams(), "b1")
    boat = HabitatMission(HabitatParams(), "b1")
    shore.restore(_roundtrip(full.snapshot()))
    boat.restore(_roundtrip(full.snapshot()))
    # Each side heard a different tail, both stamped with the same last seconds.
    shore.water = shore.water[:150]
    boat.water = boat.water[100:]
    boat.stage = 2  # the boat tagged what it heard with a later stage: still the same samples
    boat.water = [(r[0], 2.0) + r[2:] for r in boat.water]
    shore.merge(_roundtrip(boat.snapshot()))
    assert len(shore.water) == 200

    def samples(rows):  # the samples without the stage tag, NaN equal to NaN
        return Counter(tuple("nan" if v != v else v for v in r[:1] + r[2:]) for r in rows)

    assert samples(shore.water) == samples(full.water)


def test_out_of_order_arrival_is_merged_in_time_order():
    rng = np.random.default_rng(3)
    rows = [(float(t), float(v)) for t, v in zip(rng.integers(0, 10, 40), rng.normal(size=40))]
    mine, theirs = rows[::2], rows[1::2][::-1]  # theirs arrived backwards
    out = merge_rows(mine, theirs)
    assert sorted(out) == sorted(rows)
    assert [r[0] for r in out] == sorted(r[0] for r in rows)


@pytest.mark.parametrize("seed", range(20))
def test_merge_is_a_multiset_union_idempotent_and_commutative_in_content(seed):
    rng = np.random.default_rng(seed)
    pool = [(float(rng.integers(0, 5)), float(rng.integers(0, 3)), float("nan")) for _ in range(8)]
    a = [pool[i] for i in rng.integers(0, len(pool), 15)]
    b = [pool[i] for i in rng.integers(0, len(pool), 15)]

    def counts(rows):
        return Counter(tuple("nan" if v != v else v for v in r) for r in rows)

    ab = merge_rows(a, b)
    ca, cb = counts(a), counts(b)
    assert counts(ab) == {k: max(ca[k], cb[k]) for k in ca | cb}  # NaN rows too
    assert counts(merge_rows(ab, b)) == counts(ab) == counts(merge_rows(ab, a))
    assert counts(merge_rows(b, a)) == counts(ab)
