"""Non-ideal surfaces (issue 23.5): kerbs, gutters, textured paving, grass with height noise,
slopes that vary; facades with window reveals, panes, sills, frames, doors, downpipes, plinths.

Off (surfaces=None) the world is today's, byte for byte; on, the statistics of what is built
match the parameters, the robot's ground stays the terrain and the map does not change.
"""

import dataclasses
import hashlib

import numpy as np
import pytest

from backend.dataset import CLASS_GROUND, CLASS_OTHER, CLASS_WALL
from backend.hardware import campus
from backend.hardware.facades import FacadeBuilder, FacadeConfig
from backend.hardware.ground import GroundConfig, GroundSurface, SurfacesConfig, grid_cell_size, undulating_terrain
from backend.hardware.mapworld import map_scenario
from backend.hardware.materials import (
    MAT_ASPHALT,
    MAT_CONCRETE,
    MAT_DARK,
    MAT_FOLIAGE,
    MAT_GLASS,
    MAT_GRASS,
    MAT_METAL,
    MAT_PAVING,
    MAT_PLASTER,
    MAT_VEHICLE,
)
from backend.hardware.path import SmoothPath
from backend.hardware.world import (
    Building,
    MeshBuilder,
    Terrain,
    World,
    _extrude,
    _terrain_mesh,
    build_world,
    noisy_map,
    outline_ccw,
)

# Digests of today's worlds, taken from the code before surfaces existed (meshes, materials,
# map, bounds, terrain): the ideal profile must stay byte-identical.
IDEAL_DIGESTS = {
    "campus": "3c09af375667c2c0f78761349aa67bc3912cde38f5e439da1c857b9d162d7a2e",
    "campus0": "d7e13c8075701d2746603f0d043a80729d971d20c7bcc7bcaccf06a06eaf53bd",
    "map": "3f012f23b59197a8b6fc73da3eccac8214e24a2f00da7b495b1dac9f7c821a14",
}


def world_digest(world) -> str:
    h = hashlib.sha256()
    for name in ("ground", "walls", "other"):
        mb = getattr(world, name)
        v, t = mb.arrays()
        m, b = mb.materials()
        for a in (v, t, m, b):
            h.update(np.ascontiguousarray(a).tobytes())
    rm = world.reference_map
    for a in (rm.segments, rm.building_ids, rm.building_heights):
        h.update(np.ascontiguousarray(a).tobytes())
    h.update(np.asarray(world.bounds).tobytes())
    h.update(np.asarray(world.terrain.height(np.arange(0, 300, 7.0), np.arange(-100, 200, 7.0))).tobytes())
    return h.hexdigest()


# ---------------------------------------------------------------- off: today's world exactly

@pytest.mark.x86_v3_digest
def test_without_surfaces_the_worlds_are_todays_byte_for_byte():
    assert world_digest(campus.campus_world(surfaces=None)[0]) == IDEAL_DIGESTS["campus"]
    exact, _ = campus.campus_world(survey_noise=0.0)
    world, _ = campus.campus_world()  # (cached last: the campus test below compares with it)
    assert world_digest(world) == IDEAL_DIGESTS["campus"]
    assert world_digest(exact) == IDEAL_DIGESTS["campus0"]
    sc = map_scenario(exact.reference_map, seed=3, n_scans=40, surfaces=None)
    assert world_digest(sc.world) == IDEAL_DIGESTS["map"]


def test_surfaces_need_their_own_generator_and_the_config_is_hashable():
    assert hash(SurfacesConfig()) == hash(SurfacesConfig())
    assert SurfacesConfig(ground=GroundConfig(kerb_height=0.12)) != SurfacesConfig()
    with pytest.raises(ValueError, match="surfaces_rng"):
        build_world([], Terrain(), np.random.default_rng(0), surfaces=SurfacesConfig())


# ---------------------------------------------------------------- a street with buildings

