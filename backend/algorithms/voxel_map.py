"""The metascan model: registered points in a tiled voxel hash map with a cap per voxel.

Points live in tiles of `tile` metres (growing buffers); the map keeps at most
`max_per_voxel` points per `voxel` cell (the first ones to arrive, as KISS-ICP keeps its
map), counted in one sorted array of occupied voxel keys. Adding a scan is a few
vectorised passes (a binary search of the new keys, one insert of the new voxels) and an
append per touched tile, with no re-sort of the points already there (the first version
re-sorted every touched tile: 0.15 s per scan after 100 campus scans).
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
from scipy.spatial import cKDTree

from .icp import build_tree, voxel_keys


class _Tile:
    __slots__ = ("n", "nrm", "pts")

    def __init__(self, with_normals: bool):
        self.pts = np.empty((0, 3))
        self.nrm = np.empty((0, 3)) if with_normals else None
        self.n = 0

    def append(self, pts: np.ndarray, nrm: np.ndarray | None) -> None:
        m = self.n + len(pts)
        if m > len(self.pts):  # grow geometrically: amortised O(1) per point
            cap = max(m, 2 * len(self.pts), 256)
            self.pts = _grown(self.pts, self.n, cap)
            if self.nrm is not None:
                self.nrm = _grown(self.nrm, self.n, cap)
        self.pts[self.n:m] = pts
        if self.nrm is not None:
            if nrm is None:
                self.nrm = None  # a tile without normals for some points has none at all
            else:
                self.nrm[self.n:m] = nrm
        self.n = m


def _grown(a: np.ndarray, n: int, cap: int) -> np.ndarray:
    b = np.empty((cap, 3))
    b[:n] = a[:n]
    return b


class VoxelMap:
    """Registered points in the map frame, tiled, with a cap of points per voxel."""

    def __init__(self, voxel: float, max_per_voxel: int, tile: float):
        self.voxel, self.cap, self.tile = voxel, max_per_voxel, tile
        self.clear()

    def clear(self) -> None:
        self.tiles: dict[tuple[int, int, int], _Tile] = {}
        self._keys = np.empty(0, np.int64)  # sorted occupied voxel keys
        self._counts = np.empty(0, np.int64)  # points kept per voxel
        self.recent: list[tuple] = []  # (points, normals) kept since the last mark()
        self.generation = getattr(self, "generation", -1) + 1  # bumped by every clear

    def mark(self) -> None:
        """Forget `recent`: start collecting the points added from now on."""
        self.recent = []

    def add(self, points: np.ndarray,
            normals: np.ndarray | Callable[[np.ndarray], np.ndarray] | None = None) -> np.ndarray:
        """Add points (map frame); returns the indices of the points kept (ascending).

        Within a batch, earlier points win a voxel, so adding scans one by one or all at
        once in the same order keeps the same points. `normals`: an (N, 3) array, or a
        function of the kept indices returning their normals (so that normals are
        computed only for points the map keeps), or None.
        """
        pts = np.asarray(points, dtype=np.float64)
        if len(pts) == 0:
            return np.zeros(0, np.int64)
        kept = np.flatnonzero(self._admit(voxel_keys(pts, self.voxel)))
        if callable(normals):
            nrm = np.asarray(normals(kept), dtype=np.float64)
        elif normals is not None:
            nrm = np.asarray(normals, dtype=np.float64)[kept]
        else:
            nrm = None
        kp = pts[kept]
        tk = np.floor(kp / self.tile).astype(np.int64)
        order = np.lexsort((tk[:, 2], tk[:, 1], tk[:, 0]))  # stable: arrival order within a tile
        cut = np.flatnonzero(np.any(np.diff(tk[order], axis=0) != 0, axis=1)) + 1
        for lo, hi in zip(np.r_[0, cut], np.r_[cut, len(order)]):
            sel = order[lo:hi]
            key = tuple(int(v) for v in tk[sel[0]])
            t = self.tiles.get(key)
            if t is None:
                t = self.tiles[key] = _Tile(normals is not None)
            t.append(kp[sel], None if nrm is None else nrm[sel])
        self.recent.append((kp, nrm))
        return kept

    def _admit(self, nk: np.ndarray) -> np.ndarray:
        """Mask of the new keys `nk` that fit under the cap (earlier first); counts them."""
        o = np.argsort(nk, kind="stable")
        sk = nk[o]
        start = np.r_[0, np.flatnonzero(np.diff(sk)) + 1]
        size = np.diff(np.r_[start, len(sk)])
        rank = np.arange(len(sk)) - np.repeat(start, size)
        uk = sk[start]
        pos = np.searchsorted(self._keys, uk)
        found = pos < len(self._keys)
        found[found] = self._keys[pos[found]] == uk[found]
        free = np.full(len(uk), self.cap, np.int64)
        free[found] -= self._counts[pos[found]]
        free = np.maximum(free, 0)
        added = np.minimum(size, free)
        self._counts[pos[found]] += added[found]
        new = ~found & (added > 0)
        self._keys = np.insert(self._keys, pos[new], uk[new])
        self._counts = np.insert(self._counts, pos[new], added[new])
        mask = np.zeros(len(nk), bool)
        mask[o[rank < np.repeat(free, size)]] = True
        return mask

    def points_near(self, lo: np.ndarray, hi: np.ndarray, with_normals: bool = False):
        """All map points of tiles overlapping the box [lo, hi] (and their normals)."""
        a = np.floor(lo / self.tile).astype(int)
        b = np.floor(hi / self.tile).astype(int)
        sel = [t for (i, j, k), t in self.tiles.items()
               if a[0] <= i <= b[0] and a[1] <= j <= b[1] and a[2] <= k <= b[2]]
        pts = np.concatenate([t.pts[:t.n] for t in sel]) if sel else np.zeros((0, 3))
        if not with_normals:
            return pts
        nrm = (np.concatenate([t.nrm[:t.n] for t in sel])
               if sel and all(t.nrm is not None for t in sel) else None)
        return pts, nrm

    def __len__(self) -> int:
        return sum(t.n for t in self.tiles.values())


class TreeUnion:
    """Two k-d trees queried as one over their concatenated points (cKDTree's query API).

    `data`: the concatenated points when the caller already holds them (LocalModel's
    buffer), so that no copy is made per scan."""

    def __init__(self, a: cKDTree, b: cKDTree, data: np.ndarray | None = None):
        self.a, self.b = a, b
        self.n = a.n + b.n
        self.data = np.concatenate([a.data, b.data]) if data is None else data

    def query(self, q, k: int = 1, distance_upper_bound: float = np.inf, workers: int = 1):
        da, ia = self.a.query(q, k=k, distance_upper_bound=distance_upper_bound, workers=workers)
        db, ib = self.b.query(q, k=k, distance_upper_bound=distance_upper_bound, workers=workers)
        ia = np.where(ia >= self.a.n, self.n, ia)  # "none" is n, as cKDTree's
        ib = np.where(ib >= self.b.n, self.n, ib + self.a.n)
        if k == 1:
            take = db < da
            return np.where(take, db, da), np.where(take, ib, ia)
        d, i = np.concatenate([da, db], axis=1), np.concatenate([ia, ib], axis=1)
        o = np.argsort(d, axis=1, kind="stable")[:, :k]
        return np.take_along_axis(d, o, axis=1), np.take_along_axis(i, o, axis=1)


class LocalModel:
    """The metascan model near the current scan as k-d trees, rebuilt only now and then.

    A large tree covers the map's tiles overlapping the scan's search box grown by one
    tile, as of its last rebuild; a small tree holds the points added since. While the
    search box stays inside the large tree's box, the two together hold every point the
    freshly cropped map would (points are never removed but by `VoxelMap.clear`, which
    forces a rebuild), so ICP finds the same closest points while the large tree is built
    every `refresh` scans instead of every scan (it was 40 % of the time per scan).
    Points and normals live in one growing buffer, the large tree's first: the union's
    points are a view of it, not a copy of some 10^5 points per scan.
    """

    def __init__(self, vmap: VoxelMap, refresh: int):
        self.vmap, self.refresh = vmap, refresh
        self.box = None
        self.base = None
        self.age = 0
        self.generation = None

    def around(self, lo: np.ndarray, hi: np.ndarray, with_normals: bool = True):
        """(tree or None, normals or None) over every map point of the tiles near [lo, hi]."""
        fresh = (self.box is not None and self.generation == self.vmap.generation and self.age < self.refresh
                 and np.all(lo >= self.box[0]) and np.all(hi <= self.box[1]))
        if not fresh:
            grow = self.vmap.tile if self.refresh > 1 else 0.0
            pts, nrm = self.vmap.points_near(lo - grow, hi + grow, with_normals=True)
            # The tiles fetched hold every map point of their whole (tile-aligned) extent.
            t = self.vmap.tile
            self.box = (np.floor((lo - grow) / t) * t, np.nextafter((np.floor((hi + grow) / t) + 1) * t, -np.inf))
            self.buf = _Tile(nrm is not None)  # a growing buffer of points and normals
            self.buf.append(pts, nrm)
            self.nb = len(pts)
            self.base = build_tree(self.buf.pts[:self.nb]) if self.nb else None
            self.vmap.mark()
            self.taken = 0
            self.generation, self.age = self.vmap.generation, 0
        self.age += 1
        buf = self.buf
        for rp, rn in self.vmap.recent[self.taken:]:
            buf.append(rp, rn)
        self.taken = len(self.vmap.recent)
        nrm = buf.nrm[:buf.n] if with_normals and buf.nrm is not None else None
        if buf.n == self.nb:
            return self.base, nrm
        recent = build_tree(buf.pts[self.nb:buf.n])
        if self.base is None:
            return recent, nrm
        return TreeUnion(self.base, recent, data=buf.pts[:buf.n]), nrm
