"""The built-in campus: procedurally generated streets, buildings, vegetation and one hill.

Generated from a fixed seed by this code alone (no copied map). The path has the paper's
scale (about 1.24 km, 5 loops, 924 scans at 1.2 s) and its two phenomena:
- scans 198-241 (1-based) run through a park corridor lined with hedges and trees, far
  from every mapped building, so a virtual 2D scan sees too few mapped walls there;
- the last loop (after scan 700) returns over a hill (an elevation change of 4 m), so
  6D SLAM accumulates elevation error before the loop closes.

In the truth the route comes back within 5 m (2D) of an earlier scan at scans ~95-101,
355-398, 418-442 (the loops the paper closes at ~100 and 300-400), 658-666 (600-700:
the north loop's return passes the corner where scans ~293-297 turned) and 898-924 (the
last loop: after the hill the route drives the street of scans ~679-704 again, westbound
on the other lane, 3 m from the eastbound pass). The world (buildings, street clutter)
is placed along CAMPUS_STREETS, the street network; the route CAMPUS_WAYPOINTS drives on
it and equals it up to scan ~569, so the world and the first ~568 scans are those of the
earlier route (which ran out of scans 8 m before its last loop closed).
"""

from __future__ import annotations

import dataclasses
import functools
import itertools
import math
from dataclasses import dataclass

import numpy as np
from matplotlib.path import Path as MplPath
from scipy.spatial import cKDTree

from .materials import MAT_FOLIAGE, MAT_METAL, MAT_VEHICLE
from .path import SmoothPath
from .world import Building, MeshBuilder, Terrain, World, build_world, outline_ccw

SCAN_PERIOD = 1.2
CAMPUS_SCANS = 924
MINI_SCANS = 120
LANDMARK_POOR = (198, 241)  # 1-based inclusive: the park corridor (the paper's invalid range)

# Street centre lines (map frame, metres) along which the world is built: loop 1 around the
# first block, the street to the park, the park corridor, back round the blocks (loops 2-4),
# and the east: the street y = -35, the blocks between x = 235 and 300, and the street
# x = 235 across the hill. Buildings and street clutter are placed along these (this list
# is the route of the first simulator: changing it moves every building).
CAMPUS_STREETS = [
    (0, 0), (40, 0), (40, 28), (0, 28), (0, 0),
    (0, -35), (92, -35),
    (98, -48), (112, -66), (132, -76), (150, -78),
    (178, -78), (178, -35), (100, -35),
    (40, -35), (40, 0),
    (40, 28), (40, 80), (178, 80), (178, -35),
    (235, -35), (300, -35), (300, 60), (235, 60), (235, -60),
]
# The route the robot drives, on those streets (lanes 1-2 m off the centre lines, which the
# clutter keeps clear by >= 2.4 m), and one footpath (y = 36 between x = 300 and 240,
# between two buildings, 2.3 m from their walls) as a shortcut onto the hill.
CAMPUS_WAYPOINTS = [
    (0, 0), (40, 0), (40, 28), (0, 28), (0, 0),            # loop 1 (closes near scan 100)
    (0, -35), (92, -35),                                    # street to the park
    (98, -48), (112, -66), (132, -76), (150, -78),           # park corridor (scans ~190-245)
    (178, -78), (178, -35), (100, -35),                     # loop 2 closes at the corridor entrance
    (40, -35), (40, 0),                                     # back to loop 1's corner
    (40, 28), (40, 80), (178, 80),                          # loop 3/4 over the north blocks ...
    (178, -42), (186, -36),                                 # ... closing at the corner of scans ~295 (~660)
    (235, -36), (300, -36),                                 # east on the right lane of y = -35 (scans ~665-750)
    (300, 36), (240, 36), (235, 25),                        # north, west by the footpath, up the hill
    (235, -33), (170, -33),                                 # down the hill, west on the other lane: the last loop
]
# campus-mini: the same world, 120 scans: along the street into the park corridor, out
# across the park by a side path, and back along the street (one loop, a short open stretch).
MINI_WAYPOINTS = [(66, -35), (92, -35), (98, -48), (112, -66), (128, -50), (140, -35), (100, -35), (60, -35)]
HILL = (235.0, 12.0, 4.0, 8.0, 50.0)  # cx, cy, height, flat-top radius, foot radius
CORRIDOR_CLEAR = 22.0  # m: no building this close to the park corridor (its hedges hide the rest)