STREET = [(-110.0, 0.0), (110.0, 0.0)]
LANE = [(-110.0, -1.5), (110.0, -1.5)]  # the robot's lane, 1.5 m off the centre line
FOOTPATH = [(0.0, -1.5), (0.0, 40.0)]  # leaves the street across the kerb and the sidewalk
TERRAIN = Terrain(slope=(0.004, 0.002), waves=[(0.3, 2 * np.pi / 80, 2 * np.pi / 140, 0.3)])


def _rect(x0, y0, x1, y1):
    return outline_ccw(np.array([[x0, y0], [x1, y0], [x1, y1], [x0, y1]], float))


def street_buildings():
    """Rectangles of 14 x 10 m on both sides of the street, their street walls at y = +-9 m."""
    out = []
    for k, x0 in enumerate(range(-100, 96, 20)):
        out.append(Building(_rect(x0 + 0.5, 9.0, x0 + 14.5, 19.0), 9.0 + 3 * (k % 3)))
        out.append(Building(_rect(x0 + 3.5, -19.0, x0 + 17.5, -9.0), 10.0 + 2 * (k % 2)))
    return out


def paths():
    return ([SmoothPath.through(STREET, corner_radius=3.0)],
            [SmoothPath.through(LANE, corner_radius=3.0), SmoothPath.through(FOOTPATH, corner_radius=3.0)])


def street_world(surfaces, seed=0):
    streets, routes = paths()
    return build_world(street_buildings(), TERRAIN, np.random.default_rng([seed, 1]), surfaces=surfaces,
                       streets=streets, routes=routes,
                       surfaces_rng=np.random.default_rng([seed, 2]) if surfaces is not None else None)


def down(world, xy, z=60.0):
    """Ground height (z of the first hit) and the hits of vertical rays at points xy."""
    xy = np.asarray(xy, float).reshape(-1, 2)
    rays = np.c_[xy, np.full(len(xy), z), np.tile([0.0, 0.0, -1.0], (len(xy), 1))]
    h = world.cast_hits(rays)
    return z - h.t, h


@pytest.fixture(scope="module")
def kerbed():
    cfg = SurfacesConfig(ground=GroundConfig(kerb_height=0.12, grass_height_noise=0.03, undulation_waves=0))
    return cfg, street_world(cfg)


def test_kerb_height_gutter_and_kerb_face(kerbed):
    cfg, world = kerbed
    g = cfg.ground
    x = np.arange(-80.0, -10.0, 0.37)  # away from the footpath
    for side in (-1, 1):
        y_in, y_out = side * (g.carriageway_half_width - 0.01), side * (g.carriageway_half_width + 0.01)
        z_in, h_in = down(world, np.c_[x, np.full_like(x, y_in)])
        z_out, h_out = down(world, np.c_[x, np.full_like(x, y_out)])
        rel_in = z_in - TERRAIN.height(x, y_in)
        rel_out = z_out - TERRAIN.height(x, y_out)
        assert np.all(h_in.cls == CLASS_GROUND) and np.all(h_out.material == MAT_PAVING)
        # Just inside the kerb: the gutter's bottom; just outside: the kerb's top.
        assert abs(rel_in.mean() + g.gutter_depth * 0.29 / 0.30) < 0.002
        step = rel_out - rel_in
        assert abs(step.mean() - g.kerb_height) < 0.003 and step.std() < 0.006
    # A level beam from the carriageway meets the kerb's vertical face at the kerb line.
    z = TERRAIN.height(x, g.carriageway_half_width) - g.gutter_depth + g.kerb_height / 2
    rays = np.c_[x, np.zeros_like(x), z, np.tile([0.0, 1.0, 0.0], (len(x), 1))]
    h = world.cast_hits(rays)
    assert np.all(h.cls == CLASS_GROUND) and np.all(h.material == MAT_PAVING)
    np.testing.assert_allclose(h.t, g.carriageway_half_width, atol=0.005)
    assert np.all(h.cos_incidence > 0.99)  # the face is vertical, not a ramp


