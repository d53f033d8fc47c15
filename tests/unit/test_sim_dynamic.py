"""The dynamic world (issue 23.6): walkers, cyclists, cars, parked cars, foliage in the wind."""

from dataclasses import replace

import numpy as np
import pytest

from backend.dataset import CLASS_OTHER
from backend.hardware import campus
from backend.hardware.dynamic import CAR, CYCLIST, PARKED, WALKER, DynamicsConfig, DynamicWorld
from backend.hardware.materials import MAT_CLOTH, MAT_FOLIAGE, MAT_NONE, MAT_PLASTER, MAT_VEHICLE, Hits
from backend.hardware.path import SmoothPath
from backend.hardware.scandrive import ScanDriveConfig, line_rays
from backend.hardware.world import Terrain, build_world

NOTHING = DynamicsConfig(walker_density_per_km=0.0, cyclist_density_per_km=0.0, car_density_per_km=0.0,
                         parking_share=0.0)
SCAN = ScanDriveConfig()


@pytest.fixture(scope="module")
def flat():
    """An empty flat world: no buildings, no clutter (every pavement offset is free)."""
    return build_world([], Terrain(slope=(0.0, 0.0)), np.random.default_rng(0))


STREET = SmoothPath.through([(0.0, 0.0), (2000.0, 0.0)], speed=1.0)
LONG_STREET = SmoothPath.through([(0.0, 0.0), (3000.0, 0.0)], speed=1.0)
FAR_ROUTE = SmoothPath.through([(0.0, 500.0), (3000.0, 500.0)], speed=1.15)  # never near the street


def box_distance(p, centres, yaw, half):
    """Distance of a point (2,) to the footprints of oriented boxes."""
    d = p[None, :] - centres[:, :2]
    c, s = np.cos(yaw), np.sin(yaw)
    lx, ly = c * d[:, 0] + s * d[:, 1], -s * d[:, 0] + c * d[:, 1]
    return np.hypot(np.maximum(np.abs(lx) - half[:, 0], 0), np.maximum(np.abs(ly) - half[:, 1], 0))


def test_counts_and_speeds_match_the_config(flat):
    # Dense and short trips (many independent agents), poses every 1 s (exact on a straight street).
    cfg = replace(DynamicsConfig(), walker_density_per_km=40.0, walker_trip_m=100.0, cyclist_density_per_km=30.0,
                  cyclist_trip_m=300.0, car_density_per_km=30.0, car_trip_m=300.0, parking_share=0.0, time_step=1.0)
    dyn = DynamicWorld(cfg, flat, [STREET], FAR_ROUTE, 900.0, np.random.default_rng(1))
    assert dyn.guard_removed == 0
    # Mean speeds of all agents drawn, and speeds measured from their positions 1 s apart.
    for kind, (mean, _sd) in ((WALKER, cfg.walker_speed), (CYCLIST, cfg.cyclist_speed), (CAR, cfg.car_speed)):
        assert abs(dyn.speed[dyn.kind == kind].mean() / mean - 1) < 0.05
    measured = {WALKER: [], CYCLIST: [], CAR: []}
    counts = {(k, side): [] for k in (WALKER, CYCLIST, CAR) for side in (-1, 1)}
    for t in np.arange(10.0, 890.0, 10.0):
        c0, yaw0, _, a0, _ = dyn.agent_boxes(t)
        c1, _, _, a1, _ = dyn.agent_boxes(t + 1.0)
        first0 = np.unique(a0, return_index=True)
        first1 = np.unique(a1, return_index=True)
        both, i0, i1 = np.intersect1d(first0[0], first1[0], return_indices=True)
        step = np.hypot(*(c1[first1[1][i1], :2] - c0[first0[1][i0], :2]).T)
        for k in measured:
            measured[k] += list(step[dyn.kind[both] == k])
        ag, j = first0
        for k in (WALKER, CYCLIST, CAR):
            sel = dyn.kind[ag] == k
            y = c0[j[sel], 1]
            if k == WALKER:  # per pavement
                counts[(k, -1)].append(np.sum(y < 0))
                counts[(k, 1)].append(np.sum(y > 0))
            else:  # per direction; right-hand traffic: eastbound south of the centre line
                east = np.cos(yaw0[j[sel]]) > 0
                assert np.all(y[east] < 0) and np.all(y[~east] > 0)
                counts[(k, -1)].append(np.sum(east))
                counts[(k, 1)].append(np.sum(~east))
    for kind, (mean, _sd) in ((WALKER, cfg.walker_speed), (CYCLIST, cfg.cyclist_speed), (CAR, cfg.car_speed)):
        assert abs(np.mean(measured[kind]) / mean - 1) < 0.10, kind
    expected = {WALKER: cfg.walker_density_per_km, CYCLIST: cfg.cyclist_density_per_km, CAR: cfg.car_density_per_km}
    for (kind, side), n in counts.items():
        assert abs(np.mean(n) / (expected[kind] * STREET.length / 1000) - 1) < 0.10, (kind, side, np.mean(n))
    # Walkers keep to the pavements, vehicles to the carriageway.
    c, _, _, a, _ = dyn.agent_boxes(600.0)
    lat = np.abs(c[:, 1])
    assert np.all((lat[dyn.kind[a] == WALKER] >= cfg.pavement_offsets_m[0] - 1e-6)
                  & (lat[dyn.kind[a] == WALKER] <= cfg.pavement_offsets_m[1] + 1e-6))
    assert np.all(lat[dyn.kind[a] == CAR] <= cfg.carriageway_half_width_m)


