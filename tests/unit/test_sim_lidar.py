"""The LMS 291 range model (backend/hardware/lidar.py): its statistics against its parameters."""

from dataclasses import replace

import numpy as np
import pytest

from backend.dataset import CLASS_GROUND, CLASS_OTHER, CLASS_WALL
from backend.hardware.lidar import LidarRangeModel, RangeModelConfig
from backend.hardware.materials import (
    MAT_ASPHALT,
    MAT_DARK,
    MAT_GLASS,
    MAT_NONE,
    MAT_PLASTER,
    MAT_WET,
    REFLECTIVITY,
    Hits,
)

CFG = RangeModelConfig()
# Only the effect under test: no bias, no quantisation, no edges unless asked for.
PLAIN = replace(CFG, offset_sigma=0.0, range_resolution=0.0, mixed_pixels=False)
EXACT = replace(PLAIN, sigma0=0.0)  # ranges are the true ranges where nothing else acts
ALL_OFF = replace(CFG, power_dropouts=False, noise_growth=False, offset_sigma=0.0, scale_sigma=0.0,
                  range_resolution=0.0, mixed_pixels=False, glass=False)
SHAPE = (180, 181)


def target(shape, t, material=MAT_PLASTER, cos=1.0, cls=CLASS_WALL, behind=0.0) -> Hits:
    """Hits of a scan whose beams all meet the given surface (arguments broadcast to shape)."""
    def full(v, dtype):
        return np.broadcast_to(np.asarray(v, dtype), shape).reshape(-1).copy()

    t = full(t, float)
    hit = np.isfinite(t)
    return Hits(t, np.where(hit, full(cls, np.uint8), 0).astype(np.uint8), np.where(hit, full(cos, float), 0.0),
                np.where(hit, full(material, np.uint8), MAT_NONE).astype(np.uint8), full(behind, np.float32))


def measure(cfg, hits, shape=SHAPE, seed=1, recording_seed=0, scanner_of_line=None):
    model = LidarRangeModel(cfg, np.random.default_rng(recording_seed))
    return model.measure(hits, shape, np.random.default_rng(seed), scanner_of_line)


def random_hits(shape, seed=5) -> Hits:
    """A mixed bag: every material, ranges from 0.5 to 90 m, sky, grazing and normal incidence."""
    rng = np.random.default_rng(seed)
    t = rng.uniform(0.5, 90.0, shape)
    t[rng.random(shape) < 0.15] = np.inf
    return target(shape, t, rng.integers(0, 13, shape), rng.uniform(0.0, 1.0, shape), rng.integers(1, 4, shape),
                  rng.uniform(0, 6, shape))


# ---------------------------------------------------------------- off, determinism, API


def test_all_effects_off_is_the_ideal_scanner_beam_for_beam():
    hits = random_hits(SHAPE)
    ranges, classes = measure(ALL_OFF, hits, seed=11)
    # The ideal model on the same generator (scandrive.simulate_raw_scan / recording.py).
    t = hits.t
    r = t + np.random.default_rng(11).standard_normal(t.shape) * CFG.sigma0
    bad = ~np.isfinite(t) | (t > CFG.max_range) | (t < CFG.min_range)
    r[bad] = np.nan
    np.testing.assert_array_equal(ranges.reshape(-1), r)
    np.testing.assert_array_equal(classes.reshape(-1), np.where(bad, 0, hits.cls))
    assert ranges.dtype == np.float64 and classes.dtype == np.uint8 and ranges.shape == SHAPE


def test_deterministic_given_the_generators_and_switching_one_effect_leaves_the_others():
    hits = random_hits(SHAPE)
    a = measure(CFG, hits, seed=3)
    b = measure(CFG, hits, seed=3)
    np.testing.assert_array_equal(a[0], b[0])
    np.testing.assert_array_equal(a[1], b[1])
    c = measure(CFG, hits, seed=4)
    assert not np.array_equal(np.nan_to_num(a[0]), np.nan_to_num(c[0]))
    # Without mixed pixels only the beams at edges change: the draws do not shift.
    d = measure(replace(CFG, mixed_pixels=False), hits, seed=3)
    same = np.isclose(a[0], d[0], equal_nan=True, rtol=0, atol=0)
    assert 0 < (~same).sum() < 0.2 * same.size
    assert np.all(np.isnan(a[0]) == (a[1] == 0))