def test_carriageway_asphalt_sidewalk_paving_lawn_grass(kerbed):
    _cfg, world = kerbed
    x = np.arange(-80.0, -10.0, 0.5)
    for y, mat in ((0.7, MAT_ASPHALT), (2.85, MAT_PAVING), (4.5, MAT_PAVING), (-4.5, MAT_PAVING), (8.6, MAT_GRASS)):
        _, h = down(world, np.c_[x, np.full_like(x, y)])
        assert np.all(h.material == mat), y


def test_grass_height_noise_and_paving_roughness(kerbed):
    cfg, world = kerbed
    g = cfg.ground
    v, t = world.ground.arrays()
    mat, _ = world.ground.materials()
    v = v.astype(float)
    resid = v[:, 2] - TERRAIN.height(v[:, 0], v[:, 1])
    grass = np.unique(t[mat == MAT_GRASS])
    far = grass[(np.abs(v[grass, 1]) > 9.0) & (np.abs(v[grass, 0]) > 2.5)]  # beyond the lawn's slope, off the footpath
    assert len(far) > 10000
    assert abs(resid[far].std() / g.grass_height_noise - 1) < 0.15 and abs(resid[far].mean()) < 0.002
    # Sidewalk vertices (off the profile's lines, where the noise is interpolated): paving sigma.
    surface = GroundSurface(TERRAIN, g, *paths())
    ds, dr = surface.distances(v[:, :2])
    walk = (ds > surface.tau_kerb + 0.01) & (ds < surface.tau_sidewalk - 0.01) & (dr > 3.0) & (np.abs(v[:, 0]) < 100)
    walk &= np.abs((v[:, 1] * 2) - np.round(v[:, 1] * 2)) < 1e-6  # grid rows only
    prof = surface.offset(ds[walk], dr[walk], np.ones(walk.sum(), bool))
    noise = resid[walk] - prof
    assert walk.sum() > 2000 and abs(noise.std() / g.paving_roughness - 1) < 0.15


def _route_distance(xy):
    _, routes = paths()
    return GroundSurface(TERRAIN, GroundConfig(), None, routes).route_distance(xy)


def test_ground_cells_are_no_coarser_than_one_scans_beam_spacing(kerbed):
    """The grid step is the finest (0.5 m) while one scan's neighbouring beams meet the ground
    closer than that (d * 2 deg), then doubles up to 2 m: never coarser than the beams there."""
    g = kerbed[0].ground
    assert grid_cell_size([0.0, 14.0, 28.0, 28.7, 57.0, 57.4, 500.0], g).tolist() == [0.5, 0.5, 0.5, 1.0, 1.0, 2.0, 2.0]
    assert np.all(grid_cell_size([5.0, 100.0], GroundConfig(beam_spacing_deg=0.0)) == 0.5)
    v, t = kerbed[1].ground.arrays()
    tri = v[t].astype(float)
    size = np.max(tri[:, :, :2].max(1) - tri[:, :, :2].min(1), axis=1)  # the cell a triangle is (part of)
    d = _route_distance(tri[:, :, :2].reshape(-1, 2)).reshape(-1, 3).min(1)  # its corner nearest a route
    assert np.all(size <= np.maximum(g.grid_step, d * np.deg2rad(g.beam_spacing_deg)) + 1e-4)
    assert np.sum(size > 1.9) > 1000 and np.all(size <= g.max_grid_step + 1e-4)