@dataclass
class CampusLayout:
    path: SmoothPath  # the route
    scan_times: np.ndarray
    buildings: list[Building]
    terrain: Terrain
    corridor: tuple[float, float]  # arc-length interval of the park corridor (on the route and on streets)
    streets: SmoothPath | None = None  # the street network the world is built along


def campus_path() -> SmoothPath:
    return SmoothPath.through(CAMPUS_WAYPOINTS, corner_radius=5.0, speed=1.15, turn_slowdown=1.0)


def streets_path() -> SmoothPath:
    return SmoothPath.through(CAMPUS_STREETS, corner_radius=5.0, speed=1.15, turn_slowdown=1.0)


def mini_path() -> SmoothPath:
    return SmoothPath.through(MINI_WAYPOINTS, corner_radius=5.0, speed=1.15, turn_slowdown=1.0)


def campus_terrain() -> Terrain:
    return Terrain(slope=(0.004, -0.003), waves=[(0.35, 2 * np.pi / 170, 2 * np.pi / 260, 0.4),
                                                  (0.2, -2 * np.pi / 90, 2 * np.pi / 120, 1.3)],
                   hills=[HILL])


def campus_layout(seed: int = 0) -> CampusLayout:
    rng = np.random.default_rng([seed, 1001])
    path, streets = campus_path(), streets_path()
    scan_times = np.arange(CAMPUS_SCANS) * SCAN_PERIOD
    # The route equals the streets' first part (through the corridor), so the corridor's
    # arc-length interval is the same on both.
    s = streets.s_at(scan_times)
    # Corridor: from a few scans before the landmark-poor range (sight lines back to the
    # street need some metres to close) to a few scans after it.
    a, b = LANDMARK_POOR
    corridor = (float(s[a - 1] - 7.0), float(s[b - 1] - 6.0))
    buildings = _place_buildings(streets, corridor, rng, also=[mini_path()])
    return CampusLayout(path, scan_times, buildings, campus_terrain(), corridor, streets)


def _rect_with_risalits(cx, cy, w, d, yaw, rng) -> np.ndarray:
    """A rectangle whose sides carry 0-2 projections or recesses (the jagged outlines of a cadastre)."""
    # Plain floats for the per-side arithmetic (the same IEEE operations as on arrays, without
    # their per-call overhead: this runs for every candidate building).
    corners = [(-w / 2, -d / 2), (w / 2, -d / 2), (w / 2, d / 2), (-w / 2, d / 2)]
    pts = []
    for i in range(4):
        (ax, ay), (bx, by) = corners[i], corners[(i + 1) % 4]
        L = math.sqrt((bx - ax) ** 2 + (by - ay) ** 2)  # the sides are axis-parallel: exact
        ux, uy = (bx - ax) / L, (by - ay) / L
        nx, ny = uy, -ux
        pts.append((ax, ay))
        k = int(rng.integers(1, 4)) if L > 20 else int(rng.choice([0, 1, 1, 2])) if L > 10 else int(rng.integers(0, 2))
        if k == 0 or L < 6:
            continue
        cuts = np.sort(rng.uniform(1.5, L - 1.5, 2 * k)).tolist()
        edges = [0.0, *cuts, L]
        if min(b_ - a_ for a_, b_ in itertools.pairwise(edges)) < 1.0:
            continue
        for j in range(k):
            dep = rng.choice([-1, 1]) * rng.uniform(0.6, 2.0)
            a_, b_ = cuts[2 * j], cuts[2 * j + 1]
            pa, pb = (ax + ux * a_, ay + uy * a_), (ax + ux * b_, ay + uy * b_)
            pts += [pa, (pa[0] + nx * dep, pa[1] + ny * dep), (pb[0] + nx * dep, pb[1] + ny * dep), pb]
    P = np.array(pts)
    c, s = np.cos(yaw), np.sin(yaw)
    P = P @ np.array([[c, s], [-s, c]]) + np.array([cx, cy])
    return outline_ccw(P)


