"""The mission store: WAL, de-duplication, queries, export round trips, crash safety."""

import csv
import sqlite3
import subprocess
import sys
import textwrap

import msgspec
import numpy as np
import pytest

from oboat.messages import ALL_TYPES, GpsFix, Metrics, Ping, WaterSample
from operators.recorder.keyfilter import KeyFilter, key_matches
from operators.recorder.store import (
    MissionStore, StoreWriter, export_csv, export_parquet, row_to_message, table_name, write_new)
from tests.recorder.synth_messages import key_for, random_message


def _fill(path, n, seed):
    rng = np.random.default_rng(seed)
    msgs = [random_message(rng, ALL_TYPES[i % len(ALL_TYPES)]) for i in range(n)]
    st = MissionStore(path)
    for m in msgs:
        st.insert(m, key_for(m))
    st.commit()
    return st, msgs


def test_store_is_in_wal_mode_with_normal_sync(tmp_path):
    st = MissionStore(tmp_path / "sub" / "m.db")
    assert st.journal_mode == "wal"
    assert st.db.execute("PRAGMA synchronous").fetchone()[0] == 1  # NORMAL
    st.close()
    # The mode is persistent: a fresh plain connection sees it too.
    assert sqlite3.connect(tmp_path / "sub" / "m.db").execute("PRAGMA journal_mode").fetchone()[0] == "wal"


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_every_inserted_message_is_queryable_by_type_key_and_time(tmp_path, seed):
    st, msgs = _fill(tmp_path / "m.db", 300, seed)
    assert st.count() == len(msgs)
    for cls in ALL_TYPES:
        want = sorted((m for m in msgs if type(m) is cls), key=lambda m: m.t)
        got = st.messages(cls.__name__)
        assert sorted(got, key=lambda m: m.t) == want
        assert st.count(cls.__name__) == len(want)
        assert st.messages(key=f"oboat/b1/test/{cls.__name__.lower()}") == got
        if want:
            assert st.last(cls.__name__).t == max(m.t for m in want)
    rng = np.random.default_rng(seed)
    for _ in range(20):
        lo, hi = np.sort(rng.uniform(0, 1000, 2))
        want = sorted((m.t for m in msgs if lo <= m.t <= hi))
        assert [m.t for m in st.messages(t_min=lo, t_max=hi)] == want
        assert st.count(t_min=lo, t_max=hi) == len(want)
    assert st.count(key_glob="oboat/b1/test/*") == len(msgs)
    assert st.count(boat="b2") == 0
    assert st.last("GpsFix", boat="nobody") is None


def test_redelivered_messages_are_stored_once(tmp_path):
    st = MissionStore(tmp_path / "m.db")
    m = GpsFix(boat="b1", t=1.0, lat_deg=59.9, lon_deg=10.7)
    assert st.insert(m, "oboat/b1/sensor/gps") is True
    assert st.insert(m, "oboat/b1/sensor/gps") is False
    assert st.insert(GpsFix(boat="b1", t=1.0, lat_deg=59.9, lon_deg=10.7), "oboat/b1/sensor/gps") is False
    # Same time, other content or other key: a different message.
    assert st.insert(GpsFix(boat="b1", t=1.0, lat_deg=59.9, lon_deg=10.8), "oboat/b1/sensor/gps") is True
    assert st.insert(m, "oboat/b1/sensor/gps2") is True
    st.commit()
    assert st.count() == 3
    # The typed table follows: no duplicate rows there either.
    assert len(st.typed_rows("GpsFix")[1]) == 3
    st.close()
    st = MissionStore(tmp_path / "m.db")  # and after a reopen
    assert st.insert(m, "oboat/b1/sensor/gps") is False


def test_typed_tables_hold_fields_as_columns_for_sql(tmp_path):
    st = MissionStore(tmp_path / "m.db")
    st.insert(WaterSample(boat="b1", t=3.0, ph=7.25, temp_c=None, do_mgl=8.0), "oboat/b1/sensor/water")
    st.insert(Metrics(boat="b1", t=4.0, name="roi", values={"auc": 0.75}, confusion=[[1, 2], [3, 4]]),
              "oboat/b1/habitat/metrics")
    st.commit()
    row = st.db.execute("SELECT t, ph, temp_c, do_mgl FROM water_sample").fetchone()
    assert row == (3.0, 7.25, None, 8.0)
    assert st.db.execute('SELECT json_extract("values", \'$.auc\') FROM metrics').fetchone()[0] == 0.75
    assert table_name("SitePredictions") == "site_predictions"