def test_positions_change_between_times_and_the_draw_is_reproducible(flat):
    dyn = DynamicWorld(DynamicsConfig(), flat, [STREET], FAR_ROUTE, 150.0, np.random.default_rng(2))
    again = DynamicWorld(DynamicsConfig(), flat, [STREET], FAR_ROUTE, 150.0, np.random.default_rng(2))
    np.testing.assert_array_equal(dyn.samples, again.samples)
    np.testing.assert_array_equal(dyn.stall_visits, again.stall_visits)
    c0, _, _, a0, _ = dyn.agent_boxes(100.0)
    c1, _, _, a1, _ = dyn.agent_boxes(101.0)
    (u0, j0), (u1, j1) = np.unique(a0, return_index=True), np.unique(a1, return_index=True)
    both, i0, i1 = np.intersect1d(u0, u1, return_indices=True)
    moved = np.hypot(*(c1[j1[i1], :2] - c0[j0[i0], :2]).T)  # each agent's first box
    moving = dyn.kind[both] != PARKED
    assert moving.sum() > 20 and np.all(moved[moving] > 0.3)
    assert np.all(moved[~moving] == 0.0)


def test_a_ray_meets_an_agent_at_the_analytic_distance(flat):
    cfg = replace(NOTHING, car_density_per_km=5.0)
    dyn = DynamicWorld(cfg, flat, [STREET], FAR_ROUTE, 200.0, np.random.default_rng(3))
    t = 100.0
    centre, yaw, half, agent, mat = dyn.agent_boxes(t)
    body = np.flatnonzero(mat == MAT_VEHICLE)[0]  # the first box of a car: its body
    c, h, y = centre[body], half[body], yaw[body]
    ex, ey = np.array([np.cos(y), np.sin(y), 0.0]), np.array([-np.sin(y), np.cos(y), 0.0])
    face = c - ey * h[1]  # the middle of its right side
    a30 = np.deg2rad(30.0)
    d_perp = ey
    d_obl = np.sin(a30) * ex + np.cos(a30) * ey
    rays = np.array([[*(face - 3.0 * d_perp), *d_perp],  # straight at the side, 3 m away
                     [*(face - 2.0 * d_obl), *d_obl],  # at 30 deg, 2 m away
                     [*(face - 3.0 * d_perp), *d_perp]])  # the same ray 5 s later: the car has gone
    hits = dyn.cast(rays, np.array([t, t, t + 5.0]))
    np.testing.assert_allclose(hits.t[:2], [3.0, 2.0], atol=1e-9)
    np.testing.assert_allclose(hits.cos_incidence[:2], [1.0, np.cos(a30)], atol=1e-9)
    assert np.all(hits.cls[:2] == CLASS_OTHER) and np.all(hits.material[:2] == MAT_VEHICLE)
    assert hits.t[2] == np.inf and hits.material[2] == MAT_NONE
    # From above onto the roof of the cabin (the car's second box).
    cab = body + 1
    assert agent[cab] == agent[body]
    top = centre[cab] + np.array([0, 0, half[cab][2]])
    hits = dyn.cast(np.array([[*(top + [0, 0, 4.0]), 0, 0, -1.0]]), np.array([t]))
    np.testing.assert_allclose(hits.t, [4.0], atol=1e-9)
    np.testing.assert_allclose(hits.cos_incidence, [1.0])