def test_coarse_ground_is_watertight_and_near_the_route_the_uniform_grid(kerbed):
    cfg, world = kerbed
    import open3d as o3d

    v, t = world.ground.arrays()
    scene = o3d.t.geometry.RaycastingScene()
    scene.add_triangles(o3d.core.Tensor(v), o3d.core.Tensor(t))
    xmin, ymin, xmax, ymax = world.bounds
    rng = np.random.default_rng(4)
    xy = rng.uniform([xmin + 0.01, ymin + 0.01], [xmax - 0.1, ymax - 0.1], (200_000, 2))
    # Also on the lattice's lines, where cells of different sizes meet.
    lines = np.arange(xmin, xmax - 0.1, 0.5)
    xy = np.r_[xy, np.c_[rng.choice(lines, 100_000), rng.uniform(ymin + 0.01, ymax - 0.1, 100_000)]]
    rays = np.c_[xy, np.full(len(xy), 80.0), np.tile([0.0, 0.0, -1.0], (len(xy), 1))].astype(np.float32)
    assert np.isfinite(scene.cast_rays(o3d.core.Tensor(rays))["t_hit"].numpy()).all()
    # Near the route (where the beams are denser than 0.5 m) the mesh is the uniform grid's.
    uniform = street_world(SurfacesConfig(ground=dataclasses.replace(cfg.ground, beam_spacing_deg=0.0)))
    near = []
    for w in (world, uniform):
        v, t = w.ground.arrays()
        tri = np.sort(v[t].astype(float).round(5).reshape(len(t), -1), axis=1)
        near.append({tuple(r) for r in tri[_route_distance(v[t][:, :, :2].mean(1)) < 25.0]})
    assert len(near[0]) > 50_000 and near[0] == near[1]
    assert len(world.ground.arrays()[1]) < 0.6 * len(uniform.ground.arrays()[1])


def test_the_robots_ground_is_the_terrain_and_kerbs_drop_where_the_footpath_crosses(kerbed):
    cfg, world = kerbed
    g = cfg.ground
    _, routes = paths()
    for route in routes:
        xy, yaw = route.xy[::7], route.yaw[::7]
        side = np.c_[-np.sin(yaw), np.cos(yaw)]
        for off in (-g.route_clearance + 0.01, -0.2, 0.0, 0.2, g.route_clearance - 0.01):
            p = xy + off * side
            z, h = down(world, p)
            ok = h.cls == CLASS_GROUND
            assert ok.mean() > 0.95
            assert np.abs(z[ok] - TERRAIN.height(p[ok, 0], p[ok, 1])).max() < 4 * g.paving_roughness
    # Beside the footpath the kerb is at its full height again a ramp's length further on.
    y = g.carriageway_half_width
    zi, _ = down(world, [[1.5, y - 0.01], [-1.5, y - 0.01]])
    zo, _ = down(world, [[1.5, y + 0.01], [-1.5, y + 0.01]])
    assert np.all(np.abs(zo - zi - g.kerb_height) < 0.01)
    _, h = down(world, np.c_[np.zeros(20), np.linspace(12, 35, 20)])
    assert np.all(h.material == MAT_PAVING)  # the footpath through the lawn


def test_surfaces_leave_the_map_and_the_worlds_draws_unchanged():
    ideal, rough = street_world(None), street_world(SurfacesConfig())
    for a, b in zip((ideal.reference_map.segments, ideal.reference_map.building_ids,
                     ideal.reference_map.building_heights),
                    (rough.reference_map.segments, rough.reference_map.building_ids,
                     rough.reference_map.building_heights)):
        np.testing.assert_array_equal(a, b)
    assert ideal.bounds == rough.bounds
    # Balconies and porches (drawn from the world's rng) are all still there, at the same places.
    vi, vr = ideal.other.arrays()[0], rough.other.arrays()[0]
    assert len(vi) > 0
    rows = {tuple(r) for r in vr.tolist()}
    assert all(tuple(r) in rows for r in vi.tolist())


# ---------------------------------------------------------------- facades