def _place_buildings(path: SmoothPath, corridor, rng, n_target: int = 28, also=()) -> list[Building]:
    """Buildings fronting the streets (set back 7-12 m, parallel to the street), none near the
    park corridor or the hill top; candidates are tried in random order so they spread out."""
    in_corr = (path.s >= corridor[0]) & (path.s <= corridor[1])
    corr_tree = cKDTree(path.xy[in_corr])
    paths = [path, *also]
    all_xy = np.concatenate([p.xy for p in paths])
    path_tree = cKDTree(all_xy)
    cands = [(k, s_, side) for k, p in enumerate(paths) for s_ in np.arange(10.0, p.length - 10.0, 6.0)
             for side in (-1, 1)]
    order = rng.permutation(len(cands))
    buildings, outlines = [], _Outlines()
    for ci in order:
        if len(buildings) >= n_target:
            break
        k, s_, side = cands[ci]
        p = paths[k]
        i = int(np.searchsorted(p.s, s_))
        yaw = float(p.yaw[i])
        if abs(p.curvature[max(i - 200, 0): i + 200]).max() > 0.02:  # not at corners
            continue
        w0, d = rng.uniform(20, 42), rng.uniform(10, 18)
        back = rng.uniform(7.5, 11.0) if rng.random() < 0.75 else rng.uniform(14.0, 24.0)
        n = np.array([-np.sin(yaw), np.cos(yaw)]) * side
        c = p.xy[i] + n * (back + d / 2)
        if np.hypot(c[0] - HILL[0], c[1] - HILL[1]) < HILL[3] + 18 + w0 / 2:
            continue
        for w in (w0, 0.7 * w0, 0.5 * w0):  # shrink to fit small blocks
            if w < 12:
                break
            P = _rect_with_risalits(c[0], c[1], w, d, yaw + rng.normal(0, 0.02), rng)
            dense = _densify(P, 1.0)
            if _nearer(corr_tree, dense, CORRIDOR_CLEAR) or _nearer(path_tree, dense, 7.0):
                continue
            if MplPath(P).contains_points(all_xy[::40]).any():
                continue
            if outlines.near(dense, 5.0):
                continue
            buildings.append(Building(P, float(rng.uniform(8.0, 22.0))))
            outlines.add(dense)
            break
    # Fill up with buildings in the second row (12-40 m from any street).
    (xmin, ymin), (xmax, ymax) = all_xy.min(0) - 40, all_xy.max(0) + 40
    for _ in range(4000):
        if len(buildings) >= n_target:
            break
        c = rng.uniform([xmin, ymin], [xmax, ymax])
        w, d = rng.uniform(14, 30), rng.uniform(10, 16)
        if not (12.0 + d / 2 <= path_tree.query(c)[0] <= 40.0):
            continue
        if np.hypot(c[0] - HILL[0], c[1] - HILL[1]) < HILL[3] + 18 + w / 2:
            continue
        P = _rect_with_risalits(c[0], c[1], w, d, rng.choice([0.0, np.pi / 2]) + rng.normal(0, 0.03), rng)
        dense = _densify(P, 1.0)
        if _nearer(corr_tree, dense, CORRIDOR_CLEAR) or _nearer(path_tree, dense, 12.0):
            continue
        if outlines.near(dense, 5.0):
            continue
        buildings.append(Building(P, float(rng.uniform(8.0, 22.0))))
        outlines.add(dense)
    return buildings