def test_the_scan_sweep_sees_a_moving_walker_where_it_is_at_each_ray(flat):
    """Rays at different instants of one cast meet the walker at its pose of that instant."""
    cfg = replace(NOTHING, walker_density_per_km=5.0)
    dyn = DynamicWorld(cfg, flat, [STREET], FAR_ROUTE, 200.0, np.random.default_rng(4))
    times = 50.0 + np.linspace(0, 1.2, 7)
    alive = np.flatnonzero((dyn.t0 <= times[0]) & (dyn.t1 >= times[-1]))
    a = alive[0]
    rays = []
    for t in times:
        centre, yaw, half, agent, _ = dyn.agent_boxes(t)
        i = np.flatnonzero(agent == a)[0]
        ey = np.array([-np.sin(yaw[i]), np.cos(yaw[i]), 0.0])
        side = np.sign(centre[i, 1])  # look from the carriageway towards the pavement
        rays.append([*(centre[i] - side * ey * (half[i, 1] + 5.0)), *(side * ey)])
    hits = dyn.cast(np.array(rays), times)
    np.testing.assert_allclose(hits.t, 5.0, atol=1e-9)
    assert np.all(hits.material == MAT_CLOTH)


def test_cast_with_no_agents_gives_nothing(flat):
    dyn = DynamicWorld(NOTHING, flat, [STREET], FAR_ROUTE, 100.0, np.random.default_rng(5))
    assert len(dyn.kind) == 0
    rng = np.random.default_rng(0)
    d = rng.normal(size=(1000, 3))
    rays = np.c_[rng.uniform(-50, 50, (1000, 3)), d / np.linalg.norm(d, axis=1, keepdims=True)]
    hits = dyn.cast(rays, rng.uniform(0, 100, 1000))
    assert np.all(hits.t == np.inf) and not hits.cls.any() and not hits.material.any()
    # With agents, rays at times nobody is there meet nothing either.
    busy = DynamicWorld(DynamicsConfig(), flat, [STREET], FAR_ROUTE, 100.0, np.random.default_rng(5))
    assert np.all(busy.cast(rays, np.full(1000, 500.0)).t == np.inf)


def test_stall_occupancy_changes_at_the_configured_rate(flat):
    hour = 3600.0
    for turnover in (0.5, 2.0):
        cfg = replace(NOTHING, parking_share=1.0, parking_turnover_per_h=turnover)
        dyn = DynamicWorld(cfg, flat, [LONG_STREET], FAR_ROUTE, hour, np.random.default_rng(6))
        n = len(dyn.slots)
        assert n > 900  # both kerbs of 3 km, 5.7 m stalls
        arrivals = np.sum(dyn.stall_visits[:, 1] > 0)
        assert abs(arrivals / n / turnover - 1) < 0.10
        occupied = [np.mean(dyn.stall_occupant(t) >= 0) for t in np.linspace(0, hour, 13)[:-1]]
        assert abs(np.mean(occupied) - cfg.parking_occupancy) < 0.03
        # Parked cars never move and stand in their stalls, beside the carriageway.
        c, _, _, a, _ = dyn.agent_boxes(1000.0)
        assert np.all(dyn.kind[a] == PARKED)
        assert np.all(np.abs(c[:, 1]) > cfg.carriageway_half_width_m + 0.4)


def square_loop(lane: float):
    """A 100 m x 80 m block: the street round it and a route driven twice round it, lane m right of the centre."""
    P = np.array([(0, 0), (100, 0), (100, 80), (0, 80), (0, 0)], float)
    street = SmoothPath.through(P, corner_radius=5.0)
    inner = np.array([(lane, lane), (100 - lane, lane), (100 - lane, 80 - lane), (lane, 80 - lane), (lane, lane)])
    route = SmoothPath.through(np.r_[inner, inner[1:], [(50, lane)]], corner_radius=5.0, speed=1.15)
    return street, route


