"""`oboat import`: every supported layout, written by the tests, into a mission store."""

from datetime import datetime, timezone

import numpy as np
import pytest

from oboat import cli
from oboat.messages import Depth, FishEvent, GpsFix, WaterSample
from operators.recorder.store import MissionStore
from operators.survey.importer import read_survey_file
from operators.survey.tables import STATION_STEP_S

from . import fixtures


def epoch(text):
    return datetime.fromisoformat(text).replace(tzinfo=timezone.utc).timestamp()


def by_type(res, cls):
    return [m for m, _ in res.messages if isinstance(m, cls)]


@pytest.mark.parametrize("encoding", ["utf-8", "utf-16", "latin-1"])
def test_korexo_export(tmp_path, encoding):
    # latin-1: µ and ° exist in it, as in older Windows exports.
    res = read_survey_file(str(fixtures.korexo(tmp_path, encoding)), tz="Europe/Oslo")
    assert res.kind == "sonde"
    w = by_type(res, WaterSample)
    t0 = epoch("2021-06-01T08:00:00")  # 10:00 in Oslo (CEST)
    assert [s.t for s in w] == [t0, t0 + 0.5, t0 + 1.0, t0 + 3.0]
    assert res.counts["duplicates_dropped"] == 1 and res.counts["preamble_lines"] == 4
    issues = {i.line: i.reason for i in res.issues}
    assert set(issues) == {10, 11, 12}
    assert "does not match" in issues[10] and "cells" in issues[11] and "abc" in issues[12]
    first = w[0]
    assert first.ph == 7.2 and first.temp_c == 20.0 and first.ec_us_cm == 120.0
    assert first.extra["turbidity_fnu"] == -0.5 and "turbidity_ntu" not in first.extra
    assert first.turbidity_ntu is None  # FNU is not NTU
    assert first.extra["do_sat_pct"] == 103.4 and first.extra["chlorophyll_rfu"] == 1.1
    # mg/L derived from % saturation at 20 °C and the salinity from conductivity.
    assert first.do_mgl == pytest.approx(9.40, abs=0.01)
    assert first.extra["salinity_psu"] == pytest.approx(0.06, abs=0.01)
    assert w[1].do_mgl is None and "do_sat_pct" not in w[1].extra  # NA stays missing
    assert "chlorophyll_rfu" not in w[2].extra  # blank cell
    assert w[3].ec_us_cm is None and w[3].extra["do_sat_pct"] == 101.0  # bad cell: only it
    assert res.implausible == {"ph above 14": 1, "turbidity_fnu below 0": 1}
    fixes = by_type(res, GpsFix)
    assert len(fixes) == 4 and fixes[0].lat_deg == 59.9 and fixes[0].t == t0
    assert any(d.startswith("do_mgl from do_sat_pct") for d in res.derived)


def test_generic_csv_with_map_units_offsets_and_repeats(tmp_path):
    path = str(fixtures.generic_csv(tmp_path))
    res = read_survey_file(path, mapping={"chl_a_ugl": "chlorophyll_ugl"},
                           units={"turb NTU": "FNU"})
    w = by_type(res, WaterSample)
    t0 = epoch("2021-06-01T08:00:00")
    # +02:00 read; the fraction kept; the repeated second spread over it.
    assert [s.t for s in w] == [t0, t0 + 0.25, t0 + 1.0, t0 + 1.5, t0 + 2.0]
    assert res.counts["times_spread"] == 1
    assert w[0].temp_c == pytest.approx(20.0) and w[0].extra["depth_m"] == pytest.approx(3.048)
    assert w[0].extra["turbidity_fnu"] == 1.0 and w[0].extra["chlorophyll_ugl"] == 2.5
    assert "turbidity_fnu" not in w[1].extra  # N/A
    assert res.implausible == {"do_mgl above 25": 1, "turbidity_fnu below 0": 1}
    assert len(by_type(res, GpsFix)) == 4  # the last row has no position, still a sample
    assert any("'sensor' ignored" in x for x in res.warnings)
    assert not res.issues


def test_a_variable_without_a_unit_is_not_guessed(tmp_path):
    p = tmp_path / "nounit.csv"
    p.write_text("time,temp,ph\n2021-06-01T08:00:00Z,12,7\n")
    res = read_survey_file(str(p))
    assert any("no unit" in x and "--units" in x for x in res.warnings)
    assert by_type(res, WaterSample)[0].temp_c is None
    res = read_survey_file(str(p), units={"temp": "degC"})
    assert by_type(res, WaterSample)[0].temp_c == 12.0


def test_naive_times_without_a_zone_are_read_as_utc_and_said_so(tmp_path):
    a, b = fixtures.semicolon_tsv(tmp_path)
    ra, rb = read_survey_file(str(a)), read_survey_file(str(b), tz="+01:00")
    wa, wb = by_type(ra, WaterSample), by_type(rb, WaterSample)
    assert [s.temp_c for s in wa] == [12.5, 12.6] and [s.ph for s in wa] == [7.1, 7.2]
    assert any("read as UTC" in x for x in ra.warnings)
    assert wa[0].t == epoch("2021-06-01T08:00:00") and wb[0].t == wa[0].t - 3600
    assert not any("read as UTC" in x for x in rb.warnings)


