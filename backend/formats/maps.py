"""Reference maps: building walls as 2D line segments in the dataset's map frame.

Readers: OpenStreetMap XML buildings, GeoJSON, DXF (LINE, LWPOLYLINE), the paper's
segment text format (`x1 z1 x2 z2` per line, metres, offset Gauss-Krüger frame) and
CSV segments (`x1,y1,x2,y2[,building]`). Writers: geojson, segments, csv.

The map frame is a projected CRS minus an offset (easting, northing); geographic input
is projected into it by crs.py.
"""

from __future__ import annotations

import json
import math
import re
import xml.parsers.expat
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..dataset import PAPER_CRS, PAPER_OFFSET, ReferenceMap
from ..errors import FormatError
from ._textio import is_float, iter_csv_records, write_text_atomic
from .crs import WGS84, default_frame, is_geographic, map_to_lonlat, normalise_crs, same_crs, transform_xy

MAP_FORMATS = ("osm", "geojson", "dxf", "segments", "csv")
# Coordinates this large are absolute projected coordinates, not an offset local frame
# (a local map spans far less than 100 km, projected eastings/northings exceed it).
_ABSOLUTE = 1e5
METRES_PER_LEVEL = 3.0  # OSM building:levels -> height when no height tag is given
MAX_COORDINATE_M = 1e9  # |coordinate| beyond this is a broken file (Earth's radius is 6.4e6 m)
_JOIN_TOL = 0.01  # m: endpoints closer than this belong to the same building outline


@dataclass
class MapFile:
    map: ReferenceMap
    crs: str
    offset: tuple[float, float]
    source_format: str
    meta: dict = field(default_factory=dict)  # building names, source CRS, skipped items


# ---------------------------------------------------------------- public API

def detect_map_format(path) -> str | None:
    p = Path(path)
    name = p.name.lower()
    if name.endswith((".osm", ".osm.xml")):
        return "osm"
    if name.endswith((".geojson", ".json")):
        return "geojson"
    if name.endswith(".dxf"):
        return "dxf"
    if name.endswith(".csv"):
        return "csv" if _csv_looks_like_segments(p) else None
    if name.endswith((".seg", ".segments", ".lines", ".map", ".txt", ".dat")):
        return "segments" if _text_looks_like_segments(p) else None
    if name.endswith(".xml") and _head(p, 512).lstrip().startswith(("<?xml", "<osm")) and "<osm" in _head(p, 2048):
        return "osm"
    return None


def read_map(path, fmt: str | None = None, crs: str | None = None, offset=None) -> MapFile:
    """Read a reference map into the map frame `crs` minus `offset`.

    crs/offset: the target frame (defaults: see default_frame). For the segment text and
    CSV formats and DXF, coordinates below 1e5 m are taken to be in that frame already;
    larger ones are absolute projected coordinates in `crs` (default EPSG:31467) and get
    the offset subtracted.
    """
    path = Path(path)
    if not path.exists():
        raise FileNotFoundError(f"{path}: no such file")
    fmt = fmt or detect_map_format(path)
    if fmt not in MAP_FORMATS:
        raise FormatError(path, f"not a map file this reader knows (formats: {', '.join(MAP_FORMATS)})")
    if crs is not None:
        crs = normalise_crs(crs, path)
        if is_geographic(crs):
            raise ValueError(f"{crs} is geographic (degrees): the map frame needs a projected CRS in metres, "
                             f"e.g. {PAPER_CRS} or a UTM zone")
    if offset is not None:
        offset = (float(offset[0]), float(offset[1]))
    reader = {"osm": _read_osm, "geojson": _read_geojson, "dxf": _read_dxf,
              "segments": _read_segments_text, "csv": _read_csv}[fmt]
    return reader(path, crs, offset)


