import numpy as np
import pytest
import synth2d as S  # tests/unit is on sys.path (pytest prepend import mode)

from backend.algorithms import mcl, refmap
from backend.algorithms.geometry import se2_compose, wrap_angle


@pytest.fixture(scope="module")
def world():
    segs, ids = S.rectangles_map()
    return refmap.distance_field(segs, building_ids=ids)


def test_tracks_a_loop_from_a_known_start(world):
    r = S.make_run(laps=2, seed=0)
    res = mcl.run_mcl(r["scans"], r["increments"], world, mcl.MclConfig(init_pose=tuple(r["truth"][0])))
    e, ey = S.errors(res.estimates, r["truth"])
    # the odometry alone drifts by metres over the two laps; MCL stays within centimetres
    odo_e = np.hypot(*(r["odometry"][-1, :2] + r["truth"][0, :2] - r["truth"][-1, :2]))
    assert odo_e > 1.0
    assert np.sqrt(np.mean(e ** 2)) < 0.08 and e.max() < 0.3
    assert np.rad2deg(np.sqrt(np.mean(ey ** 2))) < 0.5
    assert (res.landmarks > 60).all() and (res.n_modes == 1).all()
    assert res.n_particles.tolist() == [200] * len(e)
    p, w = res.particles_of(10)
    assert p.shape == (200, 3) and w.sum() == pytest.approx(1.0, abs=1e-5)
    assert np.isfinite(res.covariances).all() and (np.linalg.eigvalsh(res.covariances) > -1e-12).all()


def test_blind_stretch_spreads_the_particles_and_loses_landmarks(world):
    r = S.make_run(laps=1, seed=1, blind=(30, 45), odo_yaw_bias=0.01)
    res = mcl.run_mcl(r["scans"], r["increments"], world, mcl.MclConfig(init_pose=tuple(r["truth"][0])))
    spread = np.sqrt(res.covariances[:, 0, 0] + res.covariances[:, 1, 1])
    assert (res.landmarks[31:46] < 5).all() and (res.landmarks[:28] > 60).all()
    assert spread[45] > 3 * spread[:28].max()
    e, _ = S.errors(res.estimates, r["truth"])
    assert e[46 + 10:].max() < 0.3  # converged again once walls are back


def test_global_localisation_converges(world):
    # Global localisation is a random search: with this seed it converges within a few
    # scans (11 of 12 seed pairs tried converge within 8 scans; one locks onto the
    # diagonal mirror image of this nearly symmetric world).
    r = S.make_run(laps=1, seed=3)
    cfg = mcl.MclConfig(init_pose=None, global_particles=10000, seed=1)
    res = mcl.run_mcl(r["scans"][:40], r["increments"][:40], world, cfg)
    e, ey = S.errors(res.estimates, r["truth"][:40])
    assert e[0] > 2.0  # it really starts lost
    assert e[15:].max() < 0.3 and np.rad2deg(ey[15:]).max() < 2.0
    assert res.n_particles[0] == 10000 and res.n_particles[-1] == 200


def test_kld_adapts_the_particle_count(world):
    r = S.make_run(laps=1, seed=4)
    cfg = mcl.MclConfig(init_pose=tuple(r["truth"][0]), n_particles=2000, kld=True, kld_min=50, kld_max=3000)
    res = mcl.run_mcl(r["scans"], r["increments"], world, cfg)
    assert res.n_particles[0] == 2000
    assert res.n_particles[-20:].max() < 1000  # a concentrated belief needs few particles
    assert S.errors(res.estimates, r["truth"])[0].max() < 0.3


def test_seed_makes_runs_reproducible(world):
    r = S.make_run(laps=1, seed=5)
    cfg = mcl.MclConfig(init_pose=tuple(r["truth"][0]), seed=7)
    a = mcl.run_mcl(r["scans"][:20], r["increments"][:20], world, cfg)
    b = mcl.run_mcl(r["scans"][:20], r["increments"][:20], world, cfg)
    assert np.array_equal(a.estimates, b.estimates) and np.array_equal(a.particles, b.particles)


def test_estimate_uses_a_circular_mean_for_yaw():
    p = np.array([[0, 0, np.pi - 0.1], [2, 0, -np.pi + 0.1]])
    est, cov = mcl.estimate(p, np.array([0.5, 0.5]))
    assert est[:2] == pytest.approx([1, 0]) and abs(wrap_angle(est[2] - np.pi)) < 1e-9
    assert cov[2, 2] == pytest.approx(0.01) and cov[0, 0] == pytest.approx(1.0)


def test_systematic_resampling_follows_the_weights():
    rng = np.random.default_rng(0)
    w = np.array([0.5, 0.25, 0.25, 0.0])
    idx = mcl._systematic(w, 1000, rng)
    assert np.bincount(idx, minlength=4).tolist() == [500, 250, 250, 0]


def test_modes_are_counted_by_connected_clusters():
    rng = np.random.default_rng(0)
    a = rng.normal(0, 0.3, (100, 3))
    b = rng.normal(0, 0.3, (100, 3)) + [10, 0, 0]
    w = np.full(200, 1 / 200)
    assert mcl.count_modes(a, w[:100] * 2, 1.0, 0.05) == 1
    assert mcl.count_modes(np.vstack([a, b]), w, 1.0, 0.05) == 2
    w2 = np.r_[np.full(100, 0.0099), np.full(100, 0.0001)]  # the second cluster holds 1%
    assert mcl.count_modes(np.vstack([a, b]), w2, 1.0, 0.05) == 1
    far = np.vstack([a, b + [5000, 0, 0]])  # huge bounding box: the sparse path
    assert mcl.count_modes(far, w, 1.0, 0.05) == 2


def test_kld_bound_grows_with_bins():
    assert mcl.kld_bound(1, 0.05, 2.326) == 1
    assert mcl.kld_bound(10, 0.05, 2.326) < mcl.kld_bound(100, 0.05, 2.326)


def test_odometry_increments_compose_back():
    rng = np.random.default_rng(0)
    poses = np.cumsum(rng.normal(0, 0.5, (10, 3)), axis=0)
    inc = mcl.odometry_increments(poses)
    p = poses[0]
    for u in inc[1:]:
        p = se2_compose(p, u)
    assert p[:2] == pytest.approx(poses[-1, :2]) and wrap_angle(p[2] - poses[-1, 2]) == pytest.approx(0, abs=1e-9)


def test_bad_input_is_rejected(world):
    with pytest.raises(ValueError, match="increments"):
        mcl.run_mcl([np.zeros((5, 2))] * 3, np.zeros((5, 3)), world, mcl.MclConfig(init_pose=(0, 0, 0)))
    with pytest.raises(ValueError):
        mcl.run_mcl([np.zeros((5, 2))], np.zeros((1, 3)), world, mcl.MclConfig(init_pose=(0, 0, 0), sigma=0))
