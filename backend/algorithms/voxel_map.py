"""The metascan model: registered points in a tiled voxel hash map with a cap per voxel.

Points live in tiles of `tile` metres (growing buffers); the map keeps at most
`max_per_voxel` points per `voxel` cell (the first ones to arrive, as KISS-ICP keeps its
map), counted in one sorted array of occupied voxel keys. Adding a scan is a few
vectorised passes (a binary search of the new keys, one insert of the new voxels) and an
append per touched tile, with no re-sort of the points already there (the first version
re-sorted every touched tile: 0.15 s per scan after 100 campus scans).
"""

from __future__ import annotations

from typing import Callable

import numpy as np

from .icp import voxel_keys


class _Tile:
    __slots__ = ("pts", "nrm", "n")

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
