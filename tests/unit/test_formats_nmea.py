"""NMEA 0183 (GGA, RMC) and GPS CSV readers and writers."""

from __future__ import annotations

import datetime as dt

import numpy as np
import pytest

from backend.errors import FormatError
from backend.formats.nmea import checksum, read_gps_csv, read_nmea, write_gps_csv, write_nmea


def _s(body: str) -> str:
    return f"${body}*{checksum(body)}\n"


GGA = "GPGGA,123519.00,4807.038,N,01131.000,E,1,08,0.9,545.4,M,46.9,M,,"
RMC = "GPRMC,123519.00,A,4807.038,N,01131.000,E,022.4,084.4,230394,003.1,W"


def test_checksum_known_sentence():
    # the classic example from the NMEA documentation
    assert checksum("GPGGA,123519,4807.038,N,01131.000,E,1,08,0.9,545.4,M,46.9,M,,") == "47"


def test_gga_with_rmc_date(tmp_path):
    p = tmp_path / "a.nmea"
    p.write_text(_s(RMC) + _s(GGA) + _s("GPGSV,3,1,11,03,03,111,00") + "garbage line\n")
    f = read_nmea(p)
    assert len(f) == 1 and f.absolute_time
    when = dt.datetime(1994, 3, 23, 12, 35, 19, tzinfo=dt.UTC).timestamp()
    assert f.timestamps[0] == pytest.approx(when)
    assert f.latlon[0] == pytest.approx([48 + 7.038 / 60, 11 + 31.0 / 60])
    assert f.altitude[0] == 545.4 and f.quality[0] == 1 and f.hdop[0] == 0.9


def test_rmc_only_and_south_west(tmp_path):
    p = tmp_path / "b.nmea"
    p.write_text(_s(RMC.replace(",N,", ",S,").replace(",E,", ",W,")) + _s(RMC.replace(",A,", ",V,")))
    f = read_nmea(p)
    assert len(f) == 2
    assert f.latlon[0] == pytest.approx([-(48 + 7.038 / 60), -(11 + 31 / 60)])
    assert np.isnan(f.latlon[1]).all() and f.quality.tolist() == [1, 0]


def test_no_date_gives_seconds_of_day_across_midnight(tmp_path):
    p = tmp_path / "c.nmea"
    p.write_text(_s(GGA.replace("123519.00", "235959.00")) + _s(GGA.replace("123519.00", "000001.00")))
    f = read_nmea(p)
    assert not f.absolute_time
    assert f.timestamps.tolist() == [86399.0, 86401.0]
    g = read_nmea(p, date="2008-05-01")
    assert g.absolute_time and g.timestamps[0] == pytest.approx(
        dt.datetime(2008, 5, 1, 23, 59, 59, tzinfo=dt.UTC).timestamp())


def test_logger_time_prefix(tmp_path):
    p = tmp_path / "d.nmea"
    p.write_text("1000.25 " + _s(GGA) + "1001.25 " + _s(GGA.replace("123519", "123520")))
    assert read_nmea(p).timestamps.tolist() == [1000.25, 1001.25]


def test_no_fix_is_nan(tmp_path):
    p = tmp_path / "e.nmea"
    p.write_text(_s("GPGGA,123519.00,,,,,0,00,,,M,,M,,"))
    f = read_nmea(p)
    assert np.isnan(f.latlon).all() and f.quality[0] == 0 and np.isnan(f.hdop[0])


@pytest.mark.parametrize("line,needle", [
    ("$" + GGA + "*00\n", "checksum mismatch"),
    (_s(GGA.replace("4807.038", "48x7.038")), "latitude not a number"),
    (_s(GGA.replace("545.4", "nan")), "not finite"),
    (_s(",".join(GGA.split(",")[:9])), "expected 15 fields"),
    (_s(GGA.replace(",N,", ",Q,")), "hemisphere"),
    (_s(GGA.replace("123519.00", "12a519")), "UTC time"),
    (_s(GGA.replace(",1,08,", ",x,08,")), "fix quality"),
    (_s(RMC.replace("230394", "2303")), "ddmmyy"),
])
def test_malformed_sentence_names_the_line(tmp_path, line, needle):
    p = tmp_path / "bad.nmea"
    p.write_text(_s(GGA) + line + _s(GGA))
    with pytest.raises(FormatError) as e:
        read_nmea(p)
    assert e.value.line == 2 and f"{p}:2" in str(e.value) and needle in str(e.value)


def test_empty_nmea(tmp_path):
    p = tmp_path / "x.nmea"
    p.write_text("\n\n")
    with pytest.raises(FormatError, match="no GGA or RMC"):
        read_nmea(p)


