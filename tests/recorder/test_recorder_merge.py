"""The recorder's catch-up merges rows by identity (key and content), not time."""

import numpy as np

from oboat.messages import WaterSample
from operators.recorder.catchup import ingest_batch, read_batch
from operators.recorder.store import MissionStore

KEY = "oboat/b1/sensor/water"


def _samples(seed, n_seconds=30, per_second=4):
    """Four samples a second sharing one whole-second timestamp, as a real survey's."""
    rng = np.random.default_rng(seed)
    return [WaterSample(boat="b1", t=float(s), ph=float(rng.normal(7, 0.1)),
                        temp_c=float(rng.normal(15, 1)))
            for s in range(n_seconds) for _ in range(per_second)]


def _store(path, msgs):
    st = MissionStore(path)
    for m in msgs:
        st.insert(m, KEY)
    st.commit()
    return st


def _catch_up(src, dst: MissionStore) -> None:
    since = 0
    while True:
        batch = read_batch(src, since, 50)
        since = ingest_batch(batch, dst.insert).next_since_id
        if not batch.more:
            break
    dst.commit()


def test_repeated_timestamps_all_stored_and_a_self_merge_adds_nothing(tmp_path):
    msgs = _samples(1)
    st = _store(tmp_path / "boat.db", msgs)
    assert st.count() == 120  # 30 timestamps, 4 samples each
    _catch_up(tmp_path / "boat.db", st)  # the store merges its own rows
    assert st.count() == 120
    st.close()


def test_out_of_order_arrival_and_overlap_are_merged_once(tmp_path):
    msgs = _samples(2)
    boat = _store(tmp_path / "boat.db", msgs)
    rng = np.random.default_rng(3)
    live = [msgs[i] for i in rng.permutation(len(msgs))[:70]]  # what the shore heard, shuffled
    shore = _store(tmp_path / "shore.db", live)
    _catch_up(tmp_path / "boat.db", shore)
    assert shore.count() == 120
    got = sorted((m.t, m.ph, m.temp_c) for m in shore.messages("WaterSample"))
    assert got == sorted((m.t, m.ph, m.temp_c) for m in msgs)
    boat.close()
    shore.close()
