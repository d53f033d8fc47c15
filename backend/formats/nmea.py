"""GPS: NMEA 0183 logs (GGA and RMC sentences, any talker) and GPS CSV files.

A fix comes from each GGA sentence (quality, HDOP, altitude); files with RMC only give
one fix per RMC. Times are UTC seconds since the Unix epoch when a date is known (from
RMC or the `date` argument), else seconds of the day (continuing past midnight).
A line may start with a number before the `$`: a logger's receive time, used instead.
"""

from __future__ import annotations

import datetime as dt
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..errors import FormatError
from ._textio import is_float, iter_csv_records, write_text_atomic
from .carmen import read_lines


@dataclass
class NmeaFixes:
    timestamps: np.ndarray  # (K,) float64 seconds
    latlon: np.ndarray  # (K, 2) degrees WGS84, NaN without a fix
    altitude: np.ndarray  # (K,) metres above mean sea level, NaN if unknown
    quality: np.ndarray  # (K,) int8: GGA fix quality (0 none, 1 GPS, 2 DGPS, 4 RTK, ...)
    hdop: np.ndarray  # (K,) float64, NaN if unknown
    absolute_time: bool = True  # False: timestamps are seconds of the day (no date known)

    def __len__(self) -> int:
        return len(self.timestamps)

    def to_gps(self, crs: str | None = None, offset=None):
        """As the Dataset's GpsFixes, projected into the map frame (default: the paper's)."""
        from ..dataset import PAPER_CRS, PAPER_OFFSET, GpsFixes
        from .crs import lonlat_to_map

        crs = crs or PAPER_CRS
        offset = offset if offset is not None else PAPER_OFFSET
        xy = np.full((len(self), 2), np.nan)
        ok = np.isfinite(self.latlon).all(axis=1)
        if ok.any():
            xy[ok] = lonlat_to_map(self.latlon[ok, 1], self.latlon[ok, 0], crs, offset)
        return GpsFixes(self.timestamps.copy(), xy, self.latlon.copy(), self.altitude.copy(),
                        self.quality.astype(np.int8), self.hdop.copy())


def checksum(body: str) -> str:
    """The two hex digits of an NMEA sentence body (between '$' and '*')."""
    c = 0
    for ch in body.encode("ascii", "replace"):
        c ^= ch
    return f"{c:02X}"


def _split_sentence(path, lineno, line):
    """-> (prefix time or None, fields) or None for lines that are not NMEA sentences."""
    s = line.strip()
    k = s.find("$")
    if k < 0:
        return None
    prefix = s[:k].strip().rstrip(",;")
    stamp = None
    if prefix:
        try:
            stamp = float(prefix.split()[0])
        except ValueError:
            return None  # some other log line that happens to contain a '$'
        if not math.isfinite(stamp):
            raise FormatError(path, f"non-finite line time {prefix!r}", line=lineno)
    s = s[k + 1:]
    if "*" in s:
        body, _, given = s.partition("*")
        given = given.strip()[:2].upper()
        if len(given) != 2 or checksum(body) != given:
            raise FormatError(path, f"checksum mismatch: sentence says {given or 'nothing'}, "
                                    f"content gives {checksum(body)}", line=lineno)
    else:
        body = s  # some loggers drop the optional checksum
    return stamp, body.split(",")