def _nearer(tree: cKDTree, pts, dist: float) -> bool:
    """Is a point of the tree nearer than dist to one of pts? (a bounded search: much faster)"""
    return bool(tree.query(pts, distance_upper_bound=dist)[0].min() < dist)


def _densify(P, step):
    """Points along the closed outline P every ~step (each side from its start, its end excluded)."""
    D = np.roll(P, -1, axis=0) - P
    n = np.maximum(1, (np.sqrt(D[:, 0] * D[:, 0] + D[:, 1] * D[:, 1]) / step).astype(np.int64))
    side = np.repeat(np.arange(len(P)), n)
    k = np.arange(len(side)) - np.repeat(np.cumsum(n) - n, n)
    f = k * (1.0 / n[side])  # np.linspace(0, 1, n, endpoint=False), value for value
    return P[side] + D[side] * f[:, None]


def _dense_walls(W, step):
    out = []
    for x1, y1, x2, y2 in W:
        n = max(1, int(np.hypot(x2 - x1, y2 - y1) / step))
        f = np.linspace(0, 1, n + 1)[:, None]
        out.append(np.array([x1, y1]) + f * np.array([x2 - x1, y2 - y1]))
    return np.concatenate(out) if out else np.zeros((0, 2))


class _Outlines:
    """The outlines placed so far (dense points), for "is a new one nearer than d to any?"."""

    def __init__(self):
        self.trees, self.lo, self.hi = [], np.zeros((0, 2)), np.zeros((0, 2))

    def add(self, dense):
        self.trees.append(cKDTree(dense))
        self.lo, self.hi = np.r_[self.lo, dense.min(0)[None]], np.r_[self.hi, dense.max(0)[None]]

    def near(self, dense, d: float) -> bool:
        # Boxes further apart than d cannot be nearer: only the others need the exact distance.
        gap = np.maximum(dense.min(0) - self.hi, self.lo - dense.max(0)).max(1)
        return any(self.trees[j].query(dense)[0].min() < d for j in np.flatnonzero(gap <= d))


# ---------------------------------------------------------------- street clutter