def test_scanner_of_line_must_match_the_lines():
    with pytest.raises(ValueError):
        measure(CFG, target(SHAPE, 10.0), scanner_of_line=np.zeros(10, int))


# ---------------------------------------------------------------- statistical error


def test_noise_on_a_bright_flat_target_at_10_m_is_sigma0():
    hits = target(SHAPE, 10.0, MAT_PLASTER)
    model = LidarRangeModel(CFG, np.random.default_rng(0))
    ranges, classes = model.measure(hits, SHAPE, np.random.default_rng(1))
    assert np.all(classes == CLASS_WALL)
    for s, lines in enumerate((slice(0, 90), slice(90, 180))):  # each scanner has its own constant bias
        res = ranges[lines] - 10.0
        assert abs(res.std() - CFG.sigma0) < 0.1 * CFG.sigma0  # defaults: with the 1 cm range unit
        assert abs(res.mean() - model.offsets[s]) < 0.001
    res = measure(PLAIN, hits)[0] - 10.0
    assert abs(res.std() / CFG.sigma0 - 1) < 0.03 and abs(res.mean()) < 0.0005
    # The range unit: cm steps.
    steps = ranges / CFG.range_resolution
    np.testing.assert_allclose(steps, np.round(steps), atol=1e-6)


@pytest.mark.parametrize("r", [10.0, 20.0, 25.0])
def test_noise_grows_like_r_over_sqrt_rho_cos_beyond_the_spec_point(r):
    rho = REFLECTIVITY[MAT_DARK]
    res = measure(PLAIN, target(SHAPE, r, MAT_DARK))[0] - r
    expected = CFG.sigma0 * max(1.0, (CFG.noise_spec_power / (rho / r ** 2)) ** 0.5)  # = sigma0 r / 20 m sqrt(.1/.08)
    assert np.isfinite(res).all()
    assert abs(res.std() / expected - 1) < 0.05
    if r == 25.0:
        assert res.std() > 1.3 * CFG.sigma0  # 1.40 sigma0: clearly noisier than the bright target


def test_noise_grows_at_grazing_incidence():
    near_normal = measure(PLAIN, target(SHAPE, 25.0, MAT_PLASTER, cos=1.0))[0] - 25.0
    grazing = measure(PLAIN, target(SHAPE, 25.0, MAT_PLASTER, cos=0.2))[0] - 25.0
    expected = CFG.sigma0 * (CFG.noise_spec_power / (0.6 * 0.2 / 25.0 ** 2)) ** 0.5  # 1.14 sigma0
    assert abs(near_normal.std() / CFG.sigma0 - 1) < 0.05
    assert abs(grazing.std() / expected - 1) < 0.05 and expected > 1.05 * CFG.sigma0


# ---------------------------------------------------------------- drop-outs, window


def test_dropouts_follow_the_power_threshold():
    assert np.isfinite(measure(PLAIN, target(SHAPE, 60.0, MAT_PLASTER))[0]).all()  # bright at 60 m: seen
    assert np.isnan(measure(PLAIN, target(SHAPE, 40.0, MAT_DARK))[0]).all()  # dark at 40 m: gone
    assert np.isnan(measure(PLAIN, target(SHAPE, 40.0, MAT_PLASTER, cos=0.1))[0]).all()  # grazing
    assert np.isnan(measure(PLAIN, target(SHAPE, 10.0, MAT_WET, cos=0.2))[0]).all()  # wet, grazing
    assert np.isfinite(measure(PLAIN, target(SHAPE, 10.0, MAT_WET, cos=1.0))[0]).all()  # wet, head-on
    # The edge itself: 30 m * sqrt(rho cos / 0.10), both sides of it.
    for mat, cos in ((MAT_DARK, 1.0), (MAT_ASPHALT, 0.3), (MAT_PLASTER, 0.5), (MAT_WET, 0.7)):
        edge = CFG.max_detection_range(REFLECTIVITY[mat], cos)
        assert np.isfinite(measure(EXACT, target(SHAPE, 0.98 * edge, mat, cos))[0]).all()
        assert np.isnan(measure(EXACT, target(SHAPE, 1.02 * edge, mat, cos))[0]).all()
    np.testing.assert_allclose(CFG.max_detection_range(0.10), 30.0)
    # Switched off: the dark target at 40 m comes back.
    assert np.isfinite(measure(replace(PLAIN, power_dropouts=False), target(SHAPE, 40.0, MAT_DARK))[0]).all()


