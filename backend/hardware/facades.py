"""Facades that are not ideal planes: windows in reveals, sills, frames, doors, downpipes, plinths.

A mapped wall stays CLASS_WALL in the plane the map gives; it becomes rectangles around a
grid of openings. Behind each opening, set back into the building, are its reveal (the
jambs and head, CLASS_WALL) and its pane (MAT_GLASS, CLASS_WALL, `behind` = the depth of the
room behind it, for the range model) or door leaf. What protrudes is CLASS_OTHER (not in
the map): window sills, frames, downpipes and the plinth.

Defaults and their sources (ranges in brackets):
- storeys every 2.9-3.3 m (per building): storey heights of residential and office
  buildings 2.75-3.5 m (clear room height >= 2.40-2.50 m by the Landesbauordnungen plus
  slab and floor);
- windows 1.2-1.6 m wide (per facade), 1.25-1.5 m high, their sills 0.85-1.0 m above the
  floor: the DIN 4172 modular sizes (1.26 / 1.51 m) and the Landesbauordnungen's minimum
  parapet of 0.80-0.90 m; their axes 2.4-3.6 m apart (per facade): structural grids of
  2.50-3.75 m (multiples of the 1.25 m module); at least 0.8 m of wall at a facade's ends
  and 0.6 m between windows (design), window heads >= 0.6 m below the wall's top (lintel,
  ring beam, parapet);
- window reveals 10-25 cm deep (per building: the window's position in the wall); rooms
  2-8 m deep behind each pane (per window);
- window frames 6 cm wide and 7 cm deep around the pane (uPVC / aluminium profiles 60-90 mm
  deep), a mullion in windows wider than 1.4 m (two casements);
- window sills 3-6 cm in front of the wall (per building; Fachregeln des Klempnerhandwerks /
  sill manufacturers: 30-50 mm projection with a drip edge), 4 cm thick, 2 cm into the
  wall at each side; aluminium (60 %) or concrete;
- doors (on 40 % of the facades longer than 6 m, in place of a ground-floor window) 1.0-2.0 m
  wide and 2.1-2.3 m high (DIN 18101: single leaves 0.885-1.26 m, double 1.76-2.01 m, clear
  heights 2.01-2.135 m, plus frame), recessed 0.2-0.5 m, their threshold 2 cm above the
  ground (DIN 18040-1: <= 2 cm), half of them glazed;
- downpipes 8-10 cm in diameter (DIN EN 12056-3 / DIN 1986-100: DN 80-100 for roof areas up
  to ~150 m2 each), 3 cm off the wall (pipe clamps 2-4 cm), one per facade longer than 6 m
  and one more every 20 m of facade (gutter runs of at most 10-15 m to an outlet), in the
  wall between windows;
- plinths 0.3-0.8 m high above the highest ground along the building (per building; DIN 18533
  splash zone >= 0.30 m), 2-5 cm in front of the wall; the ground floor starts on top of them;
- dark facades (brick, cladding: MAT_DARK) on 25 % of the buildings, plaster on the rest
  (design choice).
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass

import numpy as np

from .materials import MAT_CONCRETE, MAT_DARK, MAT_GLASS, MAT_METAL, MAT_PLASTER
from .world import _BOX_TRIS, MeshBuilder


@dataclass(frozen=True)
class FacadeConfig:
    """Openings, reveals and what protrudes from the walls (sources: module docstring)."""

    storey_height: tuple[float, float] = (2.9, 3.3)  # m, per building
    window_width: tuple[float, float] = (1.2, 1.6)  # m, per facade
    window_height: tuple[float, float] = (1.25, 1.5)  # m, per building
    sill_height: tuple[float, float] = (0.85, 1.0)  # m above the floor, per building
    window_spacing: tuple[float, float] = (2.4, 3.6)  # m between window axes, per facade
    end_margin: float = 0.8  # m of wall at least at a facade's ends
    min_pier: float = 0.6  # m of wall at least between two openings
    parapet: float = 0.6  # m from the top window's head to the wall's top, at least
    min_facade_length: float = 2.6  # m, shorter walls stay plain
    reveal_depth: tuple[float, float] = (0.10, 0.25)  # m, per building
    room_depth: tuple[float, float] = (2.0, 8.0)  # m behind a pane, per window
    frame_width: float = 0.06  # m, visible face of the window frame
    frame_depth: float = 0.07  # m, profile depth (the pane in its middle)
    mullion_min_width: float = 1.4  # m, wider windows have a mullion
    sill_projection: tuple[float, float] = (0.03, 0.06)  # m in front of the wall, per building
    sill_thickness: float = 0.04  # m
    sill_side_overhang: float = 0.02  # m into the wall at each side
    metal_sill_rate: float = 0.6  # aluminium sills, else concrete (per building)
    door_rate: float = 0.4  # per facade of at least door_min_facade
    door_min_facade: float = 6.0  # m
    door_width: tuple[float, float] = (1.0, 2.0)  # m
    door_height: tuple[float, float] = (2.1, 2.3)  # m
    door_recess: tuple[float, float] = (0.2, 0.5)  # m
    door_step: float = 0.02  # m, threshold above the ground
    door_glass_rate: float = 0.5  # glazed door leaves, else dark
    downpipe_diameter: tuple[float, float] = (0.08, 0.10)  # m, per building
    downpipe_gap: float = 0.03  # m between the wall and the pipe
    downpipe_spacing: float = 20.0  # m of facade per further downpipe
    downpipe_min_facade: float = 6.0  # m
    plinth_height: tuple[float, float] = (0.3, 0.8)  # m above the highest ground, per building
    plinth_projection: tuple[float, float] = (0.02, 0.05)  # m in front of the wall, per building
    dark_facade_rate: float = 0.25  # buildings with a dark facade


@dataclass
class FacadeStyle:
    """What is the same all round one building (drawn once per building)."""

    storey: float
    window_height: float
    sill_height: float
    reveal: float
    plinth_height: float
    plinth_projection: float
    sill_projection: float
    downpipe_radius: float
    wall_material: int
    sill_material: int
    floor0: float  # z of the ground floor (the plinth's top)


@dataclass
class Opening:
    """A window or door of one wall, in the wall's frame: u along the wall, z up, depth into the building."""

    u0: float
    u1: float
    zb: float
    zt: float
    depth: float  # of the pane / door leaf behind the wall's plane
    behind: float  # room depth behind the pane / leaf
    kind: str  # "window" or "door"
    material: int  # of the pane / leaf