def write_map(map_, path, fmt: str | None = None, crs: str | None = None, offset=None) -> Path:
    """Write a ReferenceMap (or MapFile) as geojson (WGS84 lon/lat), segments text or CSV.

    crs/offset say which frame the map's coordinates are in (taken from a MapFile, else
    the paper's frame); only GeoJSON needs them. Written to a temporary file, then renamed.
    """
    path = Path(path)
    if isinstance(map_, MapFile):
        crs = crs or map_.crs
        offset = offset if offset is not None else map_.offset
        map_ = map_.map
    crs = crs or PAPER_CRS
    offset = tuple(offset) if offset is not None else (PAPER_OFFSET if same_crs(crs, PAPER_CRS) else (0.0, 0.0))
    if fmt is None:
        name = path.name.lower()
        fmt = ("geojson" if name.endswith((".geojson", ".json")) else "csv" if name.endswith(".csv")
               else "segments" if name.endswith((".txt", ".seg", ".segments", ".lines", ".map", ".dat")) else None)
        if fmt is None:
            raise ValueError(f"{path}: cannot tell the map format from the extension (use .geojson, .csv or .txt)")
    seg = np.asarray(map_.segments, float).reshape(-1, 4)
    ids = np.asarray(map_.building_ids).reshape(-1)
    if fmt == "geojson":
        text = _geojson_text(seg, ids, map_.building_heights, crs, offset)
    elif fmt == "segments":
        text = "".join(f"{a:.4f} {b:.4f} {c:.4f} {d:.4f}\n" for a, b, c, d in seg)
    elif fmt == "csv":
        text = "x1,y1,x2,y2,building\n" + "".join(
            f"{a:.4f},{b:.4f},{c:.4f},{d:.4f},{int(i)}\n" for (a, b, c, d), i in zip(seg, ids))
    else:
        raise ValueError(f"map writer format must be geojson, segments or csv, not {fmt!r}")
    write_text_atomic(path, text)
    return path


def map_extent(m: ReferenceMap) -> dict | None:
    if len(m.segments) == 0:
        return None
    pts = np.asarray(m.segments, float).reshape(-1, 2)
    return {"min": pts.min(axis=0).tolist(), "max": pts.max(axis=0).tolist()}


# ---------------------------------------------------------------- helpers

def _head(path: Path, n: int) -> str:
    try:
        with open(path, "rb") as f:
            return f.read(n).decode("utf-8", "replace")
    except OSError:
        return ""


def _first_data_lines(path: Path, k: int = 5) -> list[str]:
    lines = []
    for line in _head(path, 8192).splitlines()[:-1] or _head(path, 8192).splitlines():
        s = line.strip()
        if s and not s.startswith("#"):
            lines.append(s)
        if len(lines) >= k:
            break
    return lines


def _text_looks_like_segments(path: Path) -> bool:
    lines = _first_data_lines(path)
    if not lines:
        return False
    for s in lines:
        tok = s.split()
        if len(tok) not in (4, 5):
            return False
        try:
            [float(t) for t in tok]
        except ValueError:
            return False
    return True


def _csv_looks_like_segments(path: Path) -> bool:
    lines = _first_data_lines(path, 2)
    if not lines:
        return False
    head = [c.strip().lower() for c in lines[0].split(",")]
    return head[:4] == ["x1", "y1", "x2", "y2"]


def _polyline_segments(xy: np.ndarray, close: bool = False) -> np.ndarray:
    """(n, 2) vertices -> (m, 4) segments, consecutive duplicates and zero lengths dropped."""
    xy = np.asarray(xy, float).reshape(-1, 2)
    if close and len(xy) > 2 and not np.allclose(xy[0], xy[-1]):
        xy = np.vstack([xy, xy[:1]])
    if len(xy) < 2:
        return np.zeros((0, 4))
    seg = np.hstack([xy[:-1], xy[1:]])
    keep = np.hypot(seg[:, 2] - seg[:, 0], seg[:, 3] - seg[:, 1]) > 1e-9
    return seg[keep]