def test_min_and_max_range():
    white = replace(EXACT, unknown_reflectivity=1.0)  # a white card: the link budget would reach 95 m
    assert CFG.max_detection_range(1.0) == CFG.max_range == 80.0
    assert np.isnan(measure(white, target(SHAPE, 0.85, MAT_NONE))[0]).all()  # the robot itself
    np.testing.assert_allclose(measure(white, target(SHAPE, 0.95, MAT_NONE))[0], 0.95)
    np.testing.assert_allclose(measure(white, target(SHAPE, 79.5, MAT_NONE))[0], 79.5)
    assert np.isnan(measure(white, target(SHAPE, 80.5, MAT_NONE))[0]).all()
    assert np.isnan(measure(CFG, target(SHAPE, np.inf))[0]).all()


# ---------------------------------------------------------------- systematic error


def test_systematic_offset_per_scanner_within_the_datasheet_and_fixed_for_the_recording():
    draws = np.array([LidarRangeModel(CFG, np.random.default_rng(s)).offsets for s in range(600)])
    assert draws.shape == (600, 2)
    assert np.abs(draws).max() <= CFG.offset_limit == 0.035
    assert abs(draws.std() / CFG.offset_sigma - 1) < 0.1
    assert abs(np.corrcoef(draws.T)[0, 1]) < 0.15  # the two scanners are independent

    model = LidarRangeModel(replace(CFG, range_resolution=0.0), np.random.default_rng(7))
    assert abs(model.offsets[0] - model.offsets[1]) > 0.002
    hits = target(SHAPE, 12.0)
    means = []
    for seed in (1, 2, 3):
        res = model.measure(hits, SHAPE, np.random.default_rng(seed))[0] - 12.0
        means.append([res[:90].mean(), res[90:].mean()])
    np.testing.assert_allclose(means, np.tile(model.offsets, (3, 1)), atol=0.0005)  # same bias every scan
    # Lines are assigned by scanner_of_line when given.
    alternate = np.arange(180) % 2
    res = model.measure(hits, SHAPE, np.random.default_rng(4), alternate)[0] - 12.0
    np.testing.assert_allclose([res[0::2].mean(), res[1::2].mean()], model.offsets, atol=0.0005)


def test_range_proportional_term_when_switched_on():
    cfg = replace(EXACT, scale_sigma=0.0005)
    model = LidarRangeModel(cfg, np.random.default_rng(3))
    base = LidarRangeModel(EXACT, np.random.default_rng(3))
    np.testing.assert_array_equal(model.offsets, base.offsets)  # switching it on leaves the offsets
    assert np.all(np.abs(model.scales) <= cfg.scale_limit) and np.all(model.scales != 0)
    r = model.measure(target(SHAPE, 40.0), SHAPE, np.random.default_rng(1))[0]
    np.testing.assert_allclose(r[0], 40.0 + model.offsets[0] + 40.0 * model.scales[0])


# ---------------------------------------------------------------- mixed pixels

MIX = replace(EXACT, mixed_pixels=True)  # exact ranges, so every deviation is a mix
DIV_OVER_SPACING = CFG.beam_divergence_deg / CFG.beam_spacing_deg  # 0.25


