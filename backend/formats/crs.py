"""Map frames: a projected CRS minus an offset (easting, northing), and the pyproj
transforms into and out of them. Shared by the map readers, the NMEA and ROS bag GPS
readers and the simulated GPS.

Geographic input is projected into EPSG:31467 with the paper's offset inside Germany,
elsewhere into the UTM zone of its centre with the rounded centre as offset.
"""

from __future__ import annotations

import math
import os
import warnings
from functools import lru_cache

import numpy as np

from ..dataset import PAPER_CRS, PAPER_OFFSET
from ..errors import FormatError

WGS84 = "EPSG:4326"
# Rough bounding box of Germany (lon, lat): maps centred here default to the paper's frame.
_GERMANY = (5.8, 47.2, 15.1, 55.1)


@lru_cache(maxsize=1)
def ensure_proj_grids() -> bool:
    """Make PROJ see the system grids (Debian proj-data: BETA2007.gsb for DHDN).

    pyproj's wheel ships its own data dir without grids; appending /usr/share/proj
    lets PROJ pick the BETA2007 datum shift (~1 m instead of the ~3 m Helmert fallback).
    Returns whether the grid is now available.
    """
    import pyproj

    present = [d for d in pyproj.datadir.get_data_dir().split(os.pathsep) if d]
    for d in ("/usr/share/proj", "/usr/local/share/proj"):
        if os.path.isfile(os.path.join(d, "BETA2007.gsb")) and d not in present:
            pyproj.datadir.append_data_dir(d)
    return any(os.path.isfile(os.path.join(d, n))
               for d in pyproj.datadir.get_data_dir().split(os.pathsep)
               for n in ("BETA2007.gsb", "de_adv_BETA2007.tif"))


@lru_cache(maxsize=32)
def _transformer(src: str, dst: str):
    from pyproj import Transformer

    ensure_proj_grids()
    with warnings.catch_warnings():  # "best transformation not available": we did what we could
        warnings.simplefilter("ignore", UserWarning)
        return Transformer.from_crs(src, dst, always_xy=True)


def transform_xy(x, y, src: str, dst: str):
    """Coordinates (x = easting/lon, y = northing/lat) from CRS src to dst."""
    x, y = np.asarray(x, float), np.asarray(y, float)
    if same_crs(src, dst):
        return x.copy(), y.copy()
    return _transformer(src, dst).transform(x, y)


def lonlat_to_map(lon, lat, crs: str = PAPER_CRS, offset=PAPER_OFFSET) -> np.ndarray:
    """(K,) lon/lat degrees (WGS84) -> (K, 2) map-frame x, y in metres."""
    e, n = transform_xy(lon, lat, WGS84, crs)
    return np.stack([np.asarray(e) - offset[0], np.asarray(n) - offset[1]], axis=-1)


def map_to_lonlat(x, y, crs: str = PAPER_CRS, offset=PAPER_OFFSET) -> np.ndarray:
    """(K,) map-frame x, y -> (K, 2) lon, lat degrees (WGS84)."""
    lon, lat = transform_xy(np.asarray(x, float) + offset[0], np.asarray(y, float) + offset[1], crs, WGS84)
    return np.stack([lon, lat], axis=-1)


def utm_crs(lon: float, lat: float) -> str:
    """The WGS84 UTM zone (EPSG:326nn north, 327nn south) of a position."""
    zone = math.floor((lon + 180.0) / 6.0) % 60 + 1
    return f"EPSG:{32600 + zone if lat >= 0 else 32700 + zone}"


def default_frame(lon: float, lat: float, crs: str | None = None, offset=None) -> tuple[str, tuple[float, float]]:
    """The (CRS, offset) a map centred at lon/lat gets unless the user says otherwise."""
    in_germany = _GERMANY[0] <= lon <= _GERMANY[2] and _GERMANY[1] <= lat <= _GERMANY[3]
    if crs is None:
        crs = PAPER_CRS if in_germany else utm_crs(lon, lat)
    if offset is None:
        if same_crs(crs, PAPER_CRS):
            offset = PAPER_OFFSET
        else:
            e, n = transform_xy([lon], [lat], WGS84, crs)
            offset = (round(float(e[0]), -2), round(float(n[0]), -2))
    return crs, (float(offset[0]), float(offset[1]))


def same_crs(a: str, b: str) -> bool:
    """The same CRS text, case and blanks aside (no pyproj lookup: cheap, and enough for our own names)."""
    return str(a).strip().upper() == str(b).strip().upper()


def normalise_crs(value, path, field_name="crs") -> str:
    """A user's CRS (EPSG code, WKT, PROJ string) as 'EPSG:n' where it has a code; an unknown one
    is a FormatError naming the file and the field."""
    import pyproj

    try:
        c = pyproj.CRS.from_user_input(value)
    except Exception as e:  # noqa: BLE001 - pyproj raises CRSError and friends
        raise FormatError(path, f"unknown CRS {value!r}: {e}", field=field_name) from None
    epsg = c.to_epsg()
    return f"EPSG:{epsg}" if epsg else c.to_string()


def is_geographic(crs: str) -> bool:
    """Whether the CRS counts in degrees (lon/lat) rather than metres."""
    import pyproj

    return pyproj.CRS.from_user_input(crs).is_geographic
