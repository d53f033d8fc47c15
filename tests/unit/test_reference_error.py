"""The reference's per-scan error model (algorithms/reference_error.py)."""

import numpy as np
import pytest

from backend.algorithms import reference_error as re_
from backend.algorithms.map_registration import RegistrationConfig, register_scan


def _points_on(segments, pose, step=0.25, heights=None):
    """Robot-frame points sampled along the walls (world segments) seen from pose (x, y, yaw)."""
    pts = []
    for x0, y0, x1, y1 in segments:
        L = np.hypot(x1 - x0, y1 - y0)
        t = np.arange(step / 2, L, step) / L
        pts.append(np.column_stack([x0 + t * (x1 - x0), y0 + t * (y1 - y0)]))
    w = np.vstack(pts) - np.asarray(pose[:2])
    c, s = np.cos(pose[2]), np.sin(pose[2])
    xy = np.column_stack([c * w[:, 0] + s * w[:, 1], -s * w[:, 0] + c * w[:, 1]])
    if heights is None:
        return xy
    return np.column_stack([np.repeat(xy, len(heights), axis=0), np.tile(heights, len(xy))])


CORRIDOR = np.array([[-40.0, -2.0, 40.0, -2.0], [40.0, 2.0, -40.0, 2.0]])
ROOM = np.array([[-6.0, -4.0, 6.0, -4.0], [6.0, -4.0, 6.0, 4.0], [6.0, 4.0, -6.0, 4.0], [-6.0, 4.0, -6.0, -4.0]])


def test_corridor_fixes_one_direction_only():
    pose = np.array([0.0, 0.0, 0.3])
    g = re_.scan_geometry(_points_on(CORRIDOR[:, [0, 1, 2, 3]], pose), pose, CORRIDOR)
    assert g.degenerate
    # the direction the walls do not fix is along the corridor (world x)
    assert abs(g.weak_direction[0]) > 0.999
    lam = np.linalg.eigvalsh(g.information[:2, :2])
    assert lam[0] < 1e-6 * lam[1]
    # the map's error cannot move the estimate along the corridor, only across it
    assert g.map_covariance[0, 0] < 1e-12
    assert g.map_covariance[1, 1] > (0.2 * 0.02) ** 2


def test_room_is_fixed_and_map_term_scales_with_survey_accuracy():
    pose = np.array([0.5, -0.3, 0.1])
    pts = _points_on(ROOM, pose)
    g4 = re_.scan_geometry(pts, pose, ROOM, re_.ErrorModelConfig(map_accuracy=0.04))
    g8 = re_.scan_geometry(pts, pose, ROOM, re_.ErrorModelConfig(map_accuracy=0.08))
    g0 = re_.scan_geometry(pts, pose, ROOM, re_.ErrorModelConfig(map_accuracy=0.0))
    assert not g4.degenerate and g4.n_points == len(pts)
    assert np.allclose(g8.map_covariance, 4.0 * g4.map_covariance)
    assert np.allclose(g0.map_covariance, 0.0)
    # four corners displaced by 2 cm per axis: the pose moves by about a centimetre, not less
    sx = np.sqrt(g4.map_covariance[0, 0])
    assert 0.005 < sx < 0.03
    # points exactly on the walls at the pose: no residual, no residual term
    assert np.allclose(g4.residual_covariance, 0.0, atol=1e-14)


def test_map_term_is_calibrated_against_simulated_surveys():
    """Monte Carlo: survey errors drawn as the model assumes (every corner uniform in a disk of
    radius map_accuracy), the scan registered against the wrong map; the true pose error must lie
    inside the predicted 1 / 2 sigma regions about 68 % / 95 % of the draws."""
    rng = np.random.default_rng(3)
    pose = np.array([1.0, 0.5, 0.2])
    L_walls = np.array([[-8.0, -5.0, 9.0, -5.0], [9.0, -5.0, 9.0, 6.0], [9.0, 6.0, -2.0, 6.0],
                        [-2.0, 6.0, -8.0, 1.0], [-8.0, 1.0, -8.0, -5.0]])
    pts = _points_on(L_walls, pose, step=0.2)
    R = 0.04
    corners = L_walls[:, :2]
    cfg = re_.ErrorModelConfig(map_accuracy=R)
    errs, covs = [], []
    for _ in range(300):
        r = R * np.sqrt(rng.random(len(corners)))
        a = rng.uniform(0, 2 * np.pi, len(corners))
        moved = corners + np.column_stack([r * np.cos(a), r * np.sin(a)])
        segs = np.column_stack([moved, np.roll(moved, -1, axis=0)])
        est, _, ok, *_ = register_scan(pts, pose, segs, RegistrationConfig(map_corner_sigma=0.0))
        assert ok
        errs.append(est - pose)
        covs.append(re_.scan_geometry(pts, est, segs, cfg).map_covariance)
    cov = re_.coverage(np.array(errs), np.array(covs))
    for comp in ("x", "y", "yaw", "position"):
        assert 0.58 <= cov[comp]["1sigma"] <= 0.78, (comp, cov[comp])
        assert 0.90 <= cov[comp]["2sigma"] <= 0.99, (comp, cov[comp])