def test_older_file_gets_new_columns_added(tmp_path):
    path = tmp_path / "m.db"
    MissionStore(path).close()
    db = sqlite3.connect(path)
    db.execute("ALTER TABLE water_sample DROP COLUMN ec_us_cm")  # as if written before the field existed
    db.commit()
    db.close()
    st = MissionStore(path)
    st.insert(WaterSample(boat="b1", t=1.0, ec_us_cm=250.0), "k/w")
    st.commit()
    assert st.db.execute("SELECT ec_us_cm FROM water_sample").fetchone()[0] == 250.0


def test_mission_metadata_is_kept(tmp_path):
    st = MissionStore(tmp_path / "m.db")
    assert st.mission() is None
    st.set_mission("lake-a", 7, 12.5, "b1")
    st.set_mission("other", 8, 99.0, "b2")  # a restart does not overwrite the first start
    assert st.mission() == {"name": "lake-a", "seed": 7, "started_t": 12.5, "boat": "b1",
                            "schema_version": 1}


def test_readonly_open_of_missing_file_is_a_clear_error(tmp_path):
    with pytest.raises(FileNotFoundError, match="no mission store"):
        MissionStore(tmp_path / "nope.db", readonly=True)


def test_insert_rejects_a_non_catalogue_struct(tmp_path):
    import msgspec

    class GpsFix(msgspec.Struct):  # same name, not the catalogue's
        boat: str = "b1"
        t: float = 0.0

    with pytest.raises(TypeError, match="not a catalogue message"):
        MissionStore(tmp_path / "m.db").insert(GpsFix(), "k")


def _content(path):
    """Every row of every table and the schema, as SQLite holds them."""
    db = sqlite3.connect(path)
    schema = db.execute("SELECT type, name, tbl_name, sql FROM sqlite_master ORDER BY name").fetchall()
    rows = {name: db.execute(f"SELECT * FROM {name} ORDER BY rowid").fetchall()
            for kind, name, _, _ in schema if kind == "table"}
    db.close()
    return schema, rows


MISSION = dict(name="m", seed=0, started_t=0.0, boat="b1")


@pytest.mark.parametrize("seed,chunk", [(0, 5), (1, 5), (2, 1000)])
def test_bulk_writes_store_what_insert_stores(tmp_path, seed, chunk):
    """insert_many and write_new against insert one by one, every type with random
    fields: a small chunk holds one or two rows a type, so that a column is None in
    every row of it (left out of the statement), a large one mixes None and values."""
    rng = np.random.default_rng(seed)
    msgs = [random_message(rng, ALL_TYPES[i % len(ALL_TYPES)]) for i in range(8 * len(ALL_TYPES))]
    items = [(m, key_for(m)) for m in msgs]
    items += items[::7] + [(msgs[0], "oboat/b1/other/key")]  # repeats, and one on another key
    ref = MissionStore(tmp_path / "ref.db")
    ref.set_mission(**MISSION)
    assert sum(ref.insert(m, k) for m, k in items) == len(msgs) + 1
    ref.close()
    many = MissionStore(tmp_path / "many.db")
    many.set_mission(**MISSION)
    assert many.insert_many(items, chunk=chunk) == len(msgs) + 1
    assert many.insert_many(items[:9], chunk=chunk) == 0  # all stored already
    many.close()
    assert write_new(tmp_path / "new.db", items, mission=MISSION, chunk=chunk) == len(msgs) + 1
    want = _content(tmp_path / "ref.db")
    assert _content(tmp_path / "many.db") == want
    assert _content(tmp_path / "new.db") == want
    new = MissionStore(tmp_path / "new.db", readonly=True)
    assert new.journal_mode == "wal" and new.mission()["name"] == "m"
    assert new.db.execute("PRAGMA integrity_check").fetchone()[0] == "ok"
    new.close()
    assert not list(tmp_path.glob("*.part"))


def test_write_new_leaves_no_store_when_it_fails(tmp_path):
    import msgspec

    class GpsFix(msgspec.Struct):  # same name, not the catalogue's
        boat: str = "b1"
        t: float = 0.0

    good = (Ping(boat="b1", t=0.0, seq=0, sent_ns=0), "oboat/b1/test/ping")
    with pytest.raises(TypeError, match="not a catalogue message"):
        write_new(tmp_path / "m.db", [good] * 3 + [(GpsFix(), "k")], mission=MISSION, chunk=2)
    assert list(tmp_path.iterdir()) == []  # no store, no temporary file
    (tmp_path / "m.db").write_bytes(b"")
    with pytest.raises(FileExistsError):
        write_new(tmp_path / "m.db", [good], mission=MISSION)
    assert (tmp_path / "m.db").read_bytes() == b""