class FacadeBuilder:
    """Builds the walls of buildings with openings; ground_z(x, y) is the ground's mean height.

    Every draw comes from rng. `openings` records, per building index (in build order) and wall
    index, the openings made (for tests and statistics).
    """

    def __init__(self, cfg: FacadeConfig, ground_z, rng: np.random.Generator):
        self.cfg, self.ground_z, self.rng = cfg, ground_z, rng
        self.openings: list[list[list[Opening]]] = []

    def style(self, walls_xy: np.ndarray) -> FacadeStyle:
        """Draw one building's style; walls_xy (S, 4) gives the ground along its walls."""
        c, rng = self.cfg, self.rng
        storey = rng.uniform(*c.storey_height)
        win_h = rng.uniform(*c.window_height)
        sill_h = rng.uniform(*c.sill_height)
        reveal = rng.uniform(*c.reveal_depth)
        plinth_h = rng.uniform(*c.plinth_height)
        plinth_p = rng.uniform(*c.plinth_projection)
        sill_p = rng.uniform(*c.sill_projection)
        pipe_r = rng.uniform(*c.downpipe_diameter) / 2
        wall_mat = MAT_DARK if rng.random() < c.dark_facade_rate else MAT_PLASTER
        sill_mat = MAT_METAL if rng.random() < c.metal_sill_rate else MAT_CONCRETE
        pts = _along(walls_xy, 1.0)
        floor0 = float(np.max(self.ground_z(pts[:, 0], pts[:, 1]))) + plinth_h
        return FacadeStyle(storey, win_h, sill_h, reveal, plinth_h, plinth_p, sill_p, pipe_r,
                           wall_mat, sill_mat, floor0)

    def begin_building(self, walls_xy: np.ndarray) -> FacadeStyle:
        self.openings.append([])
        self._feet = self._wall_feet(walls_xy)
        return self.style(walls_xy)

    def _wall_feet(self, walls_xy: np.ndarray) -> list:
        """Per wall (p, q, lowest ground along it), the ground looked up for all walls at once."""
        walls = [(np.asarray(w[:2], float), np.asarray(w[2:], float)) for w in np.asarray(walls_xy, float).reshape(-1, 4)]
        pts, n = [], []
        for p, q in walls:
            L = float(np.hypot(*(q - p)))
            xy = _foot_points(p, q, L) if L >= 1e-9 else np.zeros((0, 2))
            pts.append(xy)
            n.append(len(xy))
        if not walls:
            return []
        xy = np.concatenate(pts)
        z = np.asarray(self.ground_z(xy[:, 0], xy[:, 1]), float).reshape(-1)
        starts = np.cumsum(n) - n
        return [(p, q, float(np.min(z[a: a + k])) if k else None) for (p, q), a, k in zip(walls, starts, n)]

    def wall(self, walls: MeshBuilder, other: MeshBuilder, style: FacadeStyle, p, q, n, z0: float, z1: float):
        """One wall from p to q (outward normal n), from z0 to z1, with its openings and fittings."""
        p, q, n = np.asarray(p, float), np.asarray(q, float), np.asarray(n, float)
        L = float(np.hypot(*(q - p)))
        c = self.cfg
        if L < 1e-9:
            self.openings[-1].append([])
            return
        fr = _WallFrame(p, (q - p) / L, n)
        openings = self._layout(fr, L, style, z1) if L >= c.min_facade_length else []
        self.openings[-1].append(openings)
        _wall_surface(walls, fr, L, z0, z1, openings, style.wall_material)
        if openings:
            _reveals(walls, fr, openings, style.wall_material)
            for mat in sorted({o.material for o in openings}):
                sel = [o for o in openings if o.material == mat]
                # behind: the room's depth, for glass only (materials.Hits: 0 for other surfaces)
                fr.quads(walls, [(o.u0, o.zb, o.depth, o.u1, o.zt) for o in sel], mat,
                         behind=np.array([o.behind if mat == MAT_GLASS else 0.0 for o in sel], np.float32))
            self._fittings(other, fr, openings, style)
        self._plinth(other, fr, L, style, [o for o in openings if o.kind == "door"],
                     self._foot(len(self.openings[-1]) - 1, p, q, L))
        if L >= c.downpipe_min_facade:
            self._downpipes(other, fr, L, style, openings, z1)

    # ------------------------------------------------------------ layout

    def _layout(self, fr, L: float, st: FacadeStyle, z1: float) -> list[Opening]:
        c, rng = self.cfg, self.rng
        w = rng.uniform(*c.window_width)
        spacing = max(rng.uniform(*c.window_spacing), w + c.min_pier)
        room = L - 2 * c.end_margin
        n_cols = int(np.floor((room - w) / spacing)) + 1 if room >= w else 0
        centres = L / 2 + (np.arange(n_cols) - (n_cols - 1) / 2) * spacing
        rows = []
        k = 0
        while True:
            zb = st.floor0 + k * st.storey + st.sill_height
            if zb + st.window_height > z1 - c.parapet:
                break
            rows.append(zb)
            k += 1
        grid = {(j, r): Opening(cu - w / 2, cu + w / 2, zb, zb + st.window_height, st.reveal,
                                rng.uniform(*c.room_depth), "window", MAT_GLASS)
                for j, cu in enumerate(centres) for r, zb in enumerate(rows)}
        if n_cols and L >= c.door_min_facade and rng.random() < c.door_rate:
            j = int(rng.integers(n_cols))
            cu = float(centres[j])
            wd = rng.uniform(*c.door_width)
            # Keep a pier to the neighbouring windows and to the wall's ends.
            wd = min(wd, 2 * (spacing - w / 2 - c.min_pier), 2 * (cu - 0.3), 2 * (L - cu - 0.3))
            x, y = fr.xy(cu)
            zb = float(self.ground_z(x, y)) + c.door_step
            zt = zb + rng.uniform(*c.door_height)
            first_above = rows[1] if len(rows) > 1 else z1 - c.parapet
            glazed = rng.random() < c.door_glass_rate
            depth, behind = rng.uniform(*c.door_recess), rng.uniform(*c.room_depth)
            if wd >= 0.8 and zt <= first_above - c.min_pier:
                grid.pop((j, 0), None)
                grid[(j, -1)] = Opening(cu - wd / 2, cu + wd / 2, zb, zt, depth, behind, "door",
                                        MAT_GLASS if glazed else MAT_DARK)
        return list(grid.values())

    # ------------------------------------------------------------ what protrudes (CLASS_OTHER)

    def _fittings(self, other: MeshBuilder, fr, openings: list[Opening], st: FacadeStyle):
        """Frames around the panes (and door leaves) and, below each window, its sill."""
        c = self.cfg
        fw, fd, s = c.frame_width, c.frame_depth, c.sill_side_overhang
        frames, sills = [], []
        for o in openings:
            d0, d1 = o.depth - fd / 2, o.depth + fd / 2
            boxes = [(o.u0, o.u0 + fw, o.zb, o.zt), (o.u1 - fw, o.u1, o.zb, o.zt),
                     (o.u0 + fw, o.u1 - fw, o.zt - fw, o.zt)]
            if o.kind == "window":
                boxes.append((o.u0 + fw, o.u1 - fw, o.zb, o.zb + fw))
                if o.u1 - o.u0 > c.mullion_min_width:
                    um = 0.5 * (o.u0 + o.u1)
                    boxes.append((um - fw / 2, um + fw / 2, o.zb + fw, o.zt - fw))
                sills.append((o.u0 - s, o.u1 + s, o.zb - c.sill_thickness, o.zb, -st.sill_projection, d0))
            frames += [(u0, u1, zb, zt, d0, d1) for u0, u1, zb, zt in boxes]
        fr.boxes(other, frames, MAT_METAL)
        fr.boxes(other, sills, st.sill_material)

    def _foot(self, index: int, p, q, L: float) -> float:
        """The lowest ground along wall `index` (from p to q): begin_building's look-up, else made now."""
        feet = getattr(self, "_feet", [])
        if index < len(feet) and np.array_equal(feet[index][0], p) and np.array_equal(feet[index][1], q):
            return feet[index][2]
        xy = _foot_points(p, q, L)
        return float(np.min(self.ground_z(xy[:, 0], xy[:, 1])))

    def _plinth(self, other: MeshBuilder, fr, L: float, st: FacadeStyle, doors: list[Opening], foot: float):
        """A band at the wall's foot, interrupted by doors; it runs past the wall's ends to close corners."""
        pr = st.plinth_projection
        z_lo = foot - 0.3
        spans, u = [], -pr
        for d in sorted(doors, key=lambda o: o.u0):
            if d.u0 > u:
                spans.append((u, d.u0))
            u = max(u, d.u1)
        if L + pr > u:
            spans.append((u, L + pr))
        fr.boxes(other, [(a, b, z_lo, st.floor0, -pr, 0.0) for a, b in spans if b - a > 1e-6], MAT_CONCRETE)

    def _downpipes(self, other: MeshBuilder, fr, L: float, st: FacadeStyle, openings, z1: float):
        """Downpipes in the wall between openings: one near an end, more every downpipe_spacing."""
        c, r = self.cfg, st.downpipe_radius
        n = 1 + int(L // c.downpipe_spacing)
        ends = (0.35, L - 0.35)
        if n == 1:
            targets = [ends[int(self.rng.integers(2))]]
        else:
            targets = list(np.linspace(*ends, n))
        for target in targets:
            u = _free_position(target, L, [(o.u0, o.u1) for o in openings], r + 0.05)
            if u is None:
                continue
            x, y = fr.xy(u) + fr.n * (c.downpipe_gap + r)
            zg = float(self.ground_z(x, y))
            other.prism(x, y, zg - 0.1, z1 - 0.05, r, sides=8, material=MAT_METAL)


# ---------------------------------------------------------------- geometry in a wall's frame

class _WallFrame:
    """Points of one wall: u along it from p, z up, depth into the building (against n)."""

    def __init__(self, p, u, n):
        self.p, self.u, self.n = p, u, n
        self.yaw = float(np.arctan2(u[1], u[0]))

    def xy(self, u):
        u = np.asarray(u, float)
        return self.p + u[..., None] * self.u

    def point(self, u, z, depth):
        u, z, depth = np.broadcast_arrays(*(np.asarray(a, float) for a in (u, z, depth)))
        xy = self.p + u[..., None] * self.u - depth[..., None] * self.n
        return np.concatenate([xy, z[..., None]], -1)

    def quads(self, mb: MeshBuilder, rects, material, behind=0.0):
        """Rectangles (u0, z0, depth, u1, z1) parallel to the wall at the given depth."""
        if not rects:
            return
        R = np.asarray(rects, float)
        u0, z0, d, u1, z1 = R.T
        corners = np.stack([self.point(u0, z0, d), self.point(u1, z0, d), self.point(u1, z1, d),
                            self.point(u0, z1, d)], 1)
        _add_quads(mb, corners, material, behind)

    def boxes(self, mb: MeshBuilder, spans, material):
        """Boxes (u0, u1, z0, z1, depth0, depth1), axis-aligned in the wall's frame."""
        if not spans:
            return
        S = np.asarray(spans, float)
        u0, u1, z0, z1, d0, d1 = S.T
        k = len(S)
        # Corners in MeshBuilder.box's order (x fastest, then y, then z): x = u, y = depth
        # (the box's y axis is left of u, into a counter-clockwise outline).
        uu = np.stack([u0, u1] * 4, 1)
        dd = np.stack([d0, d0, d1, d1] * 2, 1)
        zz = np.stack([z0] * 4 + [z1] * 4, 1)
        v = self.point(uu, zz, dd).reshape(-1, 3)
        tris = (_BOX_TRIS[None] + 8 * np.arange(k)[:, None, None]).reshape(-1, 3)
        mb.add(v, tris, material)


def _add_quads(mb: MeshBuilder, corners: np.ndarray, material, behind=0.0):
    k = len(corners)
    tris = (np.array([[0, 1, 2], [0, 2, 3]])[None] + 4 * np.arange(k)[:, None, None]).reshape(-1, 3)
    b = np.repeat(np.broadcast_to(np.asarray(behind, np.float32), (k,)), 2)
    mb.add(corners.reshape(-1, 3), tris, material, behind=b)


def _wall_surface(mb: MeshBuilder, fr: _WallFrame, L: float, z0: float, z1: float, openings, material):
    """The wall's plane minus its openings, as rectangles in vertical slabs between opening edges."""
    cuts = np.unique(np.r_[0.0, L, [o.u0 for o in openings], [o.u1 for o in openings]])
    rects = []
    for a, b in itertools.pairwise(cuts):
        holes = sorted((o.zb, o.zt) for o in openings if o.u0 <= a + 1e-9 and o.u1 >= b - 1e-9)
        z = z0
        for zb, zt in holes:
            if zb > z:
                rects.append((a, z, 0.0, b, zb))
            z = max(z, zt)
        if z1 > z:
            rects.append((a, z, 0.0, b, z1))
    fr.quads(mb, rects, material)


def _reveals(mb: MeshBuilder, fr: _WallFrame, openings: list[Opening], material):
    """Jambs and head of every opening (and, for doors, the recess floor; a window's sill covers
    its bottom) from the wall's plane to the opening's depth."""
    O = np.array([(o.u0, o.u1, o.zb, o.zt, o.depth) for o in openings], float)
    u0, u1, zb, zt, d = O.T
    zero = np.zeros(len(O))

    def quad(ua, za, ub, zb_):  # from (ua, za) to (ub, zb_) at the plane, back to the opening's depth
        return np.stack([fr.point(ua, za, zero), fr.point(ua, za, d), fr.point(ub, zb_, d), fr.point(ub, zb_, zero)], 1)

    quads = [quad(u0, zb, u0, zt), quad(u1, zb, u1, zt), quad(u0, zt, u1, zt)]
    door = np.array([o.kind == "door" for o in openings])
    if door.any():
        quads.append(quad(u0, zb, u1, zb)[door])
    _add_quads(mb, np.concatenate(quads), material)


def _free_position(target: float, L: float, spans, half: float):
    """The position nearest target (within [half, L - half]) at least half away from every span."""
    lo, hi = half, L - half
    if hi < lo:
        return None
    cands = [min(max(target, lo), hi)]
    for a, b in spans:
        cands += [a - half, b + half]
    u = np.asarray(cands, float)
    S = np.asarray(spans, float).reshape(-1, 2)
    clear = (u[:, None] <= S[None, :, 0] - half + 1e-9) | (u[:, None] >= S[None, :, 1] + half - 1e-9)
    ok = np.flatnonzero((lo <= u) & (u <= hi) & clear.all(1))
    return float(u[ok[np.argmin(np.abs(u[ok] - target))]]) if ok.size else None  # the first nearest, as min()


def _foot_points(p: np.ndarray, q: np.ndarray, L: float) -> np.ndarray:
    """Where a wall's plinth looks up the ground: about every metre from p to q."""
    return p + np.linspace(0.0, L, max(2, int(L) + 2))[..., None] * ((q - p) / L)


def _along(walls_xy: np.ndarray, step: float) -> np.ndarray:
    out = []
    for x1, y1, x2, y2 in np.asarray(walls_xy, float).reshape(-1, 4):
        k = max(1, int(np.hypot(x2 - x1, y2 - y1) / step))
        f = np.linspace(0, 1, k + 1)[:, None]
        out.append(np.array([x1, y1]) + f * np.array([x2 - x1, y2 - y1]))
    return np.concatenate(out)