def street_clutter(paths: list[SmoothPath], buildings: list[Building], terrain: Terrain, rng, corridor=None,
                   clearance: float = 2.4, materials: bool = False):
    """A callable adding trees, hedges, cars, poles and fences along the paths (none on them, none in houses).

    The corridor (an arc-length interval of the first path) gets dense hedges and trees.
    materials: give crowns and hedges MAT_FOLIAGE, cars MAT_VEHICLE, posts and fences MAT_METAL
    (False: the builder's default, today's world; the geometry and the draws are the same).
    """
    foliage, vehicle, metal = (MAT_FOLIAGE, MAT_VEHICLE, MAT_METAL) if materials else (None, None, None)
    path = paths[0]
    path_tree = cKDTree(np.concatenate([p.xy for p in paths]))
    closed = [b for b in buildings if b.outline is not None]
    bpaths = [MplPath(b.outline) for b in closed]
    bboxes = np.array([[*b.outline.min(0), *b.outline.max(0)] for b in closed]).reshape(-1, 4)
    wall_tree = cKDTree(np.concatenate([_dense_walls(b.walls(), 0.5) for b in buildings])) if buildings else None

    def free(x, y, r):
        if path_tree.query([x, y])[0] < clearance + r:
            return False
        if wall_tree is None:
            return True
        if wall_tree.query([x, y])[0] < r + 0.4:
            return False
        inside = np.flatnonzero((bboxes[:, 0] <= x) & (x <= bboxes[:, 2]) & (bboxes[:, 1] <= y) & (y <= bboxes[:, 3]))
        return not any(bpaths[i].contains_point((x, y)) for i in inside)

    def add(mb: MeshBuilder):
        s_all = path.s
        ds = path.s[1] - path.s[0]

        def frame(s):
            i = min(int(s / ds), len(s_all) - 1)
            yaw = path.yaw[i]
            return path.xy[i], np.array([np.cos(yaw), np.sin(yaw)]), np.array([-np.sin(yaw), np.cos(yaw)]), yaw

        def z(x, y):
            return float(terrain.height(x, y))

        in_corr = (lambda s: corridor is not None and corridor[0] <= s <= corridor[1])
        # Park corridor: dense hedges both sides and tree rows behind them (they hide far walls).
        if corridor is not None:
            for s in np.arange(corridor[0] - 4, corridor[1] + 4, 1.6):
                p, u, n, yaw = frame(s)
                for side in (-1, 1):
                    q = p + n * side * rng.uniform(3.2, 3.6)
                    if free(q[0], q[1], 0.5):
                        mb.box([q[0], q[1], z(*q) + 0.9], [1.9, 1.0, 2.6], yaw, material=foliage)
            for s in np.arange(corridor[0], corridor[1], 6.0):
                p, u, n, yaw = frame(s)
                for side in (-1, 1):
                    q = p + n * side * rng.uniform(5.5, 7.5) + u * rng.normal(0, 1.0)
                    if free(q[0], q[1], 0.4):
                        _tree(mb, q, z(*q), rng, big=True, crown=foliage)
        for k_path, other_path in enumerate(paths):
            earlier = cKDTree(np.concatenate([q.xy for q in paths[:k_path]])) if k_path else None
            _along(mb, other_path, earlier, in_corr if k_path == 0 else (lambda s: False))
        _lawn_trees(mb)

    def _along(mb, path, earlier, in_corr):
        ds = path.s[1] - path.s[0]

        def frame(s):
            i = min(int(s / ds), len(path.s) - 1)
            yaw = path.yaw[i]
            return path.xy[i], np.array([np.cos(yaw), np.sin(yaw)]), np.array([-np.sin(yaw), np.cos(yaw)]), yaw

        def z(x, y):
            return float(terrain.height(x, y))

        s = 5.0
        while s < path.length - 5:
            p, _u, n, yaw = frame(s)
            if in_corr(s) or (earlier is not None and earlier.query(p)[0] < 4.0):
                s += 3.0
                continue
            r = rng.random()
            side = rng.choice([-1, 1])
            if r < 0.18:  # lamp post
                q = p + n * side * rng.uniform(3.0, 3.6)
                if free(q[0], q[1], 0.15):
                    mb.prism(q[0], q[1], z(*q) - 0.3, z(*q) + rng.uniform(4.0, 6.0), 0.09, sides=6, material=metal)
                s += rng.uniform(4, 10)
            elif r < 0.45:  # a row of parked cars
                for _ in range(int(rng.integers(1, 5))):
                    p, _u, n, yaw = frame(s)
                    q = p + n * side * rng.uniform(3.3, 3.8)
                    if free(q[0], q[1], 1.2):
                        _car(mb, q, z(*q), yaw + rng.normal(0, 0.03), rng, body=vehicle)
                    s += rng.uniform(5.0, 6.5)
            elif r < 0.7:  # tree
                q = p + n * side * rng.uniform(4.0, 7.0)
                if free(q[0], q[1], 0.4):
                    _tree(mb, q, z(*q), rng, crown=foliage)
                s += rng.uniform(5, 12)
            elif r < 0.85:  # hedge
                length = rng.uniform(4, 18)
                off = side * rng.uniform(3.5, 6.0)
                h = rng.uniform(0.9, 1.8)
                for k in np.arange(0, length, 1.5):
                    p, _u, n, yaw = frame(s + k)
                    q = p + n * off
                    if free(q[0], q[1], 0.5):
                        mb.box([q[0], q[1], z(*q) + h / 2 - 0.3], [1.6, 0.8, h + 0.6], yaw, material=foliage)
                s += length + rng.uniform(2, 6)
            else:  # fence: posts and a thin panel
                length = rng.uniform(8, 25)
                off = side * rng.uniform(3.5, 7.0)
                for k in np.arange(0, length, 2.5):
                    p, _u, n, yaw = frame(s + k)
                    q = p + n * off
                    if free(q[0], q[1], 0.3):
                        mb.box([q[0], q[1], z(*q) + 0.45], [2.5, 0.04, 1.5], yaw, material=metal)
                s += length + rng.uniform(2, 6)
            s += 1.0

    def _lawn_trees(mb):
        """Some trees on open lawns away from the streets."""
        def z(x, y):
            return float(terrain.height(x, y))

        xmin, ymin = path.xy.min(0) - 20
        xmax, ymax = path.xy.max(0) + 20
        for _ in range(60):
            q = np.array([rng.uniform(xmin, xmax), rng.uniform(ymin, ymax)])
            if path_tree.query(q)[0] > 8 and free(q[0], q[1], 0.5):
                _tree(mb, q, z(*q), rng, crown=foliage)

    return add