def facade_world(cfg: FacadeConfig, seed=0):
    """Street buildings with facades (no balconies, no porches), on the plain terrain mesh."""
    buildings = street_buildings()
    fb = FacadeBuilder(cfg, TERRAIN.height, np.random.default_rng([seed, 3]))
    walls, other, ground = MeshBuilder(MAT_PLASTER), MeshBuilder(MAT_CONCRETE), MeshBuilder(MAT_ASPHALT)
    for b in buildings:
        _extrude(walls, other, b, TERRAIN, np.random.default_rng(0), 0.0, 0.0, fb)
    bounds = (-130.0, -40.0, 130.0, 40.0)
    _terrain_mesh(ground, TERRAIN, bounds)
    world = World(TERRAIN, buildings, ground, walls, other, noisy_map(buildings, np.random.default_rng(1), 0.0), bounds)
    return world, fb, buildings


def street_walls(buildings):
    """(building index, wall index, p, q, outward n) of each street-facing wall (|y| = 9)."""
    out = []
    for i, b in enumerate(buildings):
        W = b.walls()
        for k, (x1, y1, x2, y2) in enumerate(W):
            if abs(y1) == 9.0 and abs(y2) == 9.0:
                p, q = np.array([x1, y1]), np.array([x2, y2])
                u = (q - p) / np.hypot(*(q - p))
                out.append((i, k, p, q, np.array([u[1], -u[0]])))
    return out


def facade_hits(world, p, q, n, step=0.04, dist=5.0, top=14.0):
    """Rays at the wall from dist in front, perpendicular, on a grid; -> (u, z, offset behind the plane, hits)."""
    L = float(np.hypot(*(q - p)))
    u_dir = (q - p) / L
    us, zs = np.arange(0.01, L, step), np.arange(-0.5, top, step)
    U, Z = np.meshgrid(us, zs)
    xy = p + U.reshape(-1, 1) * u_dir + dist * n
    zg = TERRAIN.height(*(0.5 * (p + q)))
    rays = np.c_[xy, zg + Z.ravel(), np.tile([-n[0], -n[1], 0.0], (len(xy), 1))]
    h = world.cast_hits(rays)
    return U.ravel(), zg + Z.ravel(), h.t - dist, h


@pytest.fixture(scope="module")
def facades():
    return facade_world(FacadeConfig())


def test_walls_stay_in_the_mapped_plane_with_windows_set_back_by_the_reveal(facades):
    world, fb, buildings = facades
    cfg = fb.cfg
    reveals = []
    for i, k, p, q, n in street_walls(buildings):
        u, _z, off, h = facade_hits(world, p, q, n)
        wall = (h.cls == CLASS_WALL) & np.isin(h.material, [MAT_PLASTER, MAT_DARK]) & (off < 0.005)
        assert wall.mean() > 0.4
        assert np.abs(off[wall]).max() < 1e-3  # the wall's plane is where the map says
        glass = (h.material == MAT_GLASS) & (h.cls == CLASS_WALL)
        windows = [o for o in fb.openings[i][k] if o.kind == "window"]
        assert windows and glass.sum() > 100
        at_door = np.zeros(len(u), bool)
        for o in fb.openings[i][k]:
            if o.kind == "door":
                at_door |= (u >= o.u0 - 0.01) & (u <= o.u1 + 0.01)
        win = glass & ~at_door
        depth = np.median(off[win])
        assert np.abs(off[win] - depth).max() < 1e-3  # one reveal depth per building
        assert windows[0].depth == pytest.approx(depth, abs=1e-3)
        reveals.append(depth)
        assert np.all((h.behind[glass] >= cfg.room_depth[0]) & (h.behind[glass] <= cfg.room_depth[1]))
        assert np.all(h.behind[~glass] == 0)  # (a room's depth only behind glass)
    reveals = np.unique(np.round(reveals, 4))
    lo, hi = cfg.reveal_depth
    assert len(reveals) >= 10 and reveals.min() >= lo and reveals.max() <= hi
    assert abs(reveals.mean() - (lo + hi) / 2) < 0.03


