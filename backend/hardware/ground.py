"""Ground that is not an ideal surface: streets with gutters and kerbs, paved sidewalks, lawns
with height noise, footpaths flush with the lawn, and (optionally) slopes that vary.

The ground is one height field over a grid (`grid_step`; coarser far from the routes, "The
grid" below), cut exactly along the street profile's lines (gutter edge, kerb, sidewalk edge:
contours of the distance to the street centre lines) and the routes' (clearance, end of the
kerbs' ramp, footpath edge), so the kerb is a vertical face, not a ramp smeared over a grid
cell, the ground under the robot is flat between grid vertices too, and the mesh stays
watertight (every cut vertex is shared by the triangles on both sides).

Cross-section of a street, by distance d from its centre line (defaults, sources):
- carriageway, asphalt, at the terrain height, up to `carriageway_half_width` = 3.0 m:
  RASt 06 (FGSV, Richtlinien für die Anlage von Stadtstraßen) gives 4.5-6.5 m carriageways
  for residential and collector streets (half widths 2.25-3.25 m);
- gutter, paving setts, the last `gutter_width` = 0.30 m before the kerb, falling by
  `gutter_depth` = 2 cm towards it: RAS-Ew (FGSV, road drainage) gutters ("Bordrinne",
  "Pflasterrinne") 0.30-0.50 m wide, cross-fall 5-10 % (1.5-3 cm over 0.3 m);
- kerb, `kerb_height` = 11 cm above the gutter (the kerb's "Anschlag"): RASt 06 / EAE 85/95
  10-12 cm (DIN 483 kerbstones H 15 x 30);
- sidewalk, paving, `sidewalk_width` = 2.50 m, rising `sidewalk_cross_fall` = 2.5 % away from
  the kerb: RASt 06 / EFA 2002 (FGSV, pedestrian facilities) sidewalk standard width 2.50 m,
  cross-fall 2-2.5 %;
- lawn beyond, back at the terrain height over `lawn_fade` = 3 m (design choice: the
  sidewalk's ~16 cm over 3 m is a 5 % lawn slope, a gentle embankment).
Height noise (the texture a scanner sees): asphalt sigma 1.5 mm, paving 3 mm (ZTV Asphalt-StB /
ZTV Pflaster-StB evenness tolerances 4-10 mm under a 4 m straightedge, i.e. sigma of a few mm),
grass 2 cm (DIN 18917 utility lawns are mown to 3-5 cm: the tops a beam meets vary by
1-3 cm).

The robot's own height stays `Terrain.height` (the smooth function it drives on): within
`route_clearance` = 0.4 m of a route (the robot's half width, ~0.25 m, plus a margin) the
ground is the terrain (plus its texture); kerbs and gutters drop to zero there over
`kerb_ramp` = 0.4 m (RASt 06 / DIN 18040-3: kerbs lowered to 0-3 cm where paths cross). The
two sum to 0.8 m, less than the 1 m between a lane 2 m off the centre line and the kerb, so
the kerbs along the streets keep their full height. Route parts off the streets are
footpaths: paving within `footpath_half_width` = 1.0 m (EFA 2002: footpaths >= 1.5-2.5 m),
flush with the lawn.

The grid. Cells are `grid_step` = 0.5 m where the scanner's beams can resolve them and
coarser where they cannot: one scan's neighbouring beams meet the ground no closer than
d * 2 deg at a horizontal distance d from the scanner (the ScanDrive's lines are 2 deg apart,
`beam_spacing_deg`; its beams 1 deg apart along a line meet ground sloping less than 30 deg
farther apart than that), and the scanner is always on a route. So a block of 2 x 2 m takes
the largest cell 0.5 m * 2**k not above d * 2 deg at its nearest point to a route: 0.5 m up
to 28.6 m, 1 m up to 57.3 m, `max_grid_step` = 2 m beyond (a linear 2 m cell misses the
shortest undulation, 15 m long and 1.4 cm high, by at most 1.2 mm). Every vertex the coarse
cells keep has the texture it has on the uniform grid (one draw per vertex of the full
lattice), so near the routes the mesh is the uniform grid's, vertex for vertex; a coarse
cell beside finer ones is a fan round its centre through their vertices on its edges, so the
mesh stays watertight. On the campus this halves the ground (1.45 M -> 0.70 M triangles).

Slopes that vary (`undulation_waves` > 0): a few extra terrain waves of 15-60 m wavelength,
each with a maximum gradient of 0.2-0.6 %; they enter `Terrain.height`, so the robot follows
them. RASt 06 allows street gradients up to 8 % (at least 0.5 % for drainage); the campus'
own terrain has ~1.5 % (its waves) and up to 15 % on the hill's flanks, so these add at
most ~3.6 %.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from scipy.spatial import cKDTree

from .facades import FacadeBuilder, FacadeConfig
from .materials import MAT_ASPHALT, MAT_GRASS, MAT_PAVING
from .world import MeshBuilder, Terrain, _terrain_mesh  # the ideal ground, when only the facades are on


@dataclass(frozen=True)
class GroundConfig:
    """The street cross-section, ground textures and slope variation (sources: module docstring)."""

    carriageway_half_width: float = 3.0  # m, RASt 06: carriageways 4.5-6.5 m
    gutter_width: float = 0.30  # m, RAS-Ew: 0.30-0.50 m
    gutter_depth: float = 0.02  # m, RAS-Ew: gutter cross-fall 5-10 % over its width
    kerb_height: float = 0.11  # m above the gutter, RASt 06 / EAE: 0.10-0.12 m
    sidewalk_width: float = 2.5  # m, RASt 06 / EFA: 2.50 m standard
    sidewalk_cross_fall: float = 0.025  # rising away from the kerb, RASt 06 / EFA: 2-2.5 %
    lawn_fade: float = 3.0  # m from the sidewalk's edge back to the terrain level (design: <= 5 % slope)
    route_clearance: float = 0.4  # m each side of a route kept at the terrain height (robot half width + margin)
    kerb_ramp: float = 0.4  # m over which kerbs drop to 0 towards a route (RASt 06 / DIN 18040-3: 0-3 cm)
    footpath_half_width: float = 1.0  # m, paving along route parts off the streets (EFA: >= 1.5-2.5 m wide)
    asphalt_roughness: float = 0.0015  # m sigma, ZTV Asphalt-StB: <= 4 mm under a 4 m straightedge
    paving_roughness: float = 0.003  # m sigma, ZTV Pflaster-StB: <= 10 mm under a 4 m straightedge
    grass_height_noise: float = 0.02  # m sigma, DIN 18917: lawns mown to 3-5 cm (1-3 cm spread of the tops)
    grid_step: float = 0.5  # m, the ground mesh's grid (the texture's scale; the profile's lines are exact)
    # Coarser cells where one scan's beams are farther apart than that (module docstring, "The grid"):
    beam_spacing_deg: float = 2.0  # the ScanDrive's finest beam spacing on the ground: 360 deg / 180 lines; 0: uniform
    max_grid_step: float = 2.0  # m, coarsest cells (terrain interpolation error <= 1.2 mm for 15 m waves)
    undulation_waves: int = 6  # extra terrain waves (0: none, the terrain as given)
    undulation_wavelength: tuple[float, float] = (15.0, 60.0)  # m
    undulation_gradient: tuple[float, float] = (0.002, 0.006)  # max slope of each wave (RASt 06: streets <= 8 %)


@dataclass(frozen=True)
class SurfacesConfig:
    """Non-ideal ground and facades; None for either part leaves that part ideal (today's)."""

    ground: GroundConfig | None = field(default_factory=GroundConfig)
    facades: FacadeConfig | None = field(default_factory=FacadeConfig)

    def build(self, ground: MeshBuilder, terrain: Terrain, bounds, streets, routes,
              rng: np.random.Generator) -> FacadeBuilder | None:
        """Add the ground to `ground` (world.build_world calls this); -> the walls' FacadeBuilder
        (None: plain walls). Draws only from rng, split into one child stream per part, so
        turning one part off leaves the other's draws as they were."""
        ground_rng, facade_rng = rng.spawn(2)
        ground_z = terrain.height
        if self.ground is not None:
            surface = GroundSurface(terrain, self.ground, streets, routes)
            build_ground(ground, surface, bounds, ground_rng)
            ground_z = surface.height
        else:
            _terrain_mesh(ground, terrain, bounds)
        return FacadeBuilder(self.facades, ground_z, facade_rng) if self.facades is not None else None


def undulating_terrain(terrain: Terrain, cfg: GroundConfig, rng: np.random.Generator) -> Terrain:
    """The terrain plus cfg.undulation_waves waves (random directions, wavelengths, phases)."""
    n = int(cfg.undulation_waves)
    if n <= 0:
        return terrain
    lam = rng.uniform(*cfg.undulation_wavelength, n)
    grad = rng.uniform(*cfg.undulation_gradient, n)
    heading = rng.uniform(0.0, 2 * np.pi, n)
    phase = rng.uniform(0.0, 2 * np.pi, n)
    k = 2 * np.pi / lam
    amp = grad / k  # a sin(k x) has the maximum slope a k
    waves = [(float(a), float(kk * np.cos(h)), float(kk * np.sin(h)), float(p))
             for a, kk, h, p in zip(amp, k, heading, phase)]
    return Terrain(slope=tuple(terrain.slope), waves=[*terrain.waves, *waves], hills=list(terrain.hills))


ROUTE_SAMPLE = 0.2  # m between the samples of a path the distances are measured to


def _samples(paths, step: float = ROUTE_SAMPLE) -> np.ndarray | None:
    """Points along the paths every ~step metres (SmoothPath samples are 5 cm apart)."""
    pts = []
    for p in paths or ():
        ds = float(p.s[1] - p.s[0]) if len(p.s) > 1 else step
        pts.append(p.xy[:: max(1, round(step / ds))])
        pts.append(p.xy[-1:])
    return np.concatenate(pts) if pts else None


class GroundSurface:
    """The ground's profile as a function of the distances to streets and routes (no texture).

    streets: SmoothPaths of the street centre lines (kerbed carriageways); routes: the paths
    the robot drives (kept at the terrain height; off the streets they are footpaths).
    """

    def __init__(self, terrain: Terrain, cfg: GroundConfig, streets=None, routes=None):
        self.terrain, self.cfg = terrain, cfg
        c = cfg
        # The profile's lines (distance from the street centre line).
        self.tau_gutter = c.carriageway_half_width - c.gutter_width
        self.tau_kerb = c.carriageway_half_width
        self.tau_sidewalk = c.carriageway_half_width + c.sidewalk_width
        # Distances are only needed up to where the profile ends; beyond they are capped.
        self.street_cap = self.tau_sidewalk + c.lawn_fade + 4 * c.grid_step + 1.0
        self.route_cap = max(c.route_clearance + c.kerb_ramp, c.footpath_half_width) + 4 * c.grid_step + 1.0
        s, r = _samples(streets), _samples(routes)
        self._streets = cKDTree(s) if s is not None else None
        self._routes = cKDTree(r) if r is not None else None

    def distances(self, xy: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(distance to the nearest street centre line, to the nearest route), both capped."""
        xy = np.asarray(xy, float).reshape(-1, 2)
        out = []
        for tree, cap in ((self._streets, self.street_cap), (self._routes, self.route_cap)):
            if tree is None:
                out.append(np.full(len(xy), cap))
            else:
                out.append(np.minimum(tree.query(xy, distance_upper_bound=cap)[0], cap))
        return out[0], out[1]

    @property
    def has_routes(self) -> bool:
        return self._routes is not None

    def route_distance(self, xy: np.ndarray) -> np.ndarray:
        """Uncapped distance to the nearest route (its samples are ROUTE_SAMPLE apart: at most half that more)."""
        return self._routes.query(np.asarray(xy, float).reshape(-1, 2))[0] - ROUTE_SAMPLE / 2

    def route_factor(self, d_route):
        """1 where kerbs have their full height, 0 within route_clearance of a route."""
        c = self.cfg
        return np.clip((np.asarray(d_route, float) - c.route_clearance) / max(c.kerb_ramp, 1e-9), 0.0, 1.0)

    def offset_low(self, d):
        """Carriageway side of the kerb: 0, then the gutter falling towards the kerb."""
        c = self.cfg
        return -c.gutter_depth * np.clip((np.asarray(d, float) - self.tau_gutter) / max(c.gutter_width, 1e-9), 0, 1)

    def offset_high(self, d):
        """Sidewalk side: the kerb top, rising with the sidewalk's cross-fall, then the lawn back to 0."""
        c = self.cfg
        d = np.asarray(d, float)
        top = c.kerb_height - c.gutter_depth
        side = top + c.sidewalk_cross_fall * np.clip(d - self.tau_kerb, 0.0, c.sidewalk_width)
        end = top + c.sidewalk_cross_fall * c.sidewalk_width
        fade = end * np.clip(1.0 - (d - self.tau_sidewalk) / max(c.lawn_fade, 1e-9), 0.0, 1.0)
        return np.where(d <= self.tau_sidewalk, side, fade)

    def offset(self, d_street, d_route, high):
        return self.route_factor(d_route) * np.where(high, self.offset_high(d_street), self.offset_low(d_street))

    def height(self, x, y):
        """The mean ground height (terrain + street profile, without texture) at points."""
        x, y = np.asarray(x, float), np.asarray(y, float)
        ds, dr = self.distances(np.c_[x.ravel(), y.ravel()])
        z = self.terrain.height(x.ravel(), y.ravel()) + self.offset(ds, dr, ds >= self.tau_kerb)
        return z.reshape(x.shape)


# ---------------------------------------------------------------- the mesh

_ATTRS = ("x", "y", "ds", "dr", "zt", "noise", "high")


def build_ground(mb: MeshBuilder, surface: GroundSurface, bounds, rng: np.random.Generator) -> dict:
    """Add the ground over bounds (xmin, ymin, xmax, ymax) to mb; returns triangle counts per part.

    Draws one standard normal per grid vertex (the texture) from rng, nothing else.
    """
    c = surface.cfg
    xmin, ymin, xmax, ymax = bounds
    step = float(c.grid_step)
    xs = np.arange(xmin, xmax + step, step)
    ys = np.arange(ymin, ymax + step, step)
    nx = len(xs)
    # The texture: one draw per vertex of the full grid, so every vertex the mesh keeps has
    # the height it has on the uniform grid.
    noise = rng.standard_normal(nx * len(ys))
    keys, T = _grid(xs, ys, c, surface.route_distance if surface.has_routes else None)
    x, y = xs[keys % nx], ys[keys // nx]
    ds, dr = surface.distances(np.c_[x, y])
    V = {"x": x, "y": y, "ds": ds, "dr": dr, "zt": surface.terrain.height(x, y),
         "noise": noise[keys], "high": (ds >= surface.tau_kerb).astype(float)}
    # Cut along the routes' lines first: the clearance (inside it every vertex is at the
    # terrain height, so the ground under the robot is, not only at grid vertices), the end of
    # the kerbs' ramp and the footpaths' edge. Then along the kerb (its vertices doubled: foot
    # and top; the kerb's edges are not cut again afterwards, so its face stays joined to the
    # ground), the gutter's and the sidewalk's edges. No triangle then spans a line of the profile.
    # Only the triangles that a line crosses take part (the cuts' pieces stay among them).
    route_lines = (c.route_clearance, c.route_clearance + c.kerb_ramp, c.footpath_half_width)
    street_lines = (surface.tau_kerb, surface.tau_gutter, surface.tau_sidewalk)
    active = _crossed(V["dr"], T, route_lines) | _crossed(V["ds"], T, street_lines)
    plain, T = T[~active], T[active]
    for tau in route_lines:
        V, T, _ = _cut(V, T, "dr", tau)
    V["high"] = (V["ds"] >= surface.tau_kerb).astype(float)
    V, T, kerb = _cut(V, T, "ds", surface.tau_kerb, double=True)
    V, T, _ = _cut(V, T, "ds", surface.tau_gutter)
    V, T, _ = _cut(V, T, "ds", surface.tau_sidewalk)
    T = np.concatenate([plain, T])
    z = _heights(V, surface)
    verts = np.stack([V["x"], V["y"], z], 1)
    mat = _materials(V, T, surface)
    counts = {}
    for m in (MAT_ASPHALT, MAT_PAVING, MAT_GRASS):
        sel = T[mat == m]
        if len(sel):
            _add_indexed(mb, verts, sel, m)
        counts[int(m)] = len(sel)
    if len(kerb):
        _add_indexed(mb, verts, kerb, MAT_PAVING)
    counts["kerb"] = len(kerb)
    return counts


def grid_cell_size(d_route, cfg: GroundConfig):
    """The ground's cell size at a distance from the nearest route: grid_step while one scan's
    neighbouring beams meet the ground closer than that, else the largest grid_step * 2**k not
    above their spacing d * beam_spacing (rad), at most max_grid_step."""
    d = np.asarray(d_route, float)
    if cfg.beam_spacing_deg <= 0 or cfg.max_grid_step <= cfg.grid_step:
        return np.full(d.shape, cfg.grid_step)
    spacing = np.maximum(d, 0.0) * np.deg2rad(cfg.beam_spacing_deg)
    k = np.floor(np.log2(np.maximum(spacing, cfg.grid_step) / cfg.grid_step))
    return cfg.grid_step * 2.0 ** np.minimum(k, _max_level(cfg))


def _max_level(cfg: GroundConfig) -> int:
    return int(np.floor(np.log2(max(cfg.max_grid_step, cfg.grid_step) / cfg.grid_step) + 1e-9))


def _grid(xs, ys, cfg: GroundConfig, route_distance):
    """The ground's cells on the lattice xs x ys: (lattice keys of the vertices used, triangles).

    Keys are iy * len(xs) + ix. A coarse cell with finer neighbours has their vertices on its
    edges and is a fan round its centre, so every edge is shared by exactly two triangles
    (watertight, no T-junctions); other cells are two triangles.
    """
    nx, ny = len(xs), len(ys)
    cells = _cells(_block_levels(xs, ys, cfg, route_distance), nx, ny, 2 ** _max_level(cfg))
    present = np.zeros(nx * ny, bool)  # the cells' corners
    for iy, ix, k in cells:
        m = 2 ** k
        for dy, dx in ((0, 0), (0, m), (m, m), (m, 0)):
            present[(iy + dy) * nx + ix + dx] = True
    tris = []
    for iy, ix, k in cells:
        m = 2 ** k
        a = iy * nx + ix
        plain = np.ones(len(a), bool)
        if k > 0 and len(a):
            # The cell's boundary ring, counter-clockwise from its lower-left corner.
            r = np.arange(m)
            ring_dy = np.r_[np.zeros(m), r, np.full(m, m), m - r].astype(np.int64)
            ring_dx = np.r_[r, np.full(m, m), m - r, np.zeros(m)].astype(np.int64)
            ring = a[:, None] + ring_dy[None] * nx + ring_dx[None]
            on = present[ring]
            plain = on.sum(1) == 4
            fan = np.flatnonzero(~plain)
            if fan.size:
                tris.append(_fans(ring[fan], on[fan], a[fan] + (m // 2) * (nx + 1)))
        a = a[plain]
        b, cc, d = a + m, a + m * (nx + 1), a + m * nx
        tris += [np.stack([a, b, cc], 1), np.stack([a, cc, d], 1)]
    T = np.concatenate(tris) if tris else np.zeros((0, 3), np.int64)
    used = np.zeros(nx * ny, bool)
    used[T.ravel()] = True
    return np.flatnonzero(used), (np.cumsum(used) - 1)[T]


def _block_levels(xs, ys, cfg: GroundConfig, route_distance) -> np.ndarray:
    """(blocks in y, blocks in x) level k (cells of grid_step * 2**k) of each full block of
    2**K x 2**K lattice cells, from its nearest point's distance to a route (grid_cell_size)."""
    B = 2 ** _max_level(cfg)
    nbx, nby = (len(xs) - 1) // B, (len(ys) - 1) // B
    if B == 1 or not nbx or not nby or route_distance is None:
        return np.zeros((nby, nbx), np.int64)
    step = float(xs[1] - xs[0])
    CX, CY = np.meshgrid(xs[0] + (np.arange(nbx) + 0.5) * B * step, ys[0] + (np.arange(nby) + 0.5) * B * step)
    d = route_distance(np.c_[CX.ravel(), CY.ravel()]) - B * step / np.sqrt(2)  # the block's nearest point
    return np.round(np.log2(grid_cell_size(d, cfg) / cfg.grid_step)).astype(np.int64).reshape(nby, nbx)


def _cells(level: np.ndarray, nx: int, ny: int, B: int) -> list:
    """Per level k: (iy, ix, k) of the lower-left lattice point of each cell; the lattice's
    remainder beyond the full blocks (top rows, right columns) has the finest cells."""
    cells = []
    for k in range(int(np.log2(B)) + 1):
        by, bx = np.nonzero(level == k)
        m = 2 ** k
        oy, ox = np.meshgrid(np.arange(0, B, m), np.arange(0, B, m), indexing="ij")
        cells.append(((by[:, None] * B + oy.ravel()[None]).ravel(), (bx[:, None] * B + ox.ravel()[None]).ravel(), k))
    ry, rx = np.meshgrid(np.arange(ny - 1), np.arange(nx - 1), indexing="ij")
    rest = (ry >= level.shape[0] * B) | (rx >= level.shape[1] * B)
    cells.append((ry[rest], rx[rest], 0))
    return cells


def _fans(ring: np.ndarray, on: np.ndarray, centre: np.ndarray) -> np.ndarray:
    """Triangles (centre, p, next p) over the vertices present on each cell's ring."""
    w = ring.shape[1]
    kept = np.flatnonzero(on.ravel())
    row = kept // w
    first = kept[np.searchsorted(row, row)]
    last = np.r_[row[1:] != row[:-1], True]
    nxt = np.r_[kept[1:], kept[:1]]
    nxt[last] = first[last]
    flat = ring.ravel()
    return np.stack([centre[row], flat[kept], flat[nxt]], 1)


def _heights(V: dict, surface: GroundSurface) -> np.ndarray:
    c = surface.cfg
    high = V["high"] > 0.5
    ds, dr = V["ds"], V["dr"]
    sigma = np.where(high, np.where((ds < surface.tau_sidewalk) | (dr < c.footpath_half_width),
                                    c.paving_roughness, c.grass_height_noise),
                     np.where(ds < surface.tau_gutter, c.asphalt_roughness, c.paving_roughness))
    return V["zt"] + surface.offset(ds, dr, high) + sigma * V["noise"]


def _materials(V: dict, T: np.ndarray, surface: GroundSurface) -> np.ndarray:
    """Per triangle from its centroid: asphalt, gutter / sidewalk / footpath paving, or grass."""
    c = surface.cfg

    def centroid(a):  # (column by column: much faster than a mean over an axis of length 3)
        return (a[T[:, 0]] + a[T[:, 1]] + a[T[:, 2]]) / 3

    ds, dr = centroid(V["ds"]), centroid(V["dr"])
    high = centroid(V["high"]) > 0.5
    low_mat = np.where(ds < surface.tau_gutter, MAT_ASPHALT, MAT_PAVING)
    high_mat = np.where((ds < surface.tau_sidewalk) | (dr < c.footpath_half_width), MAT_PAVING, MAT_GRASS)
    return np.where(high, high_mat, low_mat).astype(np.uint8)


def _add_indexed(mb: MeshBuilder, verts: np.ndarray, tris: np.ndarray, material: int):
    """Add the triangles with only the vertices they use (one material per MeshBuilder.add)."""
    used = np.zeros(len(verts), bool)
    used[tris.ravel()] = True
    index = np.cumsum(used) - 1
    mb.add(verts[used], index[tris], material)


def _crossed(field: np.ndarray, T: np.ndarray, taus) -> np.ndarray:
    """Per triangle: does one of the lines field = tau cross it (as _cut decides, a vertex on
    the line counting as beyond it)?"""
    a, b, c = field[T[:, 0]], field[T[:, 1]], field[T[:, 2]]
    lo, hi = np.minimum(np.minimum(a, b), c), np.maximum(np.maximum(a, b), c)
    out = np.zeros(len(T), bool)
    for tau in taus:
        out |= (lo < tau) & (hi >= tau)
    return out


def _cut(V: dict, T: np.ndarray, name: str, tau: float, double: bool = False):
    """Split every triangle that the line V[name] = tau crosses (the field is affine on a triangle).

    The crossing point on an edge is made once per edge, so both neighbours share it. With
    double=True each crossing point is made twice, at the low and the high side, and the
    vertical faces between the two copies are returned (the kerb's face).
    """
    ds = V[name]
    # A vertex exactly on the line would give zero-area slivers: nudge it to the far side.
    ds = np.where(ds == tau, tau + 1e-9, ds)
    V = {**V, name: ds}
    below = ds[T] < tau
    nb = below.sum(1)
    cross = (nb == 1) | (nb == 2)
    keep, Tc = T[~cross], T[cross]
    if not len(Tc):
        return V, T, np.zeros((0, 3), np.int64)
    bc = below[cross]
    lone_below = nb[cross] == 1
    lone = np.where(lone_below, np.argmax(bc, 1), np.argmin(bc, 1))
    r = np.arange(len(Tc))
    A, B, C = Tc[r, lone], Tc[r, (lone + 1) % 3], Tc[r, (lone + 2) % 3]
    k = len(Tc)
    edges = np.sort(np.concatenate([np.stack([A, B], 1), np.stack([C, A], 1)]), axis=1)
    n = len(ds)
    key = edges[:, 0].astype(np.int64) * n + edges[:, 1]
    ukey, inv = np.unique(key, return_inverse=True)
    ei, ej = ukey // n, ukey % n
    t = (tau - ds[ei]) / (ds[ej] - ds[ei])
    new = {a: V[a][ei] + t * (V[a][ej] - V[a][ei]) for a in _ATTRS}
    new[name] = np.full(len(ukey), tau)
    m = len(ukey)
    if double:
        lo = {**new, "high": np.zeros(m)}
        hi = {**new, "high": np.ones(m)}
        V = {a: np.concatenate([V[a], lo[a], hi[a]]) for a in _ATTRS}
        p_lo, p_hi = n + np.arange(m), n + m + np.arange(m)
    else:
        V = {a: np.concatenate([V[a], new[a]]) for a in _ATTRS}
        p_lo = p_hi = n + np.arange(m)
    ab, ca = inv[:k], inv[k:]
    # The lone vertex's side gets a triangle, the other side a quad (two triangles).
    lone_p = np.where(lone_below[:, None], np.stack([p_lo[ab], p_lo[ca]], 1), np.stack([p_hi[ab], p_hi[ca]], 1))
    rest_p = np.where(lone_below[:, None], np.stack([p_hi[ab], p_hi[ca]], 1), np.stack([p_lo[ab], p_lo[ca]], 1))
    pieces = [keep,
              np.stack([A, lone_p[:, 0], lone_p[:, 1]], 1),
              np.stack([rest_p[:, 0], B, C], 1),
              np.stack([rest_p[:, 0], C, rest_p[:, 1]], 1)]
    faces = np.zeros((0, 3), np.int64)
    if double:
        faces = np.concatenate([np.stack([p_lo[ab], p_lo[ca], p_hi[ca]], 1),
                                np.stack([p_lo[ab], p_hi[ca], p_hi[ab]], 1)])
    return V, np.concatenate(pieces), faces
