"""A simulated urban world: terrain, extruded buildings, and the clutter a cadastre map lacks.

The world is a set of triangle meshes in the map frame, one per true point class
(ground / wall / other), ray cast with Open3D's Embree-backed RaycastingScene. Mapped
building walls are the only CLASS_WALL surfaces; balconies, porches, trees, hedges,
cars, poles and fences are CLASS_OTHER and absent from the map MCL gets.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from ..dataset import CLASS_GROUND, CLASS_OTHER, CLASS_WALL, ReferenceMap
from .materials import MAT_ASPHALT, MAT_CONCRETE, MAT_PLASTER, Hits

# ---------------------------------------------------------------- terrain

@dataclass
class Terrain:
    """Height z(x, y): a gentle tilt and undulation plus smooth hills / steps (elevation changes)."""

    slope: tuple[float, float] = (0.004, -0.003)  # dz/dx, dz/dy
    waves: list[tuple[float, float, float, float]] = field(default_factory=list)  # amp, kx, ky, phase
    hills: list[tuple[float, float, float, float, float]] = field(default_factory=list)  # cx, cy, height, r_flat, r_edge

    def height(self, x, y):
        x, y = np.asarray(x, float), np.asarray(y, float)
        z = self.slope[0] * x + self.slope[1] * y
        for a, kx, ky, ph in self.waves:
            z = z + a * np.sin(kx * x + ky * y + ph)
        for cx, cy, h, r0, r1 in self.hills:
            d = np.hypot(x - cx, y - cy)
            u = np.clip((d - r0) / max(r1 - r0, 1e-9), 0.0, 1.0)
            z = z + h * 0.5 * (1.0 + np.cos(np.pi * u))  # flat top, cosine flanks
        return z

    def gradient(self, x, y, h=0.25):
        gx = (self.height(x + h, y) - self.height(x - h, y)) / (2 * h)
        gy = (self.height(x, y + h) - self.height(x, y - h)) / (2 * h)
        return gx, gy


# ---------------------------------------------------------------- mesh building blocks

class MeshBuilder:
    """Collects triangles into one mesh (vertices float32, triangles uint32), each with a material.

    material: MAT_* of the triangles added (None: the builder's default); behind: for glass,
    the distance from the pane to what lies behind it in the room (m), per triangle or one value.
    """

    def __init__(self, material: int = MAT_CONCRETE):
        self._v, self._t, self._n = [], [], 0
        self._mat, self._behind = [], []
        self.default_material = int(material)

    def add(self, verts, tris, material: int | None = None, behind=0.0):
        verts = np.asarray(verts, float).reshape(-1, 3)
        tris = np.asarray(tris, np.int64).reshape(-1, 3)
        self._v.append(verts)
        self._t.append(tris + self._n)
        self._n += len(verts)
        self._mat.append(np.full(len(tris), self.default_material if material is None else int(material), np.uint8))
        self._behind.append(np.broadcast_to(np.asarray(behind, np.float32), (len(tris),)).copy())

    def n_triangles(self) -> int:
        return int(sum(len(t) for t in self._t))

    def materials(self) -> tuple[np.ndarray, np.ndarray]:
        """Per triangle: material code (uint8) and distance behind glass (float32)."""
        if not self._mat:
            return np.zeros(0, np.uint8), np.zeros(0, np.float32)
        return np.concatenate(self._mat), np.concatenate(self._behind)

    def quad(self, a, b, c, d, material: int | None = None, behind=0.0):
        self.add([a, b, c, d], [[0, 1, 2], [0, 2, 3]], material, behind)

    def box(self, center, size, yaw=0.0, material: int | None = None):
        """Axis box of size (l, w, h) centred at (x, y, z_bottom + h/2), turned by yaw."""
        lx, ly, lz = np.asarray(size, float) / 2
        corners = np.array([[sx * lx, sy * ly, sz * lz] for sz in (-1, 1) for sy in (-1, 1) for sx in (-1, 1)])
        c, s = np.cos(yaw), np.sin(yaw)
        R = np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])
        self.add(corners @ R.T + np.asarray(center, float), _BOX_TRIS, material)

    def prism(self, x, y, z0, z1, radius, sides=8, material: int | None = None):
        """Vertical n-gon prism (poles, trunks)."""
        a = np.arange(sides) * 2 * np.pi / sides
        ring = np.stack([x + radius * np.cos(a), y + radius * np.sin(a)], 1)
        v = np.concatenate([np.c_[ring, np.full(sides, z0)], np.c_[ring, np.full(sides, z1)]])
        tris = []
        for i in range(sides):
            j = (i + 1) % sides
            tris += [[i, j, sides + j], [i, sides + j, sides + i]]
        tris += [[sides, sides + i, sides + i + 1] for i in range(1, sides - 1)]
        self.add(v, tris, material)

    def blob(self, center, radii, material: int | None = None):
        """Ellipsoid (tree crowns, bushes) from a unit icosphere."""
        self.add(_ICO_V * np.asarray(radii, float) + np.asarray(center, float), _ICO_T, material)

    def arrays(self):
        if not self._v:
            return np.zeros((0, 3), np.float32), np.zeros((0, 3), np.uint32)
        return np.concatenate(self._v).astype(np.float32), np.concatenate(self._t).astype(np.uint32)


_BOX_TRIS = np.array([[0, 2, 1], [1, 2, 3], [4, 5, 6], [5, 7, 6], [0, 1, 4], [1, 5, 4],
                      [2, 6, 3], [3, 6, 7], [0, 4, 2], [2, 4, 6], [1, 3, 5], [3, 7, 5]])


def _icosphere(subdiv=1):
    t = (1 + 5 ** 0.5) / 2
    v = np.array([[-1, t, 0], [1, t, 0], [-1, -t, 0], [1, -t, 0], [0, -1, t], [0, 1, t], [0, -1, -t], [0, 1, -t],
                  [t, 0, -1], [t, 0, 1], [-t, 0, -1], [-t, 0, 1]], float)
    f = [[0, 11, 5], [0, 5, 1], [0, 1, 7], [0, 7, 10], [0, 10, 11], [1, 5, 9], [5, 11, 4], [11, 10, 2], [10, 7, 6],
         [7, 1, 8], [3, 9, 4], [3, 4, 2], [3, 2, 6], [3, 6, 8], [3, 8, 9], [4, 9, 5], [2, 4, 11], [6, 2, 10],
         [8, 6, 7], [9, 8, 1]]
    verts = list(v / np.linalg.norm(v, axis=1, keepdims=True))
    for _ in range(subdiv):
        cache, nf = {}, []

        def mid(a, b, cache=cache):
            k = (min(a, b), max(a, b))
            if k not in cache:
                m = verts[a] + verts[b]
                verts.append(m / np.linalg.norm(m))
                cache[k] = len(verts) - 1
            return cache[k]
        for a, b, c in f:
            ab, bc, ca = mid(a, b), mid(b, c), mid(c, a)
            nf += [[a, ab, ca], [b, bc, ab], [c, ca, bc], [ab, bc, ca]]
        f = nf
    return np.array(verts), np.array(f)


_ICO_V, _ICO_T = _icosphere(1)


# ---------------------------------------------------------------- the world

@dataclass
class Building:
    outline: np.ndarray | None  # (K, 2) true corners, closed implicitly, counter-clockwise
    height: float
    segments: np.ndarray | None = None  # (S, 4) walls when the map gives no closed outline

    def walls(self) -> np.ndarray:
        """(S, 4) wall segments x1 y1 x2 y2."""
        if self.outline is not None:
            return np.c_[self.outline, np.roll(self.outline, -1, axis=0)]
        return np.asarray(self.segments, float)

    def corners(self) -> np.ndarray:
        w = self.walls()
        return self.outline if self.outline is not None else np.concatenate([w[:, :2], w[:, 2:]])


@dataclass
class World:
    terrain: Terrain
    buildings: list[Building]
    ground: MeshBuilder
    walls: MeshBuilder
    other: MeshBuilder
    reference_map: ReferenceMap  # what MCL gets: outlines with survey noise
    bounds: tuple[float, float, float, float]  # xmin, ymin, xmax, ymax
    _scene: object = None
    _classes: np.ndarray | None = None
    _materials: dict | None = None  # geometry id -> (per-triangle material, per-triangle behind)
    _material_base: np.ndarray | None = None  # geometry id -> its first row in _material_table
    _material_table: tuple | None = None  # (material, behind) of every triangle of every geometry

    def scene(self):
        if self._scene is None:
            import open3d as o3d

            scene = o3d.t.geometry.RaycastingScene()
            classes, materials = {}, {}
            for mesh, cls in ((self.ground, CLASS_GROUND), (self.walls, CLASS_WALL), (self.other, CLASS_OTHER)):
                v, t = mesh.arrays()
                if len(t):
                    gid = scene.add_triangles(o3d.core.Tensor(v), o3d.core.Tensor(t))
                    classes[gid] = cls
                    materials[gid] = mesh.materials()
            self._materials = materials
            lut = np.zeros(max(classes) + 2, np.uint8)
            for gid, cls in classes.items():
                lut[gid] = cls
            # Every geometry's per-triangle materials in one table: geometry g's triangle p is at base[g] + p.
            base = np.zeros(len(lut), np.int64)
            mats, behinds, n0 = [np.zeros(1, np.uint8)], [np.zeros(1, np.float32)], 1  # entry 0: no hit
            for g, (mat, behind) in materials.items():
                base[g] = n0
                mats.append(mat)
                behinds.append(behind)
                n0 += len(mat)
            self._material_base = base
            self._material_table = (np.concatenate(mats), np.concatenate(behinds))
            self._scene, self._classes = scene, lut
        return self._scene

    def cast(self, rays: np.ndarray):
        """Distances (inf: no hit) and true classes (0: none) for (N, 6) rays with unit directions."""
        import open3d as o3d

        scene = self.scene()
        ans = scene.cast_rays(o3d.core.Tensor(np.ascontiguousarray(rays, np.float32)))
        t = ans["t_hit"].numpy().astype(np.float64)
        gid = ans["geometry_ids"].numpy().astype(np.int64)
        hit = np.isfinite(t)
        cls = np.zeros(len(t), np.uint8)
        cls[hit] = self._classes[gid[hit]]
        return t, cls

    def cast_hits(self, rays: np.ndarray) -> Hits:
        """Per ray the first surface: distance, class, incidence and material (see materials.Hits)."""
        import open3d as o3d

        scene = self.scene()
        ans = scene.cast_rays(o3d.core.Tensor(np.ascontiguousarray(rays, np.float32)))
        t = ans["t_hit"].numpy().astype(np.float64)
        gid = ans["geometry_ids"].numpy().astype(np.int64)
        prim = ans["primitive_ids"].numpy().astype(np.int64)
        normal = ans["primitive_normals"].numpy().astype(np.float64)
        hit = np.isfinite(t)
        gid = np.where(hit, gid, 0)
        d = np.asarray(rays, float)[:, 3:6]
        # |d . n|, the terms added as np.einsum("ij,ij->i") adds them (bit for bit)
        cos = np.abs((d[:, 0] * normal[:, 0] + d[:, 2] * normal[:, 2]) + d[:, 1] * normal[:, 1])
        row = np.where(hit, self._material_base[gid] + prim, 0)
        mat, behind = self._material_table
        return Hits(t, np.where(hit, self._classes[gid], 0).astype(np.uint8), np.where(hit, cos, 0.0), mat[row],
                    behind[row])

    def sky_blockage(self, xy: np.ndarray, z: np.ndarray, elevations_deg=(15, 30, 45, 60), n_azimuth=24) -> np.ndarray:
        """Fraction of sky directions (per position) blocked by walls: how badly GPS suffers there."""
        el = np.deg2rad(np.asarray(elevations_deg, float))
        az = np.arange(n_azimuth) * 2 * np.pi / n_azimuth
        E, A = np.meshgrid(el, az, indexing="ij")
        d = np.stack([np.cos(E) * np.cos(A), np.cos(E) * np.sin(A), np.sin(E)], -1).reshape(-1, 3)
        o = np.c_[xy, z + 1.5]
        rays = np.concatenate([np.repeat(o, len(d), 0), np.tile(d, (len(o), 1))], 1)
        t, cls = self.cast(rays)
        blocked = (cls == CLASS_WALL) & (t < 300)
        return blocked.reshape(len(o), -1).mean(axis=1)


def build_world(buildings: list[Building], terrain: Terrain, rng: np.random.Generator,
                clutter=None, margin: float = 60.0, survey_noise: float = 0.04,
                balcony_rate: float = 0.35, porch_rate: float = 0.25,
                surfaces=None, streets=None, surfaces_rng: np.random.Generator | None = None,
                routes=None) -> World:
    """Extrude buildings, add their balconies and porches, the terrain, the given clutter, the noisy map.

    clutter: a callable(MeshBuilder) adding unmapped street objects (trees, cars, ...).
    surfaces: a ground.SurfacesConfig for non-ideal ground and facades (None: ideal planes,
    today's world exactly); streets: SmoothPaths of the street centre lines (kerbs, gutters,
    sidewalks along them); routes: the paths the robot drives (kept at the terrain height,
    footpaths where they leave the streets); surfaces_rng: the surfaces' own Generator (their
    only source of draws, so rng's draws and the map are the same with and without them).
    The terrain is used as given (ground.undulating_terrain varies slopes before the clutter).
    """
    allxy = np.concatenate([b.corners() for b in buildings]) if buildings else np.zeros((1, 2))
    xmin, ymin = allxy.min(0) - margin
    xmax, ymax = allxy.max(0) + margin
    ground, walls, other = MeshBuilder(MAT_ASPHALT), MeshBuilder(MAT_PLASTER), MeshBuilder(MAT_CONCRETE)
    bounds = (xmin, ymin, xmax, ymax)
    facade = None
    if surfaces is None:
        _terrain_mesh(ground, terrain, bounds)
    else:
        if surfaces_rng is None:
            raise ValueError("surfaces: needs its own surfaces_rng (a seeded numpy Generator)")
        # The surfaces build themselves (ground.py imports this module, not the other way round).
        facade = surfaces.build(ground, terrain, bounds, streets, routes, surfaces_rng)
    for b in buildings:
        _extrude(walls, other, b, terrain, rng, balcony_rate, porch_rate, facade)
    if clutter is not None:
        clutter(other)
    return World(terrain, buildings, ground, walls, other, noisy_map(buildings, rng, survey_noise),
                 (float(xmin), float(ymin), float(xmax), float(ymax)))


def _terrain_mesh(mb: MeshBuilder, terrain: Terrain, bounds, step: float = 2.0):
    xmin, ymin, xmax, ymax = bounds
    xs = np.arange(xmin, xmax + step, step)
    ys = np.arange(ymin, ymax + step, step)
    X, Y = np.meshgrid(xs, ys)
    Z = terrain.height(X, Y)
    v = np.stack([X, Y, Z], -1).reshape(-1, 3)
    nx = len(xs)
    i, j = np.meshgrid(np.arange(len(ys) - 1), np.arange(nx - 1), indexing="ij")
    a = (i * nx + j).ravel()
    b, c, d = a + 1, a + nx + 1, a + nx
    mb.add(v, np.concatenate([np.stack([a, b, c], 1), np.stack([a, c, d], 1)]))


def _extrude(walls: MeshBuilder, other: MeshBuilder, b: Building, terrain: Terrain, rng, balcony_rate, porch_rate,
             facade=None):
    """facade: a facades.FacadeBuilder (windows, doors, ... from its own rng), or None: plane walls."""
    W = b.walls()
    C = b.corners()
    centre = C.mean(axis=0)
    zg = terrain.height(C[:, 0], C[:, 1])
    z0 = zg.min() - 2.0
    z1 = zg.max() + b.height
    style = facade.begin_building(W) if facade is not None else None
    for p, q in zip(W[:, :2], W[:, 2:]):
        L = float(np.hypot(*(q - p)))
        if facade is None:
            walls.quad([p[0], p[1], z0], [q[0], q[1], z0], [q[0], q[1], z1], [p[0], p[1], z1])
        else:
            facade.wall(walls, other, style, p, q, _outward(p, q, L, b, centre), float(z0), float(z1))
        if L < 5.0:
            continue
        u = (q - p) / L
        n = _outward(p, q, L, b, centre)
        yaw = float(np.arctan2(u[1], u[0]))
        zbase = float(terrain.height(*(0.5 * (p + q))))
        if rng.random() < balcony_rate and b.height > 7:
            # A column of balconies: slab plus a parapet, one per floor from the second floor up.
            w, dpt = rng.uniform(2.5, 4.0), rng.uniform(1.0, 1.6)
            for c in rng.uniform(w / 2 + 0.5, L - w / 2 - 0.5, size=int(rng.integers(1, 3))):
                m = p + u * c + n * dpt / 2
                for zf in np.arange(zbase + 3.0, zbase + b.height - 1.5, 3.0):
                    other.box([m[0], m[1], zf + 0.1], [w, dpt, 0.2], yaw)
                    mf = p + u * c + n * (dpt - 0.05)
                    other.box([mf[0], mf[1], zf + 0.6], [w, 0.1, 1.0], yaw)
        elif rng.random() < porch_rate:
            # A porch or stairs at ground level in front of the wall.
            w, dpt, h = rng.uniform(2.0, 4.0), rng.uniform(1.0, 2.0), rng.uniform(0.5, 2.8)
            c = rng.uniform(w / 2 + 0.3, max(w / 2 + 0.31, L - w / 2 - 0.3))
            m = p + u * c + n * dpt / 2
            other.box([m[0], m[1], zbase - 0.5 + (h + 0.5) / 2], [w, dpt, h + 0.5], yaw)


def _outward(p, q, L, b: Building, centre):
    """The wall's outward normal: right of p -> q for a counter-clockwise outline; loose walls
    face away from the building's centre."""
    if L < 1e-12:
        return np.zeros(2)
    u = (q - p) / L
    n = np.array([u[1], -u[0]])
    if b.outline is None and n @ (0.5 * (p + q) - centre) < 0:
        n = -n
    return n


def noisy_map(buildings: list[Building], rng, max_error: float = 0.04) -> ReferenceMap:
    """The surveyed map: every corner displaced by at most max_error (a survey measures corners)."""
    segs, ids, heights = [], [], []
    for k, b in enumerate(buildings):
        if b.outline is not None:
            r = max_error * np.sqrt(rng.random(len(b.outline)))
            a = rng.uniform(0, 2 * np.pi, len(b.outline))
            P = b.outline + np.c_[r * np.cos(a), r * np.sin(a)]
            seg = np.c_[P, np.roll(P, -1, axis=0)]
        else:  # displace each distinct end point once, so joined walls stay joined
            w = b.walls()
            ends = np.round(np.concatenate([w[:, :2], w[:, 2:]]), 6)
            uniq, inv = np.unique(ends, axis=0, return_inverse=True)
            r = max_error * np.sqrt(rng.random(len(uniq)))
            a = rng.uniform(0, 2 * np.pi, len(uniq))
            moved = uniq + np.c_[r * np.cos(a), r * np.sin(a)]
            e = moved[inv.reshape(-1)]
            seg = np.c_[e[: len(w)], e[len(w):]]
        segs.append(seg)
        ids.append(np.full(len(seg), k, np.int32))
        heights.append(b.height)
    if not segs:
        return ReferenceMap(np.zeros((0, 4)), np.zeros(0, np.int32), np.zeros(0))
    return ReferenceMap(np.concatenate(segs), np.concatenate(ids), np.array(heights, float))


def outline_ccw(P: np.ndarray) -> np.ndarray:
    """The same polygon, counter-clockwise, without a repeated closing vertex."""
    P = np.asarray(P, float)
    if len(P) > 1 and np.allclose(P[0], P[-1]):
        P = P[:-1]
    area = 0.5 * np.sum(P[:, 0] * np.roll(P[:, 1], -1) - np.roll(P[:, 0], -1) * P[:, 1])
    return P if area >= 0 else P[::-1].copy()