def _tree(mb: MeshBuilder, q, z0, rng, big=False, crown=None):
    """A trunk (the builder's default material: bark reflects like concrete) and a crown (material crown)."""
    h = rng.uniform(2.0, 3.0)
    mb.prism(q[0], q[1], z0 - 0.3, z0 + h + 0.5, rng.uniform(0.12, 0.3), sides=6)
    r = rng.uniform(2.5, 3.8) if big else rng.uniform(1.5, 3.0)
    mb.blob([q[0], q[1], z0 + h + r * 0.8], [r, r, r * rng.uniform(0.8, 1.2)], material=crown)


def _car(mb: MeshBuilder, q, z0, yaw, rng, body=None):
    L, W = rng.uniform(3.9, 4.8), rng.uniform(1.7, 1.9)
    mb.box([q[0], q[1], z0 + 0.2 + 0.35], [L, W, 0.7], yaw, material=body)
    c = np.array([np.cos(yaw), np.sin(yaw)]) * rng.uniform(-0.3, 0.1)
    mb.box([q[0] + c[0], q[1] + c[1], z0 + 0.9 + 0.3], [L * 0.55, W * 0.9, 0.6], yaw, material=body)


WORLD_SEED = 6  # the built-in campus is one fixed world; a simulation's seed drives the sensors


@functools.lru_cache(maxsize=4)
def campus_world(seed: int = WORLD_SEED, survey_noise: float = 0.04, surfaces=None) -> tuple[World, CampusLayout]:
    """The built-in campus. survey_noise: the map's corner error bound (the paper's <= 4 cm);
    0 gives the exact outlines. The map is drawn last, so the scans do not depend on it.

    surfaces: a ground.SurfacesConfig (kerbs, textured ground, facades with windows, ...; its
    own streams [seed, 1004] and, for the slopes that vary, [seed, 1005]); None: today's world.
    With varied slopes the layout's terrain is the varied one (the robot drives on it).
    """
    layout = campus_layout(seed)
    if surfaces is not None and surfaces.ground is not None and surfaces.ground.undulation_waves > 0:
        from .ground import undulating_terrain

        terrain = undulating_terrain(layout.terrain, surfaces.ground, np.random.default_rng([seed, 1005]))
        layout = dataclasses.replace(layout, terrain=terrain)
    rng = np.random.default_rng([seed, 1002])
    mini = mini_path()
    clutter = street_clutter([layout.streets, mini], layout.buildings, layout.terrain, rng, corridor=layout.corridor,
                             materials=surfaces is not None)
    extra = {} if surfaces is None else {
        "surfaces": surfaces, "streets": [layout.streets, mini], "routes": [layout.path, mini],
        "surfaces_rng": np.random.default_rng([seed, 1004])}
    world = build_world(layout.buildings, layout.terrain, np.random.default_rng([seed, 1003]), clutter=clutter,
                        survey_noise=survey_noise, **extra)
    return world, layout