def test_the_two_passes_of_a_loop_see_different_parked_cars(flat):
    street, route = square_loop(1.5)
    cfg = replace(NOTHING, parking_share=1.0)
    dyn = DynamicWorld(cfg, flat, [street], route, route.duration, np.random.default_rng(7))
    assert len(dyn.slots) > 40
    # Per stall: when the robot passes it on the first and on the second lap.
    t = np.arange(0.0, route.duration, 0.5)
    xy = route.planar_at(t)[:, :2]
    lap = route.length / 2 / 1.15
    same, expect = [], []
    p, r = cfg.parking_occupancy, cfg.parking_turnover_per_h / 3600
    mu, lam = r / p, r / (1 - p)
    for k, (x, y) in enumerate(dyn.slots[:, :2]):
        d = np.hypot(xy[:, 0] - x, xy[:, 1] - y)
        first = np.argmin(np.where(t < lap * 0.9, d, np.inf))
        second = np.argmin(np.where(t > lap * 1.1, d, np.inf))
        dt = t[second] - t[first]
        same.append(dyn.stall_occupant(t[first])[k] == dyn.stall_occupant(t[second])[k])
        # P(the same car, or still free): stays parked, or free then, free again (Markov).
        expect.append(p * np.exp(-mu * dt) + (1 - p) * ((1 - p) + p * np.exp(-(lam + mu) * dt)))
    differ = 1 - np.mean(same)
    assert differ > 0
    assert abs(differ - (1 - np.mean(expect))) < 0.12


@pytest.fixture(scope="module")
def campus_dyn():
    world, layout = campus.campus_world()
    streets = [layout.streets, campus.mini_path()]
    duration = campus.CAMPUS_SCANS * campus.SCAN_PERIOD
    dyn = DynamicWorld(DynamicsConfig(), world, streets, layout.path, duration, np.random.default_rng([0, 23]))
    return world, layout, dyn


def test_never_near_the_robot_on_the_campus(campus_dyn, flat):
    _, layout, dyn = campus_dyn
    route = layout.path
    duration = campus.CAMPUS_SCANS * campus.SCAN_PERIOD
    times = np.r_[np.arange(0.05, duration, 0.4), np.random.default_rng(8).uniform(0, duration, 1000)]
    nearest = np.inf
    for t in times:
        centre, yaw, half, _, _ = dyn.agent_boxes(t)
        if len(centre):
            nearest = min(nearest, box_distance(route.planar_at(t)[:2], centre, yaw, half).min())
    assert nearest >= 1.5
    # A robot driving down the middle of the street against the traffic: cars cannot pass it,
    # they turn off before; nobody comes within 1.5 m.
    middle = SmoothPath.through([(2000.0, 0.0), (1000.0, 0.0)], speed=1.15)
    dyn2 = DynamicWorld(replace(DynamicsConfig(), car_density_per_km=10.0), flat, [STREET], middle, 600.0,
                        np.random.default_rng(9))
    assert dyn2.guard_removed > 0
    for t in np.r_[np.arange(0.05, 600.0, 0.25), np.random.default_rng(9).uniform(0, 600, 500)]:
        centre, yaw, half, _, _ = dyn2.agent_boxes(t)
        if len(centre):
            assert box_distance(middle.planar_at(t)[:2], centre, yaw, half).min() >= 1.5


def test_campus_loops_see_other_parked_cars(campus_dyn):
    _, layout, dyn = campus_dyn
    route = layout.path
    t = np.arange(0.0, campus.CAMPUS_SCANS * campus.SCAN_PERIOD, 1.0)
    xy = route.planar_at(t)[:, :2]
    changed = seen = 0
    for k, (x, y) in enumerate(dyn.slots[:, :2]):
        passes = t[np.hypot(xy[:, 0] - x, xy[:, 1] - y) < 40.0]  # in sight on the first and the last pass
        if len(passes) and passes[-1] - passes[0] > 60.0:
            seen += 1
            changed += dyn.stall_occupant(passes[0])[k] != dyn.stall_occupant(passes[-1])[k]
    assert seen >= 20 and changed >= 2


def test_casting_a_campus_scan_is_exact(campus_dyn):  # (its speed: bench/bench_simulator.py)
    world, layout, dyn = campus_dyn
    offs = SCAN.line_time_offsets()
    for i in (0, 150, 300, 460, 600, 800):
        lt = i * SCAN.scan_period + offs
        rays = line_rays(SCAN, layout.path.poses_at(lt, world.terrain)).reshape(-1, 6)
        times = np.repeat(lt, SCAN.n_beams)
        hits = dyn.cast(rays, times)
        if i in (0, 300, 460):
            # Brute force: every box of every agent present (within 100 m) against every ray.
            alive = np.flatnonzero((dyn.t0 <= times.max()) & (dyn.t1 >= times.min()))
            here = layout.path.planar_at(lt[0])[:2]
            where = dyn._poses(alive, np.clip(lt[45], dyn.t0[alive], dyn.t1[alive]))[:, :2]
            alive = alive[np.hypot(*(where - here).T) < 100.0]  # (a car moves < 10 m in a scan)
            best = np.full(len(rays), np.inf)
            for a in alive:
                for q in range(dyn.n_boxes[a]):
                    th, _ = dyn._slab(rays, times, np.full(len(rays), dyn.box_first[a] + q))
                    th[(times < dyn.t0[a]) | (times > dyn.t1[a])] = np.inf
                    best = np.minimum(best, th)
            within = best <= 80.0  # farther agents are not considered (beyond the scanner's range)
            assert within.sum() > 50
            np.testing.assert_allclose(hits.t[within], best[within], rtol=0, atol=1e-9)
            assert np.all(~np.isfinite(hits.t[~within]) | (hits.t[~within] > 80.0))