def _group_by_connectivity(seg: np.ndarray) -> np.ndarray:
    """Building ids for segments without any: connected outlines (shared endpoints) are one building."""
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components

    if len(seg) == 0:
        return np.zeros(0, np.int32)
    keys = np.round(seg.reshape(-1, 2) / _JOIN_TOL).astype(np.int64)
    _, node = np.unique(keys, axis=0, return_inverse=True)
    node = node.reshape(-1, 2)
    n = int(node.max()) + 1
    g = coo_matrix((np.ones(len(node)), (node[:, 0], node[:, 1])), shape=(n, n))
    _, comp = connected_components(g, directed=False)
    # Renumber in order of first appearance so ids follow the file.
    seg_comp = comp[node[:, 0]]
    _, first = np.unique(seg_comp, return_index=True)
    order = np.argsort(np.argsort(first))
    return order[np.searchsorted(np.unique(seg_comp), seg_comp)].astype(np.int32)


def _assemble(path, parts, xy_crs: str | None, crs, offset, fmt, meta, heights=None, lonlat_centre=None) -> MapFile:
    """parts: list of (building_key, (m, 4) segments in xy_crs absolute coordinates).

    xy_crs None: coordinates are already in the target map frame (or absolute in `crs`
    when they are large).
    """
    keys = []
    for k, _ in parts:
        if k not in keys:
            keys.append(k)
    kid = {k: i for i, k in enumerate(keys)}
    seg = np.vstack([s for _, s in parts]) if parts else np.zeros((0, 4))
    ids = np.concatenate([np.full(len(s), kid[k], np.int32) for k, s in parts]) if parts else np.zeros(0, np.int32)
    if xy_crs is None:
        crs = crs or PAPER_CRS
        absolute = len(seg) and np.nanmedian(np.abs(seg)) > _ABSOLUTE
        if offset is None:
            offset = PAPER_OFFSET if same_crs(crs, PAPER_CRS) else (0.0, 0.0)
        if absolute:
            seg = seg - np.array([offset[0], offset[1], offset[0], offset[1]])
        meta["coordinates"] = "absolute" if absolute else "map frame"
    else:
        if lonlat_centre is None:
            if len(seg):
                c = seg.reshape(-1, 2)
                cx, cy = (c.min(0) + c.max(0)) / 2
                lon, lat = transform_xy([cx], [cy], xy_crs, WGS84)
                lonlat_centre = (float(lon[0]), float(lat[0]))
            else:
                lonlat_centre = (0.0, 0.0)
        crs, offset = default_frame(*lonlat_centre, crs=crs, offset=offset)
        if len(seg):
            a = seg.reshape(-1, 2)
            e, n = transform_xy(a[:, 0], a[:, 1], xy_crs, crs)
            seg = np.stack([np.asarray(e) - offset[0], np.asarray(n) - offset[1]], axis=-1).reshape(-1, 4)
        meta["source_crs"] = xy_crs
    if not np.all(np.isfinite(seg)):
        raise FormatError(path, "coordinates did not convert to finite map coordinates (wrong CRS?)")
    if len(seg) and np.abs(seg).max() > MAX_COORDINATE_M:
        # 1e300 is finite, but would wrap the building grouping's integer keys
        raise FormatError(path, f"map coordinate {np.abs(seg).max():g} m beyond ±{MAX_COORDINATE_M:g} m")
    bh = None
    if heights and any(h is not None for h in heights.values()):
        bh = np.full(len(keys), np.nan)
        for k, h in heights.items():
            if k in kid and h is not None:
                bh[kid[k]] = h
    meta.setdefault("building_keys", [str(k) for k in keys])
    return MapFile(ReferenceMap(seg.astype(np.float64), ids, bh), crs, (float(offset[0]), float(offset[1])), fmt, meta)