def test_tilts_are_marginalised_with_heights():
    pose = np.array([0.0, 0.0, 0.0])
    pts3 = _points_on(ROOM, pose, heights=np.array([0.5, 3.0, 6.0]))
    g3 = re_.scan_geometry(pts3, pose, ROOM)
    g2 = re_.scan_geometry(pts3[:, :2], pose, ROOM)
    assert not g3.degenerate
    # estimating the levelling too costs information: the 3D pose term is not smaller
    assert np.all(np.diag(g3.map_covariance) >= np.diag(g2.map_covariance) * (1 - 1e-9))


def test_no_walls_no_geometry():
    g = re_.scan_geometry(np.zeros((0, 2)), [0, 0, 0], ROOM)
    assert g.degenerate and g.n_points == 0 and np.all(g.map_covariance == 0)
    far = _points_on(ROOM, [0, 0, 0]) + 30.0  # nothing within the landmark tolerance
    assert re_.scan_geometry(far, [0, 0, 0], ROOM).n_points == 0


def test_coverage_of_gaussian_errors():
    rng = np.random.default_rng(1)
    C = np.array([[0.04 ** 2, 0.6 * 0.04 * 0.01, 0], [0.6 * 0.04 * 0.01, 0.01 ** 2, 0], [0, 0, 0.001 ** 2]])
    e = rng.multivariate_normal(np.zeros(3), C, 20000)
    cov = re_.coverage(e, np.broadcast_to(C, (len(e), 3, 3)))
    for comp in ("x", "y", "yaw", "position"):
        assert cov[comp]["1sigma"] == pytest.approx(re_.P_1SIGMA, abs=0.015)
        assert cov[comp]["2sigma"] == pytest.approx(re_.P_2SIGMA, abs=0.01)
    # an overconfident model (half the sigma) is caught
    half = re_.coverage(e, np.broadcast_to(C / 4, (len(e), 3, 3)))
    assert half["position"]["1sigma"] < 0.35 and half["position"]["2sigma"] < 0.75
    # the mask counts only its scans
    m = np.zeros(len(e), bool)
    m[:10] = True
    assert re_.coverage(e, np.broadcast_to(C, (len(e), 3, 3)), m)["n"] == 10


def test_inflate_by_check():
    C = np.tile(np.diag([0.01 ** 2, 0.01 ** 2, 1e-6]), (3, 1, 1))
    est = np.zeros((3, 3))
    check = np.array([[0.005, 0.0, 0.0], [0.3, 0.0, 0.0], [0.3, 0.0, 0.0]])
    ok = np.array([True, True, False])
    out, f = re_.inflate_by_check(C, est, check, C, ok=ok)
    assert f[0] == 1.0 and f[2] == 1.0  # consistent; no check
    assert f[1] > 10
    d = check[1]
    assert d @ np.linalg.solve(out[1] + C[1], d) <= 7.815 * (1 + 1e-6) * 2


def test_filter_covariances_add_monte_carlo_error_and_sigmas():
    C = np.tile(np.diag([0.04, 0.01, 1e-4]), (2, 1, 1))
    out = re_.filter_covariances(C, [4.0, 1e9])
    assert np.allclose(out[0], C[0] * 1.25) and np.allclose(out[1], C[1])
    s = re_.sigmas(out)
    assert s.shape == (2, 4) and s[1, 3] == pytest.approx(np.sqrt(0.05))
    pos, yaw = re_.rms_sigma(out)
    assert pos > 0 and yaw == pytest.approx(np.rad2deg(np.sqrt((1.25e-4 + 1e-4) / 2)))


def test_calibration_bins():
    s = np.linspace(0.01, 0.1, 60)
    rows = re_.calibration_bins(s, s, n_bins=6)
    assert len(rows) == 6 and sum(r["n"] for r in rows) == 60
    assert all(r["predicted_rms"] == pytest.approx(r["actual_rms"]) for r in rows)
    assert rows[0]["predicted_rms"] < rows[-1]["predicted_rms"]