def test_mixed_pixels_at_a_step_along_the_line_rate_and_range():
    shape = (2000, 181)
    beam = np.arange(181)[None, :]
    t = np.where(beam < 90, 10.0, 20.0)
    cls = np.where(beam < 90, CLASS_WALL, CLASS_OTHER)
    ranges, classes = measure(MIX, target(shape, t, cls=cls), shape)
    mixed = np.abs(ranges - t) > 1e-9
    cols = np.unique(np.nonzero(mixed)[1])
    assert set(cols) <= {89, 90}  # only at the step
    expected = shape[0] * DIV_OVER_SPACING  # the edge falls into one of the two spots
    assert abs(mixed.sum() / expected - 1) < 0.3
    assert abs(mixed[:, 89].sum() / mixed[:, 90].sum() - 1) < 0.3  # either side alike
    m = ranges[mixed]
    assert np.all((m > 10.0) & (m < 20.0))
    # Energy-weighted: the 10 m surface returns 4x the light of the 20 m one, so a spot split
    # at most half and half lies at <= (0.5*4*10 + 0.5*20) / (0.5*4 + 0.5) = 12 m.
    assert np.all(ranges[:, 89][mixed[:, 89]] <= 12.0 + 1e-9)
    assert np.all(ranges[:, 90][mixed[:, 90]] >= 12.0 - 1e-9)
    # Labelled after the surface the range lies nearer to.
    near_fg = mixed & (np.abs(ranges - 10.0) < np.abs(ranges - 20.0))
    assert np.all(classes[near_fg] == CLASS_WALL) and np.all(classes[mixed & ~near_fg] == CLASS_OTHER)
    np.testing.assert_array_equal(measure(replace(MIX, mixed_pixels=False), target(shape, t), shape)[0], np.broadcast_to(t, shape))


