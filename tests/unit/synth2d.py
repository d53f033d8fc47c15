"""A small synthetic 2D world for the MCL tests: rectangles, a loop, ray-cast scans."""

from __future__ import annotations

import numpy as np

from backend.algorithms.geometry import se2_compose, se2_relative, wrap_angle


def rectangles_map(blocks=3, size=20.0, street=12.0):
    """blocks x blocks rectangular buildings of up to `size` m separated by streets; segments + ids.

    Sizes differ per building (a fixed table), so that the world has no symmetry.
    """
    shrink = np.array([[1.0, 0.8, 0.6], [0.9, 1.0, 0.75], [0.7, 0.85, 1.0]])
    segs, ids = [], []
    b = 0
    for i in range(blocks):
        for j in range(blocks):
            x0, y0 = i * (size + street), j * (size + street)
            w = size * shrink[i % 3, j % 3]
            h = size * shrink[j % 3, (i + 1) % 3]
            if i == 0:  # keep the street ring's walls where they were: shrink away from it
                x0 += size - w
            if j == 0:
                y0 += size - h
            c = np.array([[x0, y0], [x0 + w, y0], [x0 + w, y0 + h], [x0, y0 + h]])
            for k in range(4):
                segs.append([*c[k], *c[(k + 1) % 4]])
                ids.append(b)
            b += 1
    # A kiosk in one street corner breaks the mirror symmetry about the diagonal.
    c = np.array([[42.0, 21.0], [47.0, 21.0], [47.0, 23.0], [42.0, 23.0]])
    for k in range(4):
        segs.append([*c[k], *c[(k + 1) % 4]])
        ids.append(b)
    return np.array(segs, dtype=float), np.array(ids, dtype=np.int32)


def loop_path(size=20.0, street=12.0, step=1.5, laps=1):
    """(x, y, yaw) poses along the street ring around the central building."""
    lo = size + street / 2 - (size + street) + size  # centre line of the first street
    lo = size + street / 2
    hi = 2 * size + street + street / 2
    corners = np.array([[lo, lo], [hi, lo], [hi, hi], [lo, hi]])
    pts = []
    for _ in range(laps):
        for k in range(4):
            a, b = corners[k], corners[(k + 1) % 4]
            L = np.linalg.norm(b - a)
            m = int(L // step)
            t = np.arange(m) / m
            pts.append(a + (b - a) * t[:, None])
    xy = np.concatenate(pts)
    d = np.roll(xy, -1, axis=0) - xy
    yaw = np.arctan2(d[:, 1], d[:, 0])
    return np.column_stack([xy, yaw])


def ray_cast(pose, segs, n_beams=360, max_range=30.0):
    """Hit points (robot frame) of beams from pose against segments."""
    ang = np.linspace(-np.pi, np.pi, n_beams, endpoint=False)
    dirs = np.column_stack([np.cos(ang + pose[2]), np.sin(ang + pose[2])])
    o = pose[:2]
    a, b = segs[:, :2], segs[:, 2:]
    e = b - a  # (S, 2)
    # solve o + t d = a + s e
    den = dirs[:, None, 0] * e[None, :, 1] - dirs[:, None, 1] * e[None, :, 0]
    ao = a[None] - o
    with np.errstate(divide="ignore", invalid="ignore"):
        t = (ao[..., 0] * e[None, :, 1] - ao[..., 1] * e[None, :, 0]) / den
        s = (ao[..., 0] * dirs[:, None, 1] - ao[..., 1] * dirs[:, None, 0]) / den
    ok = (np.abs(den) > 1e-12) & (t > 0) & (s >= 0) & (s <= 1)
    t = np.where(ok, t, np.inf)
    r = t.min(axis=1)
    hit = r < max_range
    return np.column_stack([np.cos(ang[hit]) * r[hit], np.sin(ang[hit]) * r[hit]])


def make_run(seed=0, laps=1, n_points=100, range_noise=0.03, outliers=0.1, odo_yaw_bias=0.002,
             odo_noise=(0.02, 0.004), blind=None):
    """Truth, virtual scans and odometry increments of a synthetic loop.

    blind = (first, last) 0-based scans where the scanner sees no wall (only clutter).
    """
    rng = np.random.default_rng(seed)
    segs, ids = rectangles_map()
    truth = loop_path(laps=laps)
    scans = []
    for i, p in enumerate(truth):
        pts = ray_cast(p, segs)
        pts = pts + rng.normal(0, range_noise, pts.shape)
        if blind is not None and blind[0] <= i <= blind[1]:
            pts = pts[:0]
        k = int(outliers * max(len(pts), 20))
        clutter = rng.uniform(-10, 10, (k, 2))  # unmapped objects
        pts = np.concatenate([pts, clutter])
        if len(pts) > n_points:
            pts = pts[rng.choice(len(pts), n_points, replace=False)]
        scans.append(pts)
    true_inc = se2_relative(truth[:-1], truth[1:])
    noisy = true_inc + rng.normal(0, 1, true_inc.shape) * [odo_noise[0], odo_noise[0], odo_noise[1]]
    noisy[:, 2] += odo_yaw_bias
    odo = [np.array([0.0, 0.0, 0.0])]
    for u in noisy:
        odo.append(se2_compose(odo[-1], u))
    odo = np.array(odo)
    inc = np.vstack([np.zeros((1, 3)), se2_relative(odo[:-1], odo[1:])])
    return {"segments": segs, "building_ids": ids, "truth": truth, "scans": scans, "increments": inc,
            "odometry": odo}


def errors(est, truth):
    e = np.hypot(est[:, 0] - truth[:, 0], est[:, 1] - truth[:, 1])
    ey = np.abs(wrap_angle(est[:, 2] - truth[:, 2]))
    return e, ey


# The 2D defaults without the Radish options (polyline model, Cauchy weights, correlative
# restart, weak-match hypotheses, sweep deskew): the base on which one option's tests turn it on.
PLAIN_2D = dict(model_densify=0.0, icp_robust=0.0, recover_yaw=0.0, hyp_min_turn=0.0, hyp_max_overlap=1.01,
                deskew_sweep=0.0, deskew_fixed_period=False)


def plain_2d(**kw):
    from backend.algorithms.slam import SlamConfig

    return SlamConfig.for_scan_kind("2d", **{**PLAIN_2D, **kw})