def test_gpx_track(tmp_path):
    pts = [("2021-06-01T08:00:00Z", 59.9, 10.7), ("2021-06-01T08:00:05Z", 59.9001, 10.7001),
           (None, 59.9002, 10.7002), ("2021-06-01T08:00:10Z", 95.0, 10.7)]
    res = read_survey_file(str(fixtures.gpx(tmp_path, pts)))
    fixes = by_type(res, GpsFix)
    assert res.kind == "gpx" and [f.t for f in fixes] == [epoch("2021-06-01T08:00:00"),
                                                          epoch("2021-06-01T08:00:05")]
    assert fixes[0].alt_m == 101.5 and fixes[0].utc_s == fixes[0].t
    assert [(i.line, i.reason) for i in res.issues] == [
        (7, "track point without a time"), (8, "position 95.0, 10.7 out of range")]
    assert res.counts == {"points": 4, "waypoints": 1}


def test_nmea_log(tmp_path):
    res = read_survey_file(str(fixtures.nmea_log(tmp_path)))
    fixes, depths = by_type(res, GpsFix), by_type(res, Depth)
    t0 = epoch("2021-06-01T08:00:00")
    assert res.kind == "nmea" and [f.t for f in fixes] == [t0, t0 + 1, t0 + 2]
    assert fixes[0].lat_deg == pytest.approx(59 + 54 / 60) and fixes[0].fix_quality == 1
    assert [d.depth_m for d in depths] == [3.0, 4.0, 5.0]
    assert depths[1].water_temp_c == 14.5
    assert [i.line for i in res.issues] == [6] and "checksum" in res.issues[0].reason


def test_marks_and_station_tables(tmp_path):
    res = read_survey_file(str(fixtures.marks(tmp_path)))
    ev = by_type(res, FishEvent)
    assert res.kind == "marks" and [e.note for e in ev] == ["big arch", ""]
    assert all(e.source == "manual" for e in ev) and [i.line for i in res.issues] == [4]

    res = read_survey_file(str(fixtures.stations(tmp_path)))
    assert res.kind == "stations"
    fixes, w, ev = by_type(res, GpsFix), by_type(res, WaterSample), by_type(res, FishEvent)
    day = epoch("2021-06-01T00:00:00")
    # One date for all: the stations are put STATION_STEP_S apart in file order.
    assert [f.t for f in fixes] == [day + k * STATION_STEP_S for k in range(3)]
    assert [s.t for s in w] == [day, day + STATION_STEP_S]  # S3: presence not given
    assert [e.t for e in ev] == [day] and ev[0].source == "station" and "count 3" in ev[0].note
    assert w[0].extra == {"salinity_psu": 0.2} and w[0].temp_c == 15.0
    reasons = {i.line: i.reason for i in res.issues if "not used" not in i.reason or i.line == 4}
    assert "presence not given" in reasons[4] and "not on Earth" in reasons[5]
    assert [i.line for i in res.issues] == [4, 5, 5]  # S4: bad position, so not used


def test_cli_import_writes_the_store_and_refuses_to_mix(tmp_path, capsys):
    files = [str(fixtures.korexo(tmp_path)), str(fixtures.marks(tmp_path)),
             str(fixtures.gpx(tmp_path, [("2021-06-01T08:00:00Z", 59.9, 10.7)]))]
    out = str(tmp_path / "survey.db")
    assert cli.main(["import", *files, "--out", out, "--tz", "Europe/Oslo"]) == 0
    text = capsys.readouterr().out
    assert "korexo.csv:10:" in text and "implausible" in text
    st = MissionStore(out, readonly=True)
    counts, info = st.counts_by_type(), st.mission()
    st.close()
    assert counts == {"FishEvent": 2, "GpsFix": 5, "WaterSample": 4}
    assert info["boat"] == "b1" and info["started_t"] == epoch("2021-06-01T08:00:00")
    log = (tmp_path / "survey.db.import.txt").read_text()
    assert "marks.csv:4:" in log and "korexo.csv:12:" in log
    assert cli.main(["import", files[1], "--out", out]) == 2
    assert "exists" in capsys.readouterr().err
    assert cli.main(["import", files[1], "--out", out, "--append"]) == 0
    assert "2 already there" in capsys.readouterr().out


def test_the_named_sample_fields_are_water_samples_own():
    # The import gives each of them to WaterSample by name (the rest go in extra).
    from operators.survey.units import SAMPLE_FIELDS

    assert set(WaterSample.__struct_fields__) == {"boat", "t", "extra", *SAMPLE_FIELDS}