def _latlon(path, lineno, val, hemi, is_lat):
    if val == "" or hemi == "":
        return math.nan
    try:
        v = float(val)
    except ValueError:
        raise FormatError(path, f"{'latitude' if is_lat else 'longitude'} not a number: {val!r}", line=lineno) from None
    deg = int(v // 100)
    minutes = v - deg * 100
    d = deg + minutes / 60.0
    if not math.isfinite(d) or minutes >= 60 or d > (90 if is_lat else 180):
        raise FormatError(path, f"{'latitude' if is_lat else 'longitude'} out of range: {val!r}", line=lineno)
    if hemi not in (("N", "S") if is_lat else ("E", "W")):
        raise FormatError(path, f"bad hemisphere {hemi!r}", line=lineno)
    return -d if hemi in ("S", "W") else d


def _utc(path, lineno, val):
    if len(val) < 6:
        raise FormatError(path, f"UTC time {val!r} is not hhmmss[.ss]", line=lineno)
    try:
        h, m, s = int(val[0:2]), int(val[2:4]), float(val[4:])
    except ValueError:
        raise FormatError(path, f"UTC time {val!r} is not hhmmss[.ss]", line=lineno) from None
    if h > 23 or m > 59 or not 0 <= s < 61:
        raise FormatError(path, f"UTC time {val!r} out of range", line=lineno)
    return h * 3600 + m * 60 + s


def _num(path, lineno, val, what):
    if val == "":
        return math.nan
    try:
        v = float(val)
    except ValueError:
        raise FormatError(path, f"{what} not a number: {val!r}", line=lineno) from None
    if not math.isfinite(v):
        raise FormatError(path, f"{what} is not finite", line=lineno)
    return v


def _epoch_of(date: dt.date) -> float:
    return dt.datetime(date.year, date.month, date.day, tzinfo=dt.UTC).timestamp()


def _as_date(date) -> dt.date | None:
    if date is None or isinstance(date, dt.date):
        return date
    return dt.date.fromisoformat(str(date))


def read_nmea(path, date=None) -> NmeaFixes:
    """Read GGA/RMC sentences. `date` (date or 'YYYY-MM-DD') applies when no RMC gives one."""
    path = Path(path)
    if not path.exists():
        raise FileNotFoundError(f"{path}: no such file")
    return parse_nmea_lines(read_lines(path), path, date)


def parse_nmea_lines(numbered_lines, path, date=None) -> NmeaFixes:
    """GGA/RMC sentences from (line number, text) pairs; `path` names their source in errors.

    read_nmea's parser, for sentences that never were a file (the simulated receiver's)."""
    given_date = _as_date(date)
    gga, rmc = [], []  # (line, prefix stamp, tod, lat, lon, alt, quality, hdop) / (line, stamp, tod, date, lat, lon, ok)
    last = 0
    for lineno, line in numbered_lines:
        last = lineno
        sp = _split_sentence(path, lineno, line)
        if sp is None:
            continue
        stamp, f = sp
        kind = f[0][2:] if len(f[0]) == 5 else f[0]
        if kind == "GGA":
            if len(f) < 15:
                raise FormatError(path, f"GGA: expected 15 fields, found {len(f)}", line=lineno)
            tod = _utc(path, lineno, f[1]) if f[1] else math.nan
            try:
                q = int(f[6] or 0)
            except ValueError:
                raise FormatError(path, f"GGA: fix quality not an integer: {f[6]!r}", line=lineno) from None
            lat, lon = _latlon(path, lineno, f[2], f[3], True), _latlon(path, lineno, f[4], f[5], False)
            if q == 0:
                lat = lon = math.nan
            gga.append((lineno, stamp, tod, lat, lon, _num(path, lineno, f[9], "GGA altitude"), q,
                        _num(path, lineno, f[8], "GGA HDOP")))
        elif kind == "RMC":
            if len(f) < 10:
                raise FormatError(path, f"RMC: expected at least 10 fields, found {len(f)}", line=lineno)
            tod = _utc(path, lineno, f[1]) if f[1] else math.nan
            day = None
            if f[9]:
                try:
                    d, m, y = int(f[9][0:2]), int(f[9][2:4]), int(f[9][4:6])
                    day = dt.date(2000 + y if y < 80 else 1900 + y, m, d)
                except ValueError:
                    raise FormatError(path, f"RMC: date {f[9]!r} is not ddmmyy", line=lineno) from None
            ok = f[2] == "A"
            lat, lon = _latlon(path, lineno, f[3], f[4], True), _latlon(path, lineno, f[5], f[6], False)
            rmc.append((lineno, stamp, tod, day, lat if ok else math.nan, lon if ok else math.nan, ok))
    if not gga and not rmc:
        raise FormatError(path, "no GGA or RMC sentences (empty or not an NMEA log)", line=last or 1)

    # Dates: the RMC of the same time of day, else the latest RMC date before, else `date`.
    dates_by_tod = {r[2]: r[3] for r in rmc if r[3] is not None}
    first_date = next((r[3] for r in rmc if r[3] is not None), None) or given_date
    if gga:
        rows = []
        current = first_date
        rmc_iter = iter(sorted((r[0], r[3]) for r in rmc if r[3] is not None))
        nxt = next(rmc_iter, None)
        for g in gga:
            while nxt is not None and nxt[0] < g[0]:
                current = nxt[1]
                nxt = next(rmc_iter, None)
            rows.append((g[1], g[2], dates_by_tod.get(g[2], current), g[3], g[4], g[5], g[6], g[7]))
    else:
        rows = [(r[1], r[2], r[3] or first_date, r[4], r[5], math.nan, 1 if r[6] else 0, math.nan) for r in rmc]
    use_prefix = all(r[0] is not None for r in rows)
    absolute = use_prefix or all(r[2] is not None for r in rows)
    t = []
    day_shift, prev = 0.0, None
    for stamp, tod, day, *_ in rows:
        if use_prefix:
            t.append(stamp)
        elif absolute:
            t.append(_epoch_of(day) + tod)
        else:  # seconds of the day; count days when the clock wraps past midnight
            if prev is not None and tod < prev - 43200:
                day_shift += 86400.0
            prev = tod
            t.append(tod + day_shift)
    a = np.array([r[3:] for r in rows], float).reshape(-1, 5)
    ts = np.array(t, float)
    if np.isnan(ts).any():
        bad = (gga or rmc)[int(np.flatnonzero(np.isnan(ts))[0])][0]
        raise FormatError(path, "sentence without a UTC time", line=bad)
    return NmeaFixes(ts, a[:, 0:2].copy(), a[:, 2].copy(), a[:, 3].astype(np.int8), a[:, 4].copy(), absolute)


def _fmt_latlon(v: float, is_lat: bool) -> tuple[str, str]:
    if not math.isfinite(v):
        return "", ""
    hemi = ("N" if v >= 0 else "S") if is_lat else ("E" if v >= 0 else "W")
    v = abs(v)
    deg = int(v)
    minutes = (v - deg) * 60.0
    if round(minutes, 7) >= 60.0:
        deg, minutes = deg + 1, 0.0
    return (f"{deg:02d}{minutes:010.7f}" if is_lat else f"{deg:03d}{minutes:010.7f}"), hemi


def _sentence(body: str) -> str:
    return f"${body}*{checksum(body)}\r\n"


def write_nmea(path, timestamps, latlon, altitude=None, quality=None, hdop=None, date=None, talker="GP") -> Path:
    """GGA + RMC per fix. timestamps: UTC seconds since the epoch, or, with `date`, seconds
    since that day's midnight. latlon (K, 2) degrees; NaN rows are written as no-fix."""
    path = Path(path)
    write_text_atomic(path, nmea_text(timestamps, latlon, altitude, quality, hdop, date, talker))
    return path


def nmea_text(timestamps, latlon, altitude=None, quality=None, hdop=None, date=None, talker="GP") -> str:
    """The sentences write_nmea writes, as one string."""
    t = np.asarray(timestamps, float).reshape(-1)
    ll = np.asarray(latlon, float).reshape(-1, 2)
    k = len(t)
    if len(ll) != k:
        raise ValueError(f"write_nmea: {k} timestamps but {len(ll)} positions")
    alt = np.full(k, np.nan) if altitude is None else np.asarray(altitude, float).reshape(-1)
    q = np.where(np.isfinite(ll).all(1), 1, 0) if quality is None else np.asarray(quality).reshape(-1)
    hd = np.full(k, np.nan) if hdop is None else np.asarray(hdop, float).reshape(-1)
    base = _epoch_of(_as_date(date)) if date is not None else 0.0
    out = []
    for i in range(k):
        when = dt.datetime.fromtimestamp(round((base + t[i]) * 100) / 100, tz=dt.UTC)
        hms = f"{when:%H%M%S}.{when.microsecond // 10000:02d}"
        lat, ns = _fmt_latlon(ll[i, 0], True)
        lon, ew = _fmt_latlon(ll[i, 1], False)
        fix = int(q[i]) if lat else 0
        alt_s = f"{alt[i]:.3f}" if math.isfinite(alt[i]) else ""
        hd_s = f"{hd[i]:.2f}" if math.isfinite(hd[i]) else ""
        out.append(_sentence(f"{talker}GGA,{hms},{lat},{ns},{lon},{ew},{fix},{8 if fix else 0:02d},{hd_s},"
                             f"{alt_s},M,,M,,"))
        out.append(_sentence(f"{talker}RMC,{hms},{'A' if fix else 'V'},{lat},{ns},{lon},{ew},,,{when:%d%m%y},,,"
                             f"{'A' if fix else 'N'}"))
    return "".join(out)


# ---------------------------------------------------------------- CSV

_CSV_NAMES = {
    "timestamp": ("timestamp", "time", "t", "stamp", "utc"),
    "lat": ("lat", "latitude"),
    "lon": ("lon", "lng", "long", "longitude"),
    "altitude": ("alt", "altitude", "height", "elevation"),
    "quality": ("quality", "fix", "fix_quality", "status"),
    "hdop": ("hdop",),
}
_CSV_ORDER = ("timestamp", "lat", "lon", "altitude", "quality", "hdop")


def read_gps_csv(path) -> NmeaFixes:
    """CSV of fixes: `timestamp,lat,lon[,altitude][,quality][,hdop]` (header optional;
    with a header, columns are found by name and others ignored)."""
    path = Path(path)
    if not path.exists():
        raise FileNotFoundError(f"{path}: no such file")
    text = path.read_text(encoding="utf-8", errors="replace")
    cols, rows = None, []
    width = None
    for lineno, tok in iter_csv_records(path, text):
        if not tok or all(x == "" for x in tok) or tok[0].startswith("#"):
            continue
        if cols is None and not rows and not is_float(tok[0]):
            names = [x.lower() for x in tok]
            cols = {}
            for key, aliases in _CSV_NAMES.items():
                hit = next((i for i, n in enumerate(names) if n in aliases), None)
                if hit is not None:
                    cols[key] = hit
            missing = [k for k in ("timestamp", "lat", "lon") if k not in cols]
            if missing:
                raise FormatError(path, f"CSV header lacks column(s) {', '.join(missing)}", line=lineno)
            width = len(tok)
            continue
        if cols is None:
            if len(tok) < 3 or len(tok) > 6:
                raise FormatError(path, f"expected 3 to 6 columns (timestamp,lat,lon[,alt,quality,hdop]), "
                                        f"found {len(tok)}", line=lineno)
            cols = {k: i for i, k in enumerate(_CSV_ORDER[:len(tok)])}
            width = len(tok)
        if len(tok) != width:
            raise FormatError(path, f"expected {width} columns, found {len(tok)}", line=lineno)
        row = []
        for key in _CSV_ORDER:
            if key not in cols or tok[cols[key]] == "":
                row.append(math.nan if key != "quality" else 1.0)
                continue
            v = tok[cols[key]]
            try:
                x = float(v)
            except ValueError:
                raise FormatError(path, f"{key}: not a number: {v!r}", line=lineno) from None
            if not math.isfinite(x) and key in ("timestamp",):
                raise FormatError(path, f"{key}: non-finite value", line=lineno)
            if math.isinf(x):
                raise FormatError(path, f"{key}: infinite value", line=lineno)
            row.append(x)
        if math.isfinite(row[1]) and not -90 <= row[1] <= 90 or math.isfinite(row[2]) and not -180 <= row[2] <= 180:
            raise FormatError(path, f"latitude/longitude out of range: {row[1]}, {row[2]}", line=lineno)
        rows.append(row)
    if not rows:
        raise FormatError(path, "no GPS fixes (empty file)", line=1)
    a = np.array(rows, float)
    return NmeaFixes(a[:, 0].copy(), a[:, 1:3].copy(), a[:, 3].copy(), a[:, 4].astype(np.int8), a[:, 5].copy(), True)


def write_gps_csv(path, fixes: NmeaFixes) -> Path:
    path = Path(path)
    lines = ["timestamp,lat,lon,altitude,quality,hdop\n"]
    for i in range(len(fixes)):
        v = [fixes.timestamps[i], *fixes.latlon[i], fixes.altitude[i]]
        lines.append(f"{v[0]:.6f},{_s(v[1], 9)},{_s(v[2], 9)},{_s(v[3], 3)},{int(fixes.quality[i])},"
                     f"{_s(fixes.hdop[i], 2)}\n")
    write_text_atomic(path, "".join(lines))
    return path


def _s(v, d):
    return f"{v:.{d}f}" if math.isfinite(v) else ""