def _parse_height(value: str | None) -> float | None:
    if value is None:
        return None
    m = re.match(r"^\s*([0-9]+(?:[.,][0-9]+)?)\s*(m|ft|')?\s*$", value)
    if not m:
        return None
    h = float(m.group(1).replace(",", "."))
    return h * 0.3048 if m.group(2) in ("ft", "'") else h


def _building_height(tags: dict) -> float | None:
    h = _parse_height(tags.get("height"))
    if h is None:
        lv = _parse_height(tags.get("building:levels"))
        h = None if lv is None else lv * METRES_PER_LEVEL
    return h


# ---------------------------------------------------------------- OSM

def _read_osm(path: Path, crs, offset) -> MapFile:
    nodes: dict[str, tuple[float, float]] = {}
    ways: dict[str, dict] = {}
    relations: list[dict] = []
    stack: list[dict] = []
    parser = xml.parsers.expat.ParserCreate()
    saw_osm = False

    def start(name, attrs):
        nonlocal saw_osm
        line = parser.CurrentLineNumber
        if name == "osm":
            saw_osm = True
        elif name == "node":
            try:
                lat, lon = float(attrs["lat"]), float(attrs["lon"])
            except KeyError as e:
                if attrs.get("action") == "delete":
                    return
                raise FormatError(path, f"node {attrs.get('id')!r} has no {e.args[0]} attribute", line=line) from None
            except ValueError:
                raise FormatError(path, f"node {attrs.get('id')!r}: lat/lon not numbers: "
                                        f"{attrs.get('lat')!r}, {attrs.get('lon')!r}", line=line) from None
            if not (math.isfinite(lat) and math.isfinite(lon) and -90 <= lat <= 90 and -180 <= lon <= 180):
                raise FormatError(path, f"node {attrs.get('id')!r}: lat/lon out of range: {lat}, {lon}", line=line)
            if attrs.get("action") != "delete":
                nodes[attrs["id"]] = (lon, lat)
        elif name == "way":
            stack.append({"kind": "way", "id": attrs.get("id"), "nds": [], "tags": {}, "line": line,
                          "deleted": attrs.get("action") == "delete"})
        elif name == "relation":
            stack.append({"kind": "relation", "id": attrs.get("id"), "members": [], "tags": {}, "line": line,
                          "deleted": attrs.get("action") == "delete"})
        elif name == "nd" and stack and stack[-1]["kind"] == "way":
            if "ref" not in attrs:
                raise FormatError(path, "<nd> without ref", line=line)
            stack[-1]["nds"].append((attrs["ref"], line))
        elif name == "member" and stack and stack[-1]["kind"] == "relation":
            stack[-1]["members"].append((attrs.get("type"), attrs.get("ref"), attrs.get("role", "")))
        elif name == "tag" and stack:
            stack[-1]["tags"][attrs.get("k", "")] = attrs.get("v", "")

    def end(name):
        if name in ("way", "relation") and stack:
            el = stack.pop()
            if el["deleted"]:
                return
            if name == "way":
                ways[el["id"]] = el
            else:
                relations.append(el)

    parser.StartElementHandler = start
    parser.EndElementHandler = end
    try:
        with open(path, "rb") as f:
            parser.ParseFile(f)
    except xml.parsers.expat.ExpatError as e:
        raise FormatError(path, f"XML error: {xml.parsers.expat.ErrorString(e.code)} (column {e.offset})",
                          line=e.lineno) from None
    if not saw_osm:
        raise FormatError(path, "not an OpenStreetMap file (no <osm> element)", line=1)

    def is_building(tags):
        v = tags.get("building")
        return v is not None and v != "no"

    meta: dict = {"names": [], "skipped": []}
    parts, heights = [], {}
    members_of_buildings = set()
    building_rel = [r for r in relations if is_building(r["tags"]) and r["tags"].get("type") == "multipolygon"]
    for r in building_rel:
        members_of_buildings.update(ref for typ, ref, _ in r["members"] if typ == "way")

    def way_lonlat(w):
        missing = [ref for ref, _ in w["nds"] if ref not in nodes]
        if missing:
            return None, f"way {w['id']} (line {w['line']}) references {len(missing)} missing node(s), e.g. {missing[0]}"
        return np.array([nodes[ref] for ref, _ in w["nds"]], float), None

    def add_building(key, rings, tags):
        segs = [_polyline_segments(r) for r in rings]
        segs = [s for s in segs if len(s)]
        if not segs:
            meta["skipped"].append(f"{key}: no wall segments")
            return
        s = np.vstack(segs)
        # A wall shared by two member ways appears once.
        _, uniq = np.unique(np.round(s, 9), axis=0, return_index=True)
        parts.append((key, s[np.sort(uniq)]))
        heights[key] = _building_height(tags)
        meta["names"].append(tags.get("name", ""))

    for wid, w in ways.items():
        if not is_building(w["tags"]) or wid in members_of_buildings:
            continue
        ll, why = way_lonlat(w)
        if ll is None:
            meta["skipped"].append(why)
            continue
        add_building(f"way/{wid}", [ll], w["tags"])
    for r in building_rel:
        rings = []
        for typ, ref, role in r["members"]:
            if typ != "way" or role not in ("outer", "inner", ""):
                continue
            w = ways.get(ref)
            if w is None:
                meta["skipped"].append(f"relation {r['id']} (line {r['line']}): member way {ref} not in the file")
                continue
            ll, why = way_lonlat(w)
            if ll is None:
                meta["skipped"].append(why)
                continue
            rings.append(ll)
        add_building(f"relation/{r['id']}", rings, r["tags"])
    if not parts:
        raise FormatError(path, "no buildings (ways or multipolygon relations tagged building=*) in the file")
    # Projected via WGS84 lon/lat into the target frame.
    allpts = np.vstack([p.reshape(-1, 2) for _, p in parts])
    centre = tuple(float(v) for v in (allpts.min(0) + allpts.max(0)) / 2)
    return _assemble(path, parts, WGS84, crs, offset, "osm", meta, heights, lonlat_centre=centre)


