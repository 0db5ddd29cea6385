"""``oboat run`` renames an earlier mission's store instead of appending to it."""

from __future__ import annotations

import os
import sqlite3

from oboat import dataflow as df
from oboat.cli import set_aside_mission_files
from operators.recorder.store import MissionStore


def _flow(tmp_path):
    return df.parse(f"""
mission: {{name: t, seed: 3}}
hosts:
  shore: {{listen: ["tcp/127.0.0.1:7447"]}}
  boat-1: {{boat: b1, connect: ["tcp/127.0.0.1:7447"]}}
operators:
  src: {{run: tests.runtime.opmods.source, on: boat-1}}
  store-boat: {{run: operators.recorder.recorder_op, on: boat-1, with: {{path: {tmp_path}/boat.db}}}}
  store-shore: {{run: operators.recorder.recorder_op, on: shore, with: {{path: {tmp_path}/m.db}}}}
""")


def test_an_earlier_missions_store_is_renamed_with_its_wal(tmp_path):
    flow = _flow(tmp_path)
    assert set_aside_mission_files(flow) == []  # nothing there yet
    st = MissionStore(tmp_path / "m.db")
    st.db.execute("CREATE TABLE probe (x)")
    st.db.execute("INSERT INTO probe VALUES (42)")
    st.db.commit()  # in the WAL until a checkpoint: the -wal file must move too
    assert (tmp_path / "m.db-wal").exists()
    os.utime(tmp_path / "m.db", (1_700_000_000, 1_700_000_000))
    moved = set_aside_mission_files(flow, ["shore", "boat-1"])
    st.close()
    new = tmp_path / "m.20231114-221320.db"
    assert moved == [(tmp_path / "m.db", new)]
    assert not (tmp_path / "m.db").exists() and not (tmp_path / "m.db-wal").exists()
    db = sqlite3.connect(new)
    assert db.execute("SELECT x FROM probe").fetchall() == [(42,)]
    db.close()


def test_only_the_hosts_run_have_their_files_moved_and_names_do_not_clash(tmp_path):
    flow = _flow(tmp_path)
    for name in ("boat.db", "m.db"):
        (tmp_path / name).write_bytes(b"old")
        os.utime(tmp_path / name, (1_700_000_000, 1_700_000_000))
    (tmp_path / "m.20231114-221320.db").write_bytes(b"older")
    moved = set_aside_mission_files(flow, ["shore"])
    assert moved == [(tmp_path / "m.db", tmp_path / "m.20231114-221320-2.db")]
    assert (tmp_path / "boat.db").exists()  # boat-1 is not run here
    assert (tmp_path / "m.20231114-221320.db").read_bytes() == b"older"