_LOADER = textwrap.dedent("""
    import sys
    from oboat.messages import Ping
    from operators.recorder.store import write_new

    def items():
        for i in range(10**9):
            if i == 5000:
                print("ready", flush=True)  # the load is under way: kill it here
            yield Ping(boat="b1", t=float(i), seq=i, sent_ns=0), "oboat/b1/test/ping"

    write_new(sys.argv[1], items(), mission=dict(name="m", seed=0, started_t=0.0), chunk=1000)
""")


def test_a_load_killed_midway_leaves_no_store(tmp_path):
    path = tmp_path / "m.db"
    proc = subprocess.Popen([sys.executable, "-c", _LOADER, str(path)], stdout=subprocess.PIPE,
                            text=True, cwd=str(__import__("pathlib").Path(__file__).parents[2]))
    try:
        assert proc.stdout.readline().strip() == "ready"  # blocks until the child is loading
        proc.kill()
        proc.wait(10)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert not path.exists()
    assert [p.suffix for p in tmp_path.iterdir()] == [".part"]  # what it had written so far


@pytest.mark.parametrize("seed", [3, 4])
def test_csv_export_round_trips_every_type(tmp_path, seed):
    st, msgs = _fill(tmp_path / "m.db", 120, seed)
    st.close()
    files = export_csv(tmp_path / "m.db", tmp_path / "csv")
    assert set(files) == {type(m).__name__ for m in msgs}
    back = []
    for tname, path in files.items():
        with path.open(newline="") as f:
            rows = list(csv.DictReader(f))
        assert len(rows) == sum(type(m).__name__ == tname for m in msgs)
        back += [row_to_message(tname, r) for r in rows]
    assert sorted(back, key=repr) == sorted(msgs, key=repr)


@pytest.mark.parametrize("seed", [5, 6])
def test_parquet_export_round_trips_every_type(tmp_path, seed):
    import pyarrow.parquet as pq

    st, msgs = _fill(tmp_path / "m.db", 120, seed)
    st.close()
    files = export_parquet(tmp_path / "m.db", tmp_path / "pq")
    back = []
    for tname, path in files.items():
        table = pq.read_table(path)
        assert table.schema.field("t").type == "double"
        back += [row_to_message(tname, r) for r in table.to_pylist()]
    assert sorted(back, key=repr) == sorted(msgs, key=repr)
    # Typed columns: a GpsFix latitude is a float64 column, not text.
    gps = pq.read_table(files["GpsFix"])
    assert str(gps.schema.field("lat_deg").type) == "double"
    assert str(gps.schema.field("fix_quality").type) == "int64"


@pytest.mark.parametrize("threaded", [True, False])
def test_writer_commits_in_batches_of_max_rows(tmp_path, threaded):
    seen = []
    w = StoreWriter(tmp_path / "m.db", flush_s=3600.0, max_rows=25, on_commit=seen.append,
                    threaded=threaded)
    for i in range(100):
        w.put(Ping(boat="b1", t=float(i), seq=i, sent_ns=0), "oboat/b1/test/ping")
    w.put(Ping(boat="b1", t=0.0, seq=0, sent_ns=0), "oboat/b1/test/ping")  # a duplicate
    w.close()
    assert seen[:4] == [25, 50, 75, 100]
    assert w.committed == 100 and w.duplicates == 1 and w.errors == 0
    assert MissionStore(tmp_path / "m.db").count("Ping") == 100


@pytest.mark.parametrize("threaded", [True, False])
def test_a_bad_row_in_a_batch_costs_only_itself(tmp_path, threaded):
    class NotInTheCatalogue(msgspec.Struct):
        boat: str
        t: float

    w = StoreWriter(tmp_path / "m.db", flush_s=3600.0, max_rows=10, threaded=threaded)
    for i in range(30):
        w.put(Ping(boat="b1", t=float(i), seq=i, sent_ns=0), "oboat/b1/test/ping")
        if i == 14:  # in the second batch, with a repeat of a stored row
            w.put(NotInTheCatalogue(boat="b1", t=1.0), "oboat/b1/test/x")
            w.put(Ping(boat="b1", t=3.0, seq=3, sent_ns=0), "oboat/b1/test/ping")
    w.close()
    assert (w.committed, w.duplicates, w.errors) == (30, 1, 1)
    assert "oboat/b1/test/x: not a catalogue message" in w.last_error
    store = MissionStore(tmp_path / "m.db")
    assert [m.seq for m in store.messages("Ping")] == list(range(30))


def test_writer_commits_a_lone_message_after_flush_s(tmp_path):
    from oboat.testing import wait_until

    w = StoreWriter(tmp_path / "m.db", flush_s=0.05, max_rows=1000)
    w.put(Ping(boat="b1", t=1.0, seq=1, sent_ns=0), "oboat/b1/test/ping")
    reader = MissionStore(tmp_path / "m.db", readonly=True)
    wait_until(lambda: reader.count() == 1, 5, what="the lone message committed")
    w.close()