# ---------------------------------------------------------------- GeoJSON

def _read_geojson(path: Path, crs, offset) -> MapFile:
    try:
        text = path.read_text(encoding="utf-8")
    except UnicodeDecodeError as e:
        raise FormatError(path, f"not UTF-8 text: {e}") from None
    if not text.strip():
        raise FormatError(path, "empty file", line=1)
    try:
        doc = json.loads(text)
    except json.JSONDecodeError as e:
        raise FormatError(path, f"invalid JSON: {e.msg} (column {e.colno})", line=e.lineno) from None
    except (ValueError, RecursionError) as e:  # a 10^6-digit number, arrays nested 10^5 deep
        raise FormatError(path, f"invalid JSON: {str(e)[:200]}") from None
    if not isinstance(doc, dict) or "type" not in doc:
        raise FormatError(path, "not a GeoJSON object (no 'type')", line=1)
    src = WGS84
    if isinstance(doc.get("crs"), dict):
        name = (doc["crs"].get("properties") or {}).get("name")
        if name:
            src = normalise_crs(name, path, "crs")
    ours = doc.get("refpath") if isinstance(doc.get("refpath"), dict) else {}
    if crs is None and ours.get("crs"):
        crs = normalise_crs(ours["crs"], path, "refpath.crs")
        if offset is None and ours.get("offset") is not None:
            offset = tuple(float(v) for v in ours["offset"])

    if doc["type"] == "FeatureCollection":
        feats = doc.get("features")
        if not isinstance(feats, list):
            raise FormatError(path, "FeatureCollection without a 'features' list", field="features")
    elif doc["type"] == "Feature":
        feats = [doc]
    else:
        feats = [{"type": "Feature", "geometry": doc, "properties": {}}]

    parts, heights, meta = [], {}, {"names": [], "skipped": []}
    for i, f in enumerate(feats):
        where = f"features[{i}]"
        if not isinstance(f, dict) or not isinstance(f.get("geometry"), (dict, type(None))):
            raise FormatError(path, "feature without a geometry object", field=where)
        props = f.get("properties") or {}
        geom = f.get("geometry")
        if geom is None:
            continue
        lines = _geometry_lines(path, geom, f"{where}.geometry")
        if not lines:
            continue
        key = props.get("building_id", props.get("building")) if isinstance(
            props.get("building_id", props.get("building")), int) else f"feature/{i}"
        segs = np.vstack([_polyline_segments(ln) for ln in lines])
        if len(segs) == 0:
            continue
        parts.append((key, segs))
        if key not in heights or heights[key] is None:
            h = props.get("height")
            heights[key] = float(h) if isinstance(h, (int, float)) and math.isfinite(h) else _building_height(
                {k: str(v) for k, v in props.items() if k in ("height", "building:levels")})
        meta["names"].append(str(props.get("name", "")))
    if not parts:
        raise FormatError(path, "no LineString, Polygon or MultiPolygon geometry in the file")
    if not is_geographic(src) and np.nanmedian(np.abs(np.vstack([p for _, p in parts]))) < _ABSOLUTE:
        # Projected coordinates that are already offset: the map frame of that CRS.
        return _assemble(path, parts, None, crs or src, offset, "geojson", meta, heights)
    return _assemble(path, parts, src, crs, offset, "geojson", meta, heights)