def test_insert_many_stores_what_insert_stores(tmp_path):
    msgs = [(WaterSample(boat="b1", t=float(i), ph=7.0, extra={"depth_m": i / 10}),
             "oboat/b1/sensor/water") for i in range(50)]
    msgs += [(GpsFix(boat="b1", t=float(i), lat_deg=59.9, lon_deg=10.7), "oboat/b1/sensor/gps")
             for i in range(50)]
    a, b = MissionStore(tmp_path / "a.db"), MissionStore(tmp_path / "b.db")
    for m, k in msgs:
        a.insert(m, k)
    a.commit()
    assert b.insert_many(msgs + msgs[:5], chunk=7) == 100
    assert b.insert_many(msgs[10:20]) == 0
    for tname in ("WaterSample", "GpsFix"):
        assert a.typed_rows(tname) == b.typed_rows(tname)
    rows = lambda s: s.db.execute("SELECT * FROM messages ORDER BY id").fetchall()  # noqa: E731
    assert rows(a) == rows(b)
    idx = lambda s: sorted(r[0] for r in s.db.execute(  # noqa: E731
        "SELECT name FROM sqlite_master WHERE type = 'index'"))
    assert idx(a) == idx(b)
    a.close()
    b.close()


def test_time_parser_fast_path_agrees_with_strptime_across_daylight_saving():
    from operators.survey.times import TimeParser, parse_zone

    zone = parse_zone("Europe/Oslo")
    p = TimeParser(["03/27/2021 01:30:00"], "%m/%d/%Y %H:%M:%S", zone)
    rng = np.random.default_rng(0)
    for day, hh, mm, ss in zip(rng.integers(1, 28, 200), rng.integers(0, 24, 200),
                               rng.integers(0, 60, 200), rng.integers(0, 60, 200)):
        for month in (3, 6, 10):  # the spring and autumn changes, and summer
            text = f"{month:02d}/{day:02d}/2021 {hh:02d}:{mm:02d}:{ss:02d}"
            want = datetime.strptime(text, "%m/%d/%Y %H:%M:%S").replace(tzinfo=zone).timestamp()
            assert p(text) == want, text
    assert p("06/01/2021 10:00:00.25") == epoch("2021-06-01T08:00:00") + 0.25
    for bad in ("06/01/2021 24:00:00", "06/01/2021 10:61:00", "13/01/2021 10:00:00", "x y"):
        with pytest.raises(ValueError):
            p(bad)
    assert TimeParser(["1.5"]).kind == "epoch" and TimeParser(["1.5"])("2.5") == 2.5


def test_time_parser_many_agrees_with_one_by_one():
    """parse_many (numpy, the import's path) gives each text's value or error as __call__."""
    from operators.survey.times import TimeParser, parse_zone

    rng = np.random.default_rng(1)
    texts = []
    for _ in range(2000):
        month, day = rng.integers(1, 14), rng.integers(1, 33)
        hh, mm, ss = rng.integers(0, 26), rng.integers(0, 62), rng.integers(0, 62)
        form = rng.integers(0, 6)
        if form == 0:
            texts.append(f"{month:02d}/{day:02d}/2021 {hh:02d}:{mm:02d}:{ss:02d}")
        elif form == 1:
            texts.append(f"{month}/{day}/2021 {hh}:{mm:02d}")
        elif form == 2:
            texts.append(f"{month:02d}/{day:02d}/2021 {hh:02d}:{mm:02d}:{ss:02d}.{ss}")
        elif form == 3:
            texts.append(f" {month:02d}/{day:02d}/2021  {hh:02d}:{mm:02d}:{ss:02d} ")
        elif form == 4:
            texts.append(f"{month:02d}/{day:02d}/2021 {hh:02d}-{mm:02d}-{ss:02d}")
        else:
            texts.append(f"{month:02d}/{day:02d}/2021 ٠١:{mm:02d}:{ss:02d}")  # Arabic digits
    for zone in (None, parse_zone("Europe/Oslo")):
        one = TimeParser(texts[:5], "%m/%d/%Y %H:%M:%S", zone)
        many = TimeParser(texts[:5], "%m/%d/%Y %H:%M:%S", zone)
        want, want_err = [], []
        for i, s in enumerate(texts):
            try:
                want.append(one(s))
            except ValueError as exc:
                want.append(np.nan)
                want_err.append((i, str(exc)))
        got, got_err = many.parse_many(texts)
        np.testing.assert_array_equal(got, np.array(want))
        assert got_err == want_err and 100 < len(got_err) < 1900
        assert many.naive == one.naive


def test_replay_of_a_field_store_does_not_plan_in_the_demo_lake(tmp_path, capsys):
    out = str(tmp_path / "survey.db")
    assert cli.main(["import", str(fixtures.korexo(tmp_path)), "--out", out]) == 0
    capsys.readouterr()
    assert cli.main(["replay", out, "--out", str(tmp_path / "replay")]) == 1
    err = capsys.readouterr().err
    assert "not a simulated mission" in err and "oboat analyze" in err