def test_mixed_pixels_across_lines_of_one_scanner_only():
    shape = (400, 181)
    line = np.arange(400)[:, None]
    t = np.where((line // 10) % 2 == 0, 10.0, 20.0) * np.ones((1, 181))  # a step every 10 lines
    t[200:] = t[199::-1]  # the seam between the scanners (lines 199 | 200) has no step
    ranges = measure(MIX, target(shape, t), shape)[0]
    mixed = np.abs(ranges - t) > 1e-9
    el = np.deg2rad(CFG.first_beam_deg + np.arange(181))
    steps = np.nonzero(t[1:, 0] != t[:-1, 0])[0]  # pairs (i, i + 1) with a step
    at_step = np.zeros(400, bool)
    at_step[steps], at_step[steps + 1] = True, True
    assert not mixed[~at_step].any()
    # Between lines the beams are 2 deg * cos(elevation) apart; the chance per pair is divergence / that.
    cols = np.abs(np.rad2deg(el)) <= 60
    expected = len(steps) * np.sum(CFG.beam_divergence_deg / (CFG.line_spacing_deg * np.cos(el[cols])))
    assert abs(mixed[:, cols].sum() / expected - 1) < 0.3
    along_only = measure(replace(MIX, mixed_across_lines=False), target(shape, t), shape)[0]
    assert np.all(np.abs(along_only - t) < 1e-9)
    # Different scanners are not neighbours (their lines are 1.2 s apart).
    t2 = np.where(line < 200, 10.0, 20.0) * np.ones((1, 181))
    assert np.all(np.abs(measure(MIX, target(shape, t2), shape)[0] - t2) < 1e-9)


def test_no_mixed_pixels_on_continuous_surfaces():
    shape = (360, 181)
    # A flat wall and the ground seen from 0.8 m: at grazing incidence neighbouring beams on the
    # ground are metres apart, which the plane explains: no edge.
    wall = measure(MIX, target(shape, 10.0), shape)[0]
    assert np.all(np.abs(wall - 10.0) < 1e-9)
    el = np.deg2rad(CFG.first_beam_deg + np.arange(181))
    down = np.sin(-el)
    t = np.where(down > 0.011, 0.8 / np.maximum(down, 1e-9), np.inf)[None, :] * np.ones((shape[0], 1))
    hits = target(shape, t, MAT_PLASTER, cos=np.clip(down, 0, 1)[None, :], cls=CLASS_GROUND)
    ground = measure(replace(MIX, power_dropouts=False), hits, shape)[0]
    seen = np.isfinite(t) & (t >= CFG.min_range)
    assert np.isnan(ground[~seen]).all()
    np.testing.assert_allclose(ground[seen], t[seen], rtol=0, atol=1e-9)


def test_a_spot_clipping_an_edge_against_the_sky_returns_the_edge():
    shape = (2000, 181)
    beam = np.arange(181)[None, :]
    t = np.where(beam < 90, 10.0, np.inf) * np.ones((shape[0], 1))
    ranges = measure(MIX, target(shape, t), shape)[0]
    np.testing.assert_allclose(ranges[:, :90], 10.0)  # the wall's own beams: weaker, same range
    returned = np.isfinite(ranges[:, 90:])
    assert not returned[:, 1:].any()
    expected = shape[0] * DIV_OVER_SPACING / 2  # only the sky beam's spot can clip the wall
    assert abs(returned[:, 0].sum() / expected - 1) < 0.3
    np.testing.assert_allclose(ranges[:, 90][returned[:, 0]], 10.0)


# ---------------------------------------------------------------- glass


def test_glass_mostly_no_echo_sometimes_the_room_behind_it():
    cos30 = np.cos(np.deg2rad(30))
    ranges, classes = measure(EXACT, target(SHAPE, 10.0, MAT_GLASS, cos30, behind=4.0))
    room = np.isclose(ranges, 14.0)
    assert not np.isclose(ranges, 10.0).any()  # the pane itself is not seen
    assert np.all(np.isnan(ranges) | room)
    assert abs(room.mean() - CFG.glass_room_probability) < 0.02
    assert np.all(classes[room] == CLASS_OTHER) and np.all(classes[~room] == 0)
    # Nothing modelled behind the pane: no echo at all.
    assert np.isnan(measure(EXACT, target(SHAPE, 10.0, MAT_GLASS, cos30))[0]).all()
    # With mixed pixels on, panes do not mix with each other (their room returns are per beam).
    mixed_on = measure(replace(EXACT, mixed_pixels=True), target(SHAPE, 10.0, MAT_GLASS, cos30, behind=4.0))[0]
    np.testing.assert_array_equal(mixed_on, ranges)


def test_glass_mirrors_the_pulse_back_only_near_normal_incidence():
    for deg, seen in ((0.0, True), (0.8, True), (1.5, False), (10.0, False)):
        hits = target(SHAPE, 25.0, MAT_GLASS, np.cos(np.deg2rad(deg)), behind=0.0)
        ranges, classes = measure(EXACT, hits)
        assert np.isfinite(ranges).all() == seen and np.isnan(ranges).all() == (not seen)
        if seen:
            np.testing.assert_allclose(ranges, 25.0)
            assert np.all(classes == CLASS_WALL)  # the pane's own class
    # glass=False: an ordinary dull surface of 4 % (seen up to 19 m head-on).
    off = replace(EXACT, glass=False)
    np.testing.assert_allclose(measure(off, target(SHAPE, 10.0, MAT_GLASS, np.cos(0.5)))[0], 10.0)


# ---------------------------------------------------------------- a real scan


@pytest.fixture(scope="module")
def hall_hits():
    from backend.hardware.scandrive import ScanDriveConfig, line_rays
    from backend.hardware.world import Building, Terrain, build_world

    outline = np.array([[-15.0, -10.0], [15.0, -10.0], [15.0, 10.0], [-15.0, 10.0]])
    world = build_world([Building(outline, 6.0)], Terrain(slope=(0.0, 0.0)), np.random.default_rng(0),
                        balcony_rate=0.0, porch_rate=0.0)
    pose = np.array([1.0, -2.0, 0.0, 0.0, 0.0, 0.3])
    return world.cast_hits(line_rays(ScanDriveConfig(), np.tile(pose, (180, 1))).reshape(-1, 6))


def test_a_hall_scan_is_close_to_the_truth(hall_hits):
    model = LidarRangeModel(CFG, np.random.default_rng(0))
    ranges, classes = model.measure(hall_hits, SHAPE, np.random.default_rng(1))
    t = hall_hits.t.reshape(SHAPE)
    ideal = np.isfinite(t) & (t >= CFG.min_range) & (t <= CFG.max_range)
    seen = np.isfinite(ranges)
    assert 0.9 * ideal.sum() < seen.sum() <= ideal.sum() + 0.02 * ideal.size
    both = seen & ideal
    assert np.median(np.abs(ranges[both] - t[both])) < 0.02
    assert set(np.unique(classes[seen])) == {CLASS_GROUND, CLASS_WALL}
    # Far asphalt at grazing incidence is what drops out (0.12 * 0.8/r / r**2 below the threshold).
    lost = ideal & ~seen
    assert np.all(t[lost] > 5.0)  # (its speed is measured in bench/bench_simulator.py, not here)