def _geometry_lines(path, geom: dict, where: str) -> list[np.ndarray]:
    """Polylines (closed rings repeated their first vertex) of one geometry."""
    t = geom.get("type")
    c = geom.get("coordinates")

    def arr(x, w, min_len):
        try:
            a = np.array(x, dtype=float)
        except (TypeError, ValueError):
            raise FormatError(path, "coordinates are not numbers", field=w) from None
        if a.ndim != 2 or a.shape[1] < 2 or len(a) < min_len:
            raise FormatError(path, f"expected a list of at least {min_len} [x, y] positions", field=w)
        if not np.all(np.isfinite(a[:, :2])):
            raise FormatError(path, "non-finite coordinate", field=w)
        return a[:, :2]

    def rings(poly, w):
        if not isinstance(poly, list):
            raise FormatError(path, "polygon must be a list of rings", field=w)
        return [arr(r, f"{w}[{k}]", 4) for k, r in enumerate(poly)]

    if t == "GeometryCollection":
        out = []
        for k, g in enumerate(geom.get("geometries") or []):
            out += _geometry_lines(path, g, f"{where}.geometries[{k}]")
        return out
    if t in ("Point", "MultiPoint"):
        return []
    if c is None or not isinstance(c, list):
        raise FormatError(path, f"{t} without coordinates", field=where)
    w = f"{where}.coordinates"
    if t == "LineString":
        return [arr(c, w, 2)]
    if t == "MultiLineString":
        return [arr(ln, f"{w}[{k}]", 2) for k, ln in enumerate(c)]
    if t == "Polygon":
        return rings(c, w)
    if t == "MultiPolygon":
        return [r for k, p in enumerate(c) for r in rings(p, f"{w}[{k}]")]
    raise FormatError(path, f"unsupported geometry type {t!r}", field=where)