def test_write_read_round_trip(tmp_path):
    t = 1.2e9 + np.arange(4) * 0.5
    ll = np.array([[52.38876, 9.71132], [52.38877, 9.71133], [np.nan, np.nan], [-33.9, -151.2]])
    p = write_nmea(tmp_path / "out.nmea", t, ll, altitude=[50, 51, np.nan, 3], quality=[1, 2, 0, 1],
                   hdop=[1.1, 0.9, np.nan, 2.0])
    f = read_nmea(p)
    assert np.allclose(f.timestamps, t)
    assert np.allclose(f.latlon, ll, atol=1e-8, equal_nan=True)
    assert f.quality.tolist() == [1, 2, 0, 1]
    assert np.allclose(f.altitude, [50, 51, np.nan, 3], equal_nan=True)
    assert np.allclose(f.hdop, [1.1, 0.9, np.nan, 2.0], equal_nan=True)


def test_write_with_date_and_project(tmp_path):
    p = write_nmea(tmp_path / "o.nmea", [3600.0], [[52.3887593, 9.7113251]], date="2008-01-02")
    f = read_nmea(p)
    assert f.timestamps[0] == dt.datetime(2008, 1, 2, 1, tzinfo=dt.UTC).timestamp()
    g = f.to_gps()
    assert np.abs(g.xy[0]).max() < 1.0  # the paper's offset is at this spot
    assert g.quality.dtype == np.int8


# ---------------------------------------------------------------- CSV

def test_gps_csv_header_by_name(tmp_path):
    p = tmp_path / "g.csv"
    p.write_text("time,latitude,longitude,extra,hdop\n1.0,52.1,9.1,x,1.5\n2.0,,,y,\n")
    f = read_gps_csv(p)
    assert f.timestamps.tolist() == [1.0, 2.0]
    assert f.latlon[0].tolist() == [52.1, 9.1] and np.isnan(f.latlon[1]).all()
    assert f.hdop[0] == 1.5 and np.isnan(f.altitude).all()


def test_gps_csv_without_header_and_round_trip(tmp_path):
    p = tmp_path / "g.csv"
    p.write_text("1.0,52.1,9.1,40.0,2,0.8\n2.0,52.2,9.2,41.0,1,0.9\n")
    f = read_gps_csv(p)
    assert f.quality.tolist() == [2, 1] and f.altitude.tolist() == [40.0, 41.0]
    q = read_gps_csv(write_gps_csv(tmp_path / "h.csv", f))
    assert np.allclose(q.latlon, f.latlon) and np.allclose(q.timestamps, f.timestamps)


@pytest.mark.parametrize("row,needle", [("3.0,52.3\n", "expected 3 to 6"), ("3.0,north,9.3\n", "'north'"),
                                        ("nan,52.3,9.3\n", "non-finite"), ("3.0,95,9.3\n", "out of range"),
                                        ("3.0,52.3,9.3,1\n", "expected 3 columns")])
def test_gps_csv_bad_row_names_line(tmp_path, row, needle):
    p = tmp_path / "g.csv"
    p.write_text("1.0,52.1,9.1\n" + row) if "expected 3 to" not in needle else p.write_text(row)
    with pytest.raises(FormatError) as e:
        read_gps_csv(p)
    assert e.value.line == (1 if "expected 3 to" in needle else 2) and needle in str(e.value)


def test_gps_csv_header_missing_lat(tmp_path):
    p = tmp_path / "g.csv"
    p.write_text("time,lon\n1,9\n")
    with pytest.raises(FormatError, match="lat") as e:
        read_gps_csv(p)
    assert e.value.line == 1


def test_latlon_text_round_trip_property():
    from backend.formats.nmea import _fmt_latlon, _latlon

    rng = np.random.default_rng(7)
    lats = np.r_[rng.uniform(-89.9999, 89.9999, 1000), 0.0, -0.0, 1e-9, 52.3888, 89.99999999]
    lons = np.r_[rng.uniform(-179.9999, 179.9999, 1000), 0.0, -0.0, -1e-9, 9.7113, 179.99999999]
    for lat, lon in zip(lats, lons):
        a, h = _fmt_latlon(lat, True)
        b, g = _fmt_latlon(lon, False)
        assert abs(_latlon("x", 1, a, h, True) - lat) < 1e-8
        assert abs(_latlon("x", 1, b, g, False) - lon) < 1e-8
    # minutes that round up to 60 carry into the degrees
    assert _fmt_latlon(52.99999999999, True) == ("5300.0000000", "N")