def test_an_unthreaded_writer_commits_when_the_oldest_row_has_waited_flush_s(tmp_path,
                                                                             monkeypatch):
    from operators.recorder import store as store_mod

    wall = [100.0]
    monkeypatch.setattr(store_mod.time, "monotonic", lambda: wall[0])
    w = StoreWriter(tmp_path / "m.db", flush_s=5.0, max_rows=1000, threaded=False)
    w.put(Ping(boat="b1", t=1.0, seq=1, sent_ns=0), "oboat/b1/test/ping")
    wall[0] += 4.9
    w.put(Ping(boat="b1", t=2.0, seq=2, sent_ns=0), "oboat/b1/test/ping")
    reader = MissionStore(tmp_path / "m.db", readonly=True)
    assert reader.count() == 0 and w.committed == 0  # the oldest row is 4.9 s old
    wall[0] += 0.1
    w.put(Ping(boat="b1", t=3.0, seq=3, sent_ns=0), "oboat/b1/test/ping")
    assert reader.count() == 3 and w.committed == 3
    w.close()


@pytest.mark.parametrize("threaded", [True, False])
def test_writer_reports_a_bad_path_at_once(tmp_path, threaded):
    (tmp_path / "file").write_text("x")
    with pytest.raises(Exception):
        StoreWriter(tmp_path / "file" / "m.db", threaded=threaded)


_CHILD = textwrap.dedent("""
    import sys, time
    from oboat.messages import Ping
    from operators.recorder.store import StoreWriter
    w = StoreWriter(sys.argv[1], flush_s=0.01, max_rows=50,
                    on_commit=lambda n: print(n, flush=True))
    i = 0
    while True:
        w.put(Ping(boat="b1", t=float(i), seq=i, sent_ns=0, data=b"x" * 200), "oboat/b1/test/ping")
        i += 1
        while w._q.qsize() > 500:  # back-pressure so the queue stays small
            time.sleep(0.001)
""")


def test_rows_committed_before_a_sigkill_survive_and_the_file_opens(tmp_path):
    path = tmp_path / "m.db"
    proc = subprocess.Popen([sys.executable, "-c", _CHILD, str(path)], stdout=subprocess.PIPE,
                            text=True, cwd=str(__import__("pathlib").Path(__file__).parents[2]))
    try:
        last = 0
        for line in proc.stdout:  # blocks until the child reports a commit
            last = int(line)
            if last >= 3000:
                break
        proc.kill()  # SIGKILL, mid-stream
        proc.wait(10)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert last >= 3000
    db = sqlite3.connect(path)
    assert db.execute("PRAGMA integrity_check").fetchone()[0] == "ok"
    st = MissionStore(path)
    n = st.count()
    assert n >= last  # nothing reported committed is lost
    # Batches are committed in order: what survived is exactly a prefix.
    seqs = [m.seq for m in st.messages("Ping")]
    assert sorted(seqs) == list(range(n))
    assert len(st.typed_rows("Ping")[1]) == n
    st.insert(Ping(boat="b1", t=-1.0, seq=-1, sent_ns=0), "oboat/b1/test/ping")  # still writable
    st.commit()


@pytest.mark.parametrize("pattern,key,want", [
    ("oboat/b1/**", "oboat/b1/sensor/gps", True),
    ("oboat/b1/**", "oboat/b1", True),
    ("oboat/*/sensor/gps", "oboat/b2/sensor/gps", True),
    ("oboat/*/sensor/gps", "oboat/b2/sensor/gps/x", False),
    ("oboat/b1/sim/clock", "oboat/b1/sim/clock", True),
    ("oboat/b1/sim/clock", "oboat/b1/sim/truth", False),
    ("oboat/b1/op/**", "oboat/b1/op/planner/shore", True),
    ("oboat/**/gps", "oboat/b1/sensor/gps", True),
    ("oboat/**/gps", "oboat/b1/sensor/heading", False),
    ("oboat/b1/*", "oboat/b1/sensor/gps", False),
])
def test_key_patterns_follow_zenoh_wildcards(pattern, key, want):
    assert key_matches(pattern, key) is want


def test_key_filter_includes_then_excludes():
    f = KeyFilter(["oboat/b1/**"], ["oboat/b1/sim/clock", "oboat/b1/op/**"])
    assert f("oboat/b1/sensor/gps") and f("oboat/b1/sim/truth")
    assert not f("oboat/b1/sim/clock") and not f("oboat/b1/op/x/y") and not f("oboat/b2/sensor/gps")