def _geojson_text(seg, ids, heights, crs, offset) -> str:
    feats = []
    for b in np.unique(ids) if len(ids) else []:
        s = seg[ids == b]
        a = map_to_lonlat(s[:, [0, 2]].ravel(), s[:, [1, 3]].ravel(), crs, offset) if len(s) else np.zeros((0, 2))
        # Each wall is its own 2-point line so that re-reading gives the very same segments.
        p1, p2 = a[0::2], a[1::2]
        props = {"building": int(b)}
        if heights is not None and b < len(heights) and np.isfinite(heights[b]):
            props["height"] = float(heights[b])
        feats.append({"type": "Feature", "properties": props, "geometry": {
            "type": "MultiLineString",
            "coordinates": [[[round(float(u[0]), 10), round(float(u[1]), 10)],
                             [round(float(v[0]), 10), round(float(v[1]), 10)]] for u, v in zip(p1, p2)]}})
    doc = {"type": "FeatureCollection", "refpath": {"crs": crs, "offset": [float(offset[0]), float(offset[1])]},
           "features": feats}
    return json.dumps(doc, indent=1) + "\n"


# ---------------------------------------------------------------- DXF

def _float_code(c: int) -> bool:
    return 10 <= c <= 59 or 110 <= c <= 149 or 210 <= c <= 239 or 460 <= c <= 469 or 1010 <= c <= 1059


def _int_code(c: int) -> bool:
    return 60 <= c <= 99 or 170 <= c <= 179 or 270 <= c <= 289 or 370 <= c <= 389 or 1060 <= c <= 1071


def _check_dxf_tags(path: Path) -> None:
    """Line-exact errors for ASCII DXF (ezdxf reports structure errors without a line).

    A DXF is pairs of lines (group code, value); codes fix the value type.
    """
    with open(path, "rb") as f:
        if f.read(22).startswith(b"AutoCAD Binary DXF"):
            return
    with open(path, encoding="utf-8", errors="replace") as f:
        lines = f.read().splitlines()
    if not any(ln.strip() for ln in lines):
        raise FormatError(path, "empty file", line=1)
    if len(lines) % 2 and lines[-1].strip() == "":
        lines = lines[:-1]
    for i in range(0, len(lines) - 1, 2):
        code_s, value = lines[i].strip(), lines[i + 1].strip()
        try:
            code = int(code_s)
        except ValueError:
            raise FormatError(path, f"group code {code_s!r} is not an integer", line=i + 1) from None
        if _float_code(code):
            try:
                v = float(value)
            except ValueError:
                raise FormatError(path, f"group code {code} needs a number, found {value!r}", line=i + 2) from None
            if not math.isfinite(v):
                raise FormatError(path, f"group code {code}: non-finite value", line=i + 2)
        elif _int_code(code):
            try:
                int(value)
            except ValueError:
                raise FormatError(path, f"group code {code} needs an integer, found {value!r}", line=i + 2) from None
    if len(lines) % 2 or (lines[-2].strip(), lines[-1].strip()) != ("0", "EOF"):
        raise FormatError(path, "truncated: the file does not end with the EOF tag", line=len(lines))


def _read_dxf(path: Path, crs, offset) -> MapFile:
    import ezdxf

    _check_dxf_tags(path)
    try:
        doc = ezdxf.readfile(str(path))
    except ezdxf.DXFStructureError as e:
        m = re.search(r"line (\d+)", str(e))
        raise FormatError(path, f"DXF structure error: {e}", line=int(m.group(1)) if m else None) from None
    except (OSError, UnicodeDecodeError, ValueError) as e:
        raise FormatError(path, f"cannot read DXF: {e}") from None
    parts, lines = [], []
    for k, e in enumerate(doc.modelspace()):
        t = e.dxftype()
        if t == "LINE":
            s, en = e.dxf.start, e.dxf.end
            lines.append([s[0], s[1], en[0], en[1]])
        elif t == "LWPOLYLINE":
            xy = np.array([(p[0], p[1]) for p in e.get_points("xy")], float)
            parts.append((f"lwpolyline/{e.dxf.handle}", _polyline_segments(xy, close=bool(e.closed))))
        elif t == "POLYLINE" and not e.is_3d_polyline and not e.is_poly_face_mesh and not e.is_polygon_mesh:
            xy = np.array([(p[0], p[1]) for p in e.points()], float)
            parts.append((f"polyline/{e.dxf.handle}", _polyline_segments(xy, close=bool(e.is_closed))))
    if lines:
        seg = np.array(lines, float)
        gid = _group_by_connectivity(seg)
        parts += [(f"lines/{g}", seg[gid == g]) for g in np.unique(gid)]
    parts = [(k, s) for k, s in parts if len(s)]
    if not parts:
        raise FormatError(path, "no LINE or LWPOLYLINE entities in the model space")
    allseg = np.vstack([s for _, s in parts])
    if not np.all(np.isfinite(allseg)):
        raise FormatError(path, "non-finite coordinate in an entity")
    return _assemble(path, parts, None, crs, offset, "dxf", {})