def test_a_fixed_reveal_depth_is_the_distance_from_the_plane_to_the_pane():
    world, _fb, buildings = facade_world(FacadeConfig(reveal_depth=(0.2, 0.2), door_rate=0.0))
    _i, _k, p, q, n = street_walls(buildings)[0]
    _u, _z, off, h = facade_hits(world, p, q, n)
    glass = h.material == MAT_GLASS
    np.testing.assert_allclose(off[glass], 0.2, atol=1e-3)
    wall = (h.cls == CLASS_WALL) & (h.material != MAT_GLASS)
    assert np.isclose(off[wall], 0.0, atol=1e-3).mean() > 0.95  # the rest: plane and reveal edges


def test_glass_share_and_window_grid_match_the_parameters(facades):
    world, fb, buildings = facades
    cfg = fb.cfg
    fw = cfg.frame_width
    measured, expected = [], []
    for i, k, p, q, n in street_walls(buildings):
        b = buildings[i]
        _u, z, _off, h = facade_hits(world, p, q, n, step=0.03, top=b.height + 1.0)
        inside = z >= TERRAIN.height(*(0.5 * (p + q)))  # above the ground
        measured.append((h.material[inside] == MAT_GLASS).sum() * 0.03 ** 2)
        glass = 0.0
        for o in fb.openings[i][k]:
            if o.material != MAT_GLASS:
                continue
            w, hh = o.u1 - o.u0, o.zt - o.zb
            if o.kind == "window":
                glass += (w - 2 * fw) * (hh - 2 * fw) - (fw * (hh - 2 * fw) if w > cfg.mullion_min_width else 0.0)
            else:
                glass += (w - 2 * fw) * (hh - fw)
        expected.append(glass)
    measured, expected = np.array(measured), np.array(expected)
    assert abs(measured.sum() / expected.sum() - 1) < 0.03
    walls = [o for ws in fb.openings for w in ws for o in w if o.kind == "window"]
    widths = np.array([o.u1 - o.u0 for o in walls])
    heights = np.array([o.zt - o.zb for o in walls])
    behind = np.array([o.behind for o in walls])
    assert len(walls) > 300
    assert widths.min() >= cfg.window_width[0] and widths.max() <= cfg.window_width[1]
    assert heights.min() >= cfg.window_height[0] and heights.max() <= cfg.window_height[1]
    assert abs(behind.mean() - np.mean(cfg.room_depth)) < 0.3 and behind.min() >= cfg.room_depth[0]
    # Storeys: the windows of one column are a storey height apart.
    for ws in fb.openings:
        for w in ws:
            col = sorted(o.zb for o in w if o.kind == "window" and o.u0 == min(x.u0 for x in w))
            if len(col) > 1:
                d = np.diff(col)
                assert np.ptp(d) < 1e-9 and cfg.storey_height[0] <= d[0] <= cfg.storey_height[1]


def test_doors_sills_downpipes_and_plinths(facades):
    world, fb, buildings = facades
    cfg = fb.cfg
    doors = [o for ws in fb.openings for w in ws for o in w if o.kind == "door"]
    assert len(doors) >= 5
    for o in doors:
        assert cfg.door_recess[0] <= o.depth <= cfg.door_recess[1]
        zg = TERRAIN.height(0, 0)  # (the terrain is within a few dm here; the door is on the ground)
        assert o.zb - zg < 1.0 and cfg.door_height[0] - 1e-9 <= o.zt - o.zb <= cfg.door_height[1] + 1e-9
    front_metal, front_concrete, door_off = [], [], []
    for i, k, p, q, n in street_walls(buildings):
        _u, _z, off, h = facade_hits(world, p, q, n)
        other = h.cls == CLASS_OTHER
        front_metal.append(off[other & (h.material == MAT_METAL) & (off < -1e-4)])
        front_concrete.append(off[other & (h.material == MAT_CONCRETE) & (off < -1e-4)])
        door_off.append(off[(h.cls == CLASS_WALL) & (off > 0.26)])
    fm, fc, do = np.concatenate(front_metal), np.concatenate(front_concrete), np.concatenate(door_off)
    # Downpipes' and metal sills' fronts: 3-6 cm (sills) or gap + diameter (pipes) in front of the wall.
    assert len(fm) and fm.min() >= -(cfg.downpipe_gap + cfg.downpipe_diameter[1]) - 1e-3
    assert fm.max() <= -min(cfg.sill_projection[0], cfg.downpipe_gap) + 1e-3
    assert (fm < -cfg.downpipe_gap - cfg.downpipe_diameter[0] / 2).any()  # pipes
    # Plinths (and concrete sills): 2-6 cm in front.
    assert len(fc) and fc.min() >= -max(cfg.plinth_projection[1], cfg.sill_projection[1]) - 1e-3
    assert fc.max() <= -cfg.plinth_projection[0] + 1e-3
    # Door leaves 0.2-0.5 m behind the plane.
    assert len(do) and do.min() >= cfg.door_recess[0] - 1e-3 and do.max() <= cfg.door_recess[1] + 1e-3