def test_foliage_sways_smoothly_and_beams_enter_the_crown(flat):
    cfg = replace(NOTHING, penetration_mean_m=0.0)
    dyn = DynamicWorld(cfg, flat, [STREET], FAR_ROUTE, 100.0, np.random.default_rng(10))
    # The sway field: RMS displacement as configured, over time and place.
    rng = np.random.default_rng(11)
    xy = rng.uniform(-200, 200, (4000, 2))
    t = rng.uniform(0, 3000, 4000)
    D = dyn.sway(xy, t)
    assert abs(np.sqrt(np.mean(np.sum(D ** 2, axis=1))) / cfg.sway_rms_m - 1) < 0.10
    # Smooth in time: 10 ms apart it moves by at most 2 pi f_max x amplitude x 10 ms.
    step = np.linalg.norm(dyn.sway(xy, t + 0.01) - D, axis=1)
    bound = 2 * np.pi * cfg.sway_freq_hz[1] * cfg.sway_rms_m * np.sqrt(2 * cfg.sway_components) * 0.01
    assert step.max() < bound and step.max() > 0
    # Beams at a crown (6 m up) and at a hedge (1 m up): moved along the beam by the sway, the
    # hedge by its lower share; plaster and misses stay as they were.
    n = 3000
    d = np.c_[np.ones(n), np.zeros(n), np.zeros(n)]
    heights = np.where(np.arange(n) % 3 == 0, 6.0, 1.0)
    rays = np.c_[np.zeros(n), rng.uniform(-100, 100, n), heights, d]
    hits = Hits.empty(n)
    hits.t[:] = 10.0
    hits.material[:] = MAT_FOLIAGE
    hits.material[1::3] = MAT_PLASTER
    hits.t[2::6] = np.inf
    hits.material[2::6] = MAT_NONE
    times = rng.uniform(0, 100, n)
    out = dyn.perturb(hits, rays, times, np.random.default_rng(12))
    leaf = (hits.material == MAT_FOLIAGE) & np.isfinite(hits.t)
    p = rays[:, :3] + np.where(np.isfinite(hits.t), hits.t, 0.0)[:, None] * d
    scale = np.where(heights >= cfg.sway_full_height_m, 1.0, cfg.sway_min_scale)
    want = hits.t + dyn.sway(p[:, :2], times)[:, 0] * scale
    np.testing.assert_allclose(out.t[leaf], want[leaf], atol=1e-12)
    np.testing.assert_array_equal(out.t[~leaf], hits.t[~leaf])
    np.testing.assert_array_equal(out.material, hits.material)
    # Crown penetration alone: an exponential depth of the configured mean, cut at the maximum.
    deep = replace(NOTHING, sway_rms_m=0.0)
    dyn2 = DynamicWorld(deep, flat, [STREET], FAR_ROUTE, 100.0, np.random.default_rng(10))
    depth = dyn2.perturb(hits, rays, times, np.random.default_rng(13)).t[leaf] - 10.0
    m, cap = deep.penetration_mean_m, deep.penetration_max_m
    assert abs(depth.mean() / (m * (1 - np.exp(-cap / m))) - 1) < 0.10
    assert depth.min() >= 0 and depth.max() <= cap
    # Off: no sway and no penetration leave the hits exactly as they were.
    off = DynamicWorld(replace(NOTHING, sway_rms_m=0.0, penetration_mean_m=0.0), flat, [STREET], FAR_ROUTE, 100.0,
                       np.random.default_rng(10))
    same = off.perturb(hits, rays, times, np.random.default_rng(14))
    np.testing.assert_array_equal(same.t, hits.t)