# ---------------------------------------------------------------- segment text / CSV

def _parse_numeric_rows(path: Path, rows, ncols: tuple[int, ...], what: str):
    """rows: iterable of (line number, list of tokens). Returns (K, max ncols) with NaN padding."""
    out, width = [], max(ncols)
    for lineno, tok in rows:
        if len(tok) not in ncols:
            raise FormatError(path, f"expected {' or '.join(map(str, ncols))} {what} columns, found {len(tok)}",
                              line=lineno)
        try:
            vals = [float(t) for t in tok]
        except ValueError:
            bad = next(t for t in tok if not is_float(t))
            raise FormatError(path, f"not a number: {bad!r}", line=lineno) from None
        if not all(math.isfinite(v) for v in vals):
            raise FormatError(path, "non-finite value (NaN or inf)", line=lineno)
        if any(abs(v) > MAX_COORDINATE_M for v in vals):
            raise FormatError(path, f"value beyond ±{MAX_COORDINATE_M:g} (no map is that large)", line=lineno)
        out.append(vals + [math.nan] * (width - len(vals)))
    return np.array(out, float).reshape(-1, width)


def _segments_with_ids(path, table, fmt, crs, offset) -> MapFile:
    if len(table) == 0:
        raise FormatError(path, "empty file: no segments", line=1)
    seg = table[:, :4]
    if table.shape[1] > 4 and not np.isnan(table[:, 4]).any():
        b = table[:, 4]
        if np.any(b != np.round(b)):
            raise FormatError(path, "building column must hold integers", field="building")
        gid = b.astype(np.int64)
    else:
        gid = _group_by_connectivity(seg)
    parts = [(int(g), seg[gid == g]) for g in dict.fromkeys(gid.tolist())]
    return _assemble(path, parts, None, crs, offset, fmt, {})


def _read_segments_text(path: Path, crs, offset) -> MapFile:
    rows = []
    with open(path, encoding="utf-8", errors="replace") as f:
        for lineno, line in enumerate(f, 1):
            s = line.strip()
            if s and not s.startswith("#"):
                rows.append((lineno, s.split()))
    return _segments_with_ids(path, _parse_numeric_rows(path, rows, (4, 5), "segment"), "segments", crs, offset)


def _read_csv(path: Path, crs, offset) -> MapFile:
    with open(path, encoding="utf-8", errors="replace", newline="") as f:
        text = f.read()
    rows, header = [], None
    for lineno, tok in iter_csv_records(path, text):
        if not tok or all(t == "" for t in tok) or tok[0].startswith("#"):
            continue
        if header is None and not rows and not is_float(tok[0]):
            header = [t.lower() for t in tok]
            if header[:4] != ["x1", "y1", "x2", "y2"]:
                raise FormatError(path, f"CSV header must start with x1,y1,x2,y2, found {','.join(tok)}", line=lineno)
            continue
        rows.append((lineno, tok))
    ncols = (len(header),) if header else (4, 5)
    if header and len(header) not in (4, 5):
        ncols = (len(header),)
    table = _parse_numeric_rows(path, rows, ncols, "CSV")
    return _segments_with_ids(path, table[:, :5], "csv", crs, offset)