# ---------------------------------------------------------------- slopes that vary

def test_undulations_enter_the_terrain_within_the_configured_slopes():
    g = GroundConfig(undulation_waves=40)
    base = Terrain(slope=(0.0, 0.0))
    t = undulating_terrain(base, g, np.random.default_rng(5))
    assert len(t.waves) == 40 and base.waves == []
    a = np.array([w[0] for w in t.waves])
    k = np.hypot([w[1] for w in t.waves], [w[2] for w in t.waves])
    assert np.all((a * k >= g.undulation_gradient[0]) & (a * k <= g.undulation_gradient[1]))
    lam = 2 * np.pi / k
    assert np.all((lam >= g.undulation_wavelength[0]) & (lam <= g.undulation_wavelength[1]))
    x, y = np.meshgrid(np.arange(0, 300, 1.3), np.arange(0, 300, 1.7))
    gx, gy = t.gradient(x, y, h=0.01)
    assert np.hypot(gx, gy).max() <= (a * k).sum()
    assert undulating_terrain(base, GroundConfig(undulation_waves=0), np.random.default_rng(5)) is base


# ---------------------------------------------------------------- the campus with surfaces

@pytest.fixture(scope="module")
def campuses():
    ideal = campus.campus_world()[0]
    return ideal, campus.campus_world(surfaces=SurfacesConfig())


def test_campus_with_surfaces_same_map_bounded_size_and_the_robot_on_its_terrain(campuses):
    ideal, (world, layout) = campuses
    for a, b in zip((ideal.reference_map.segments, ideal.reference_map.building_heights),
                    (world.reference_map.segments, world.reference_map.building_heights)):
        np.testing.assert_array_equal(a, b)
    assert world.bounds == ideal.bounds and layout.buildings is not None
    n_tris = sum(len(getattr(world, m).arrays()[1]) for m in ("ground", "walls", "other"))
    assert n_tris < 3_000_000
    # The slopes vary (the robot drives on the varied terrain) ...
    assert world.terrain is layout.terrain and len(world.terrain.waves) > len(ideal.terrain.waves)
    # ... and its ground is that terrain: kerbs never under the route.
    for route in (layout.path, campus.mini_path()):
        z, h = down(world, route.xy[::10])
        ok = h.cls == CLASS_GROUND
        assert ok.mean() > 0.99
        assert np.abs(z[ok] - world.terrain.height(*route.xy[::10][ok].T)).max() < 0.01
    mats = {m: np.bincount(getattr(world, m).materials()[0], minlength=16) for m in ("ground", "walls", "other")}
    assert mats["ground"][[MAT_ASPHALT, MAT_PAVING, MAT_GRASS]].min() > 0
    assert mats["walls"][MAT_GLASS] > 0 and mats["other"][[MAT_FOLIAGE, MAT_VEHICLE, MAT_METAL]].min() > 0
