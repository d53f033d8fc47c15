"""The 2D reference map as the particle filter and map ICP need it.

- `point_segment_distance`: exact distance of 2D points to the nearest wall segment
  (diagnostics: landmark counts, match distances).
- `DistanceField`: distances to the nearest wall on a grid (default 5 cm), clipped at
  `max_distance`, for the likelihood-field sensor model. A campus of 700 m x 650 m is
  180 M cells at 5 cm, so the grid is stored in tiles: only tiles within `max_distance`
  of a wall are allocated, every other cell reads `max_distance`. Cell values are the
  exact distance of the cell centre to the segments (no rasterisation error), stored
  as uint16 millimetres.
- `free_space_mask` / `sample_free_space`: poses outside buildings for global
  localisation.
- `extrude_points` / `extrude_mesh`: the map as 3D cuboid walls for map ICP.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

TILE = 32  # cells per tile side


def _as_segments(segments) -> np.ndarray:
    s = np.asarray(segments, dtype=np.float64).reshape(-1, 4)
    if not np.all(np.isfinite(s)):
        raise ValueError("map segments: non-finite coordinates")
    return s


def point_segment_distance(points, segments, chunk: int = 4096):
    """Exact distance of (N, 2) points to the nearest of (S, 4) segments.

    Returns (distance (N,), index of the nearest segment (N,)). With no segments the
    distance is +inf and the index -1.
    """
    p = np.asarray(points, dtype=np.float64).reshape(-1, 2)
    s = _as_segments(segments)
    n = len(p)
    dist = np.full(n, np.inf)
    idx = np.full(n, -1, dtype=np.int64)
    if n == 0 or len(s) == 0:
        return dist, idx
    a = s[:, :2]
    ab = s[:, 2:] - a
    ab2 = np.maximum(np.einsum("ij,ij->i", ab, ab), 1e-300)
    step = max(1, chunk * 64 // max(len(s), 1))
    for i0 in range(0, n, step):
        q = p[i0: i0 + step, None, :]  # (n, 1, 2)
        ap = q - a[None]
        t = np.clip(np.einsum("nsk,sk->ns", ap, ab) / ab2, 0.0, 1.0)
        d = ap - t[..., None] * ab[None]
        d2 = np.einsum("nsk,nsk->ns", d, d)
        j = np.argmin(d2, axis=1)
        idx[i0: i0 + step] = j
        dist[i0: i0 + step] = np.sqrt(d2[np.arange(len(j)), j])
    return dist, idx


def _split_segments(s: np.ndarray, max_len: float) -> np.ndarray:
    """Cut segments into pieces of at most max_len (keeps per-piece bounding boxes small)."""
    length = np.hypot(s[:, 2] - s[:, 0], s[:, 3] - s[:, 1])
    k = np.maximum(1, np.ceil(length / max_len)).astype(int)
    rep = np.repeat(np.arange(len(s)), k)
    part = np.concatenate([np.arange(n) for n in k]) if len(k) else np.zeros(0, int)
    kk = k[rep].astype(float)
    t0, t1 = part / kk, (part + 1) / kk
    a, b = s[rep, :2], s[rep, 2:]
    return np.concatenate([a + (b - a) * t0[:, None], a + (b - a) * t1[:, None]], axis=1)


@dataclass
class DistanceField:
    """Tiled grid of distances to the nearest wall, clipped at max_distance.

    Cell (r, c) has its centre at origin + (c + 0.5, r + 0.5) * resolution (rows go
    along y). Points outside the grid read max_distance; so do the grid's outermost
    tiles (a ring of far tiles, see `_with_far_ring`).
    """

    origin: np.ndarray  # (2,) map-frame corner of cell (0, 0)
    resolution: float
    shape: tuple[int, int]  # cells (rows, cols), a multiple of TILE
    tile_index: np.ndarray  # (rows/TILE, cols/TILE) int32 slot in tiles, 0 = the far tile
    tiles: np.ndarray  # (T, TILE, TILE) uint16 millimetres; tiles[0] is all max_distance
    max_distance: float
    segments: np.ndarray  # (S, 4) the map the field was built from (for diagnostics)
    building_ids: np.ndarray | None = None  # (S,) for free-space sampling

    @property
    def max_mm(self) -> int:
        return round(self.max_distance * 1000.0)

    @property
    def bounds(self) -> tuple[float, float, float, float]:
        x0, y0 = self.origin
        return (float(x0), float(y0), float(x0 + self.shape[1] * self.resolution),
                float(y0 + self.shape[0] * self.resolution))

    @property
    def nbytes(self) -> int:
        return int(self.tiles.nbytes + self.tile_index.nbytes)

    def cells(self, xy):
        """Nearest cell (row, col) of (..., 2) points and whether it is inside the grid."""
        xy = np.asarray(xy)
        c = np.floor((xy[..., 0] - self.origin[0]) / self.resolution).astype(np.int64)
        r = np.floor((xy[..., 1] - self.origin[1]) / self.resolution).astype(np.int64)
        inside = (r >= 0) & (r < self.shape[0]) & (c >= 0) & (c < self.shape[1])
        return r, c, inside

    def _read_mm(self, r, c, inside):
        r = np.where(inside, r, 0)
        c = np.where(inside, c, 0)
        slot = self.tile_index[r // TILE, c // TILE]
        slot = np.where(inside, slot, 0)
        return self.tiles[slot, r % TILE, c % TILE]

    def lookup_mm(self, xy) -> np.ndarray:
        """Nearest-cell distance in integer millimetres (uint16), for table lookups."""
        r, c, inside = self.cells(xy)
        return self._read_mm(r, c, inside)

    def lookup(self, xy, method: str = "nearest") -> np.ndarray:
        """Distance (m) to the nearest wall at (..., 2) points, clipped at max_distance."""
        if method == "nearest":
            return self.lookup_mm(xy).astype(np.float32) * np.float32(0.001)
        if method != "bilinear":
            raise ValueError(f"lookup method {method!r}: expected 'nearest' or 'bilinear'")
        xy = np.asarray(xy, dtype=np.float64)
        u = (xy[..., 0] - self.origin[0]) / self.resolution - 0.5
        v = (xy[..., 1] - self.origin[1]) / self.resolution - 0.5
        c0, r0 = np.floor(u).astype(np.int64), np.floor(v).astype(np.int64)
        fu, fv = u - c0, v - r0
        out = np.zeros(np.shape(u))
        for dr, dc, w in ((0, 0, (1 - fu) * (1 - fv)), (0, 1, fu * (1 - fv)),
                          (1, 0, (1 - fu) * fv), (1, 1, fu * fv)):
            r, c = r0 + dr, c0 + dc
            inside = (r >= 0) & (r < self.shape[0]) & (c >= 0) & (c < self.shape[1])
            out += w * self._read_mm(r, c, inside)
        return (out * 0.001).astype(np.float32)

    def dense(self) -> np.ndarray:
        """The whole grid as float32 metres (only for small maps, plots and tests)."""
        rows, cols = self.shape
        g = self.tiles[self.tile_index].astype(np.float32) * np.float32(0.001)  # (tr, tc, T, T)
        return g.transpose(0, 2, 1, 3).reshape(rows, cols)


def distance_field(segments, resolution: float = 0.05, max_distance: float = 2.0,
                   bounds=None, margin: float | None = None, building_ids=None) -> DistanceField:
    """Build the tiled distance field of a segment map.

    bounds (xmin, ymin, xmax, ymax) default to the map's bounding box grown by
    `margin` (default max_distance; beyond that every distance is max_distance anyway).
    """
    s = _as_segments(segments)
    bids = None if building_ids is None else np.asarray(building_ids).reshape(-1)
    if bids is not None and len(bids) != len(s):
        raise ValueError(f"distance field: {len(bids)} building ids for {len(s)} segments")
    if resolution <= 0 or max_distance <= 0:
        raise ValueError("distance field: resolution and max_distance must be positive")
    if max_distance * 1000 > 65000:
        raise ValueError("distance field: max_distance must be below 65 m (uint16 millimetres)")
    if margin is None:
        margin = max_distance
    if bounds is None:
        if len(s) == 0:
            raise ValueError("distance field: the map has no segments")
        pts = s.reshape(-1, 2)
        bounds = (*(pts.min(axis=0) - margin), *(pts.max(axis=0) + margin))
    x0, y0, x1, y1 = map(float, bounds)
    tile_m = TILE * resolution
    tr = max(1, int(np.ceil((y1 - y0) / tile_m)))
    tc = max(1, int(np.ceil((x1 - x0) / tile_m)))
    origin = np.array([x0, y0])
    max_mm = round(max_distance * 1000)

    # Pairs (tile, segment piece) whose distance could be below max_distance.
    pieces = _split_segments(s, max_len=4 * tile_m) if len(s) else np.zeros((0, 4))
    lo = np.minimum(pieces[:, :2], pieces[:, 2:]) - max_distance - origin
    hi = np.maximum(pieces[:, :2], pieces[:, 2:]) + max_distance - origin
    c_lo = np.clip(np.floor(lo[:, 0] / tile_m).astype(int), 0, tc - 1)
    c_hi = np.clip(np.floor(hi[:, 0] / tile_m).astype(int), 0, tc - 1)
    r_lo = np.clip(np.floor(lo[:, 1] / tile_m).astype(int), 0, tr - 1)
    r_hi = np.clip(np.floor(hi[:, 1] / tile_m).astype(int), 0, tr - 1)
    keep = (hi[:, 0] >= 0) & (hi[:, 1] >= 0) & (lo[:, 0] <= tc * tile_m) & (lo[:, 1] <= tr * tile_m)
    pair_tile, pair_seg = [], []
    for j in np.flatnonzero(keep):
        rr, cc = np.meshgrid(np.arange(r_lo[j], r_hi[j] + 1), np.arange(c_lo[j], c_hi[j] + 1), indexing="ij")
        pair_tile.append((rr * tc + cc).ravel())
        pair_seg.append(np.full(rr.size, j))
    tile_index = np.zeros((tr, tc), dtype=np.int32)
    if not pair_tile:
        tiles = np.full((1, TILE, TILE), max_mm, dtype=np.uint16)
        return _with_far_ring(origin, resolution, tile_index, tiles, max_distance, s, bids)
    pair_tile = np.concatenate(pair_tile)
    pair_seg = np.concatenate(pair_seg)
    # Keep only pairs whose tile centre is within max_distance + half the tile diagonal.
    centre = origin + np.stack([(pair_tile % tc + 0.5) * tile_m, (pair_tile // tc + 0.5) * tile_m], axis=1)
    a, b = pieces[pair_seg, :2], pieces[pair_seg, 2:]
    ab = b - a
    t = np.clip(np.einsum("ij,ij->i", centre - a, ab) / np.maximum(np.einsum("ij,ij->i", ab, ab), 1e-300), 0, 1)
    near = np.hypot(*(centre - a - t[:, None] * ab).T) <= max_distance + tile_m * np.sqrt(0.5) + 1e-9
    pair_tile, pair_seg = pair_tile[near], pair_seg[near]
    order = np.argsort(pair_tile, kind="stable")
    pair_tile, pair_seg = pair_tile[order], pair_seg[order]
    used = np.unique(pair_tile)
    tiles = np.full((len(used) + 1, TILE, TILE), max_mm, dtype=np.uint16)
    tile_index.ravel()[used] = np.arange(1, len(used) + 1, dtype=np.int32)
    slot_of_pair = np.searchsorted(used, pair_tile) + 1

    # Cell centres relative to their tile corner.
    off = (np.arange(TILE) + 0.5) * resolution
    gy, gx = np.meshgrid(off, off, indexing="ij")
    local32 = np.stack([gx.ravel(), gy.ravel()], axis=1).astype(np.float32)  # (T*T, 2)
    best = np.full((len(used) + 1, TILE * TILE), np.inf, dtype=np.float32)
    chunk = max(1, 2_000_000 // (TILE * TILE))
    for i0 in range(0, len(pair_tile), chunk):
        pt, ps, slot = pair_tile[i0:i0 + chunk], pair_seg[i0:i0 + chunk], slot_of_pair[i0:i0 + chunk]
        corner = origin + np.stack([(pt % tc) * tile_m, (pt // tc) * tile_m], axis=1)
        a = (pieces[ps, :2] - corner).astype(np.float32)  # segment relative to tile corner
        ab = (pieces[ps, 2:] - pieces[ps, :2]).astype(np.float32)
        ab2 = np.maximum(np.einsum("ij,ij->i", ab, ab), np.float32(1e-30))
        apx = local32[None, :, 0] - a[:, 0:1]  # (k, T*T)
        apy = local32[None, :, 1] - a[:, 1:2]
        t = np.clip((apx * ab[:, 0:1] + apy * ab[:, 1:2]) / ab2[:, None], 0.0, 1.0)
        dx = apx - t * ab[:, 0:1]
        dy = apy - t * ab[:, 1:2]
        d2 = dx * dx + dy * dy
        # pairs are sorted by tile: reduce each run of one tile, then merge with earlier chunks
        starts = np.flatnonzero(np.concatenate([[True], slot[1:] != slot[:-1]]))
        red = np.minimum.reduceat(d2, starts, axis=0)
        best[slot[starts]] = np.minimum(best[slot[starts]], red)
    tiles[1:] = np.minimum(np.round(np.sqrt(best[1:]) * 1000.0), max_mm).astype(np.uint16).reshape(-1, TILE, TILE)
    return _with_far_ring(origin, resolution, tile_index, tiles, max_distance, s, bids)


def _with_far_ring(origin, resolution, tile_index, tiles, max_distance, s, bids) -> DistanceField:
    # A ring of far tiles around the grid: clamping a point onto the grid's edge then
    # reads max_distance, which lets the sensor model skip its inside/outside test.
    tile_index = np.pad(tile_index, 1)
    origin = np.asarray(origin, dtype=float) - TILE * resolution
    shape = (tile_index.shape[0] * TILE, tile_index.shape[1] * TILE)
    return DistanceField(origin, float(resolution), shape, tile_index, tiles, float(max_distance), s, bids)


def inside_buildings(points, segments, building_ids) -> np.ndarray:
    """True for (N, 2) points inside a building outline (even-odd rule per building).

    Buildings whose segments do not close into a loop still count crossings; a point
    is inside when the crossing count of any one building is odd.
    """
    p = np.asarray(points, dtype=np.float64).reshape(-1, 2)
    s = _as_segments(segments)
    bid = np.asarray(building_ids).reshape(-1)
    out = np.zeros(len(p), dtype=bool)
    if len(s) == 0 or len(p) == 0:
        return out
    ub, binv = np.unique(bid, return_inverse=True)
    step = max(1, 2_000_000 // len(s))
    for i0 in range(0, len(p), step):
        x = p[i0:i0 + step, 0:1]
        y = p[i0:i0 + step, 1:2]
        x1, y1, x2, y2 = s[:, 0], s[:, 1], s[:, 2], s[:, 3]
        straddle = (y1 > y) != (y2 > y)
        with np.errstate(divide="ignore", invalid="ignore"):
            xc = x1 + (y - y1) * (x2 - x1) / (y2 - y1)
        cross = straddle & (x < xc)
        counts = np.zeros((len(x), len(ub)), dtype=np.int64)
        for k in range(len(ub)):
            counts[:, k] = cross[:, binv == k].sum(axis=1)
        out[i0:i0 + step] = (counts % 2 == 1).any(axis=1)
    return out


def sample_free_space(segments, building_ids, n: int, rng: np.random.Generator, bounds=None,
                      clearance: float = 0.3, max_wall_distance: float | None = None) -> np.ndarray:
    """n uniform (x, y) positions outside buildings, at least `clearance` from any wall.

    bounds default to the map's bounding box; `max_wall_distance` optionally keeps only
    places from which a wall is that near (the robot drives between buildings).
    """
    s = _as_segments(segments)
    if bounds is None:
        pts = s.reshape(-1, 2)
        bounds = (*pts.min(axis=0), *pts.max(axis=0))
    x0, y0, x1, y1 = map(float, bounds)
    out = []
    have = 0
    for _ in range(200):
        m = max(1024, 2 * (n - have))
        cand = np.column_stack([rng.uniform(x0, x1, m), rng.uniform(y0, y1, m)])
        d, _ = point_segment_distance(cand, s)
        ok = d >= clearance
        if max_wall_distance is not None:
            ok &= d <= max_wall_distance
        cand = cand[ok]
        cand = cand[~inside_buildings(cand, s, building_ids)]
        out.append(cand)
        have += len(cand)
        if have >= n:
            break
    if have < n:
        raise ValueError("free space: could not find enough positions outside buildings")
    return np.concatenate(out)[:n]


def _heights(building_ids, building_heights, default_height: float) -> np.ndarray:
    bid = np.asarray(building_ids).reshape(-1)
    h = np.full(len(bid), float(default_height))
    if building_heights is not None:
        bh = np.asarray(building_heights, dtype=float)
        ok = (bid >= 0) & (bid < len(bh))
        vals = np.where(ok, bh[np.clip(bid, 0, max(len(bh) - 1, 0))], default_height) if len(bh) else h
        h = np.where(np.isfinite(vals) & (vals > 0), vals, default_height)
    return h


def extrude_points(segments, building_ids=None, building_heights=None, default_height: float = 10.0,
                   spacing: float = 0.2, ground_z: float = 0.0, return_normals: bool = False):
    """Points sampled on the vertical faces of the map extruded into cuboids.

    Each segment becomes a wall from ground_z up to its building's height (from
    building_heights indexed by building id, else default_height), sampled on a grid
    of `spacing`. Returns (M, 3) float64 in the map frame, and with return_normals the
    (M, 3) unit wall normals (horizontal, perpendicular to each segment).
    """
    s = _as_segments(segments)
    if building_ids is None:
        building_ids = np.zeros(len(s), dtype=np.int64)
    h = _heights(building_ids, building_heights, default_height)
    out, nrm = [], []
    for (xa, ya, xb, yb), hk in zip(s, h):
        length = np.hypot(xb - xa, yb - ya)
        nu = max(2, int(np.ceil(length / spacing)) + 1)
        nv = max(2, int(np.ceil(hk / spacing)) + 1)
        t = np.linspace(0.0, 1.0, nu)
        z = np.linspace(ground_z, ground_z + hk, nv)
        T, Z = np.meshgrid(t, z, indexing="ij")
        out.append(np.column_stack([xa + (xb - xa) * T.ravel(), ya + (yb - ya) * T.ravel(), Z.ravel()]))
        if return_normals:
            nv = np.array([yb - ya, xa - xb, 0.0]) / max(length, 1e-12)
            nrm.append(np.broadcast_to(nv, (T.size, 3)))
    pts = np.concatenate(out) if out else np.zeros((0, 3))
    if return_normals:
        return pts, (np.concatenate(nrm) if nrm else np.zeros((0, 3)))
    return pts


def extrude_mesh(segments, building_ids=None, building_heights=None, default_height: float = 10.0,
                 ground_z: float = 0.0):
    """The extruded walls as a triangle mesh: (vertices (4S, 3), triangles (2S, 3) int)."""
    s = _as_segments(segments)
    if building_ids is None:
        building_ids = np.zeros(len(s), dtype=np.int64)
    h = _heights(building_ids, building_heights, default_height)
    z0 = np.full(len(s), ground_z)
    v = np.stack([np.column_stack([s[:, 0], s[:, 1], z0]), np.column_stack([s[:, 2], s[:, 3], z0]),
                  np.column_stack([s[:, 2], s[:, 3], z0 + h]), np.column_stack([s[:, 0], s[:, 1], z0 + h])],
                 axis=1).reshape(-1, 3)
    base = 4 * np.arange(len(s))[:, None]
    tri = np.concatenate([base + [0, 1, 2], base + [0, 2, 3]], axis=0).astype(np.int64)
    return v, tri
