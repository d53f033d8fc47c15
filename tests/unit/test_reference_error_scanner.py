"""The scanner's yaw term of the reference's error model: the line sweep and the unit's calibration
(reference_error.sweep_yaw / sensor_covariances) and the dataset settings it is read from
(pipelines.reference.scanner_yaw)."""

from types import SimpleNamespace

import numpy as np
import pytest

from backend.algorithms import reference_error as re_
from backend.algorithms.map_registration import RegistrationConfig, register_scan
from backend.pipelines import reference as ref
from tests.unit.test_reference_error import ROOM, _points_on

SCANDRIVE = re_.ErrorModelConfig(line_sweep=0.5 / 75.0, drive_rate=np.pi / 1.2)  # LMS 291 on the ScanDriveDuo


def test_sweep_grows_with_turn_rate_and_vanishes_without_a_sweep():
    rates = np.deg2rad([-30.0, 0.0, 10.0, 30.0])
    b = re_.sweep_yaw(rates, np.zeros(4), SCANDRIVE)
    # the horizon beam is measured half a line (3.3 ms) after the line's instant: the drive's
    # 150 deg/s turn it 0.5 deg, the robot's own turn adds
    assert np.rad2deg(b[1]) == pytest.approx(0.5, rel=1e-9)
    assert np.all(np.diff(b) > 0)
    assert np.allclose(np.diff(b) / np.diff(rates), 0.5 / 75.0 / 2)
    # a fixed scanner on a robot standing still, or lines that are instants: nothing
    assert np.all(re_.sweep_yaw(rates, 0.0, re_.ErrorModelConfig(line_sweep=0.0, drive_rate=np.pi / 1.2)) == 0)
    assert re_.sweep_yaw([0.0], [0.0], re_.ErrorModelConfig(line_sweep=0.5 / 75.0))[0] == 0
    # higher beams come later in the line: the first beam (straight down) at once, the last after the sweep
    el = np.deg2rad([-90.0, 0.0, 20.0, 90.0])
    b_el = re_.sweep_yaw(np.zeros(4), el, SCANDRIVE)
    assert b_el[0] == 0 and np.all(np.diff(b_el) > 0) and np.rad2deg(b_el[-1]) == pytest.approx(1.0)
    assert re_.sweep_yaw([0.0], [np.nan], SCANDRIVE)[0] == pytest.approx(b[1])  # unknown: the horizon


def test_sensor_covariance_is_yaw_only_at_the_axis_and_adds_the_calibration():
    cfg = re_.ErrorModelConfig(line_sweep=0.5 / 75.0, drive_rate=np.pi / 1.2, mount_yaw_sigma=np.deg2rad(0.2))
    C = re_.sensor_covariances([0.3, 1.0], [0.0, 0.2], [0.0, 0.1], cfg)
    b = re_.sweep_yaw([0.0, 0.2], [0.0, 0.1], cfg)
    assert np.allclose(C[:, 2, 2], b ** 2 + np.deg2rad(0.2) ** 2)
    assert np.allclose(C[:, :2, :], 0.0)  # the scanner's centre on the robot's origin: no lever arm
    # off the origin the scanner's yaw moves the robot's position too, across the lever arm
    off = re_.sensor_covariances([0.0], [0.0], [0.0], re_.ErrorModelConfig(mount_yaw_sigma=0.01, mount_xy=(0.5, 0.0)))
    assert off[0, 1, 1] == pytest.approx((0.5 * 0.01) ** 2) and off[0, 0, 0] == pytest.approx(0.0)
    assert np.allclose(re_.sensor_covariances([0.2], [0.5], [0.0], re_.ErrorModelConfig()), 0.0)


def test_sweep_yaw_is_what_the_registration_of_swept_points_finds():
    """Wall points taken during the drive's turn but assembled at each line's instant (turned back by
    the beam's delay, which grows with its elevation) and registered against the walls: the pose's
    yaw error is the predicted sweep, at the points' mean elevation."""
    pose = np.array([0.4, -0.2, 0.3])
    heights = np.array([1.0, 2.5, 4.0, 6.0])
    true = _points_on(ROOM, pose, step=0.1, heights=heights)
    z0 = 0.8  # the scanner's centre above the robot's origin
    rate = np.deg2rad(25.0)  # the robot turning too
    el = np.arctan2(true[:, 2] - z0, np.hypot(true[:, 0], true[:, 1]))
    turn = re_.sweep_yaw(np.full(len(el), rate), el, SCANDRIVE)  # each point's own delay
    c, s = np.cos(-turn), np.sin(-turn)
    seen = np.column_stack([c * true[:, 0] - s * true[:, 1], s * true[:, 0] + c * true[:, 1], true[:, 2]])
    est, _, ok, *_ = register_scan(seen[:, :2], pose, ROOM, RegistrationConfig(map_corner_sigma=0.0))
    assert ok
    predicted = re_.sweep_yaw([rate], re_.scan_elevations([seen], z0), SCANDRIVE)[0]
    assert est[2] - pose[2] == pytest.approx(predicted, rel=0.1)
    assert np.hypot(*(est[:2] - pose[:2])) < 0.01  # a turn about the scanner's axis: yaw only


def _ds(extra, simulated=True):
    return SimpleNamespace(manifest=SimpleNamespace(name="d", extra=extra, simulated=simulated))


SCANNER = {"n_lines": 180, "n_beams": 181, "beam_resolution_deg": 1.0, "first_beam_deg": -90.0, "scan_period": 1.2,
           "mount_xyz": [0.0, 0.0, 0.8]}
REALISM = {"profile": "realistic", "timing": {"mirror_rate_hz": 75.0, "beam_sweep": True},
           "calibration": {"encoder_offset_bound_deg": 0.3, "tilt_bound_deg": [0.3, 0.3, 0.3]}}


def test_scanner_settings_from_the_dataset():
    real = ref.scanner_yaw(_ds({"scanner": SCANNER, "realism": REALISM}))
    assert real["drive_rate"] == pytest.approx(np.pi / 1.2) and real["line_sweep"] == pytest.approx(1 / 150)
    # encoder +-0.3 deg (every line) and the two scanners' +-0.3 deg (half the lines each), uniform
    assert np.rad2deg(real["mount_yaw_sigma"]) == pytest.approx(np.sqrt(0.09 / 3 + 0.09 / 6))
    # the ideal simulation, or one made before the realistic profile: no such error
    for extra in ({"scanner": SCANNER, "realism": {"profile": "ideal"}}, {"scanner": SCANNER}):
        s = ref.scanner_yaw(_ds(extra))
        assert s["line_sweep"] == 0 and s["mount_yaw_sigma"] == 0
    # a real recording of a rotating unit that says nothing: the LMS 291's sweep, an uncalibrated unit
    s = ref.scanner_yaw(_ds({"scanner": SCANNER}, simulated=False))
    assert s["line_sweep"] == pytest.approx(ref.LMS291_LINE_SWEEP_S) and s["mount_yaw_sigma"] > 0
    # no rotating unit described: no drive, no term unless set
    s = ref.scanner_yaw(_ds({}, simulated=False))
    assert s.get("drive_rate", 0) == 0 and s["line_sweep"] == 0 and s["mount_yaw_sigma"] == 0
    # the settings win: an assembly that timed each beam, a calibrated unit
    s = ref.scanner_yaw(_ds({"scanner": SCANNER, "realism": REALISM, ref.LINE_SWEEP_KEY: 0,
                             ref.ANGLE_TOLERANCE_KEY: 0.05}))
    assert s["line_sweep"] == 0 and np.rad2deg(s["mount_yaw_sigma"]) == pytest.approx(0.05 / np.sqrt(2))
    with pytest.raises(ValueError, match="line_sweep_s"):
        ref.scanner_yaw(_ds({ref.LINE_SWEEP_KEY: "fast"}))
    with pytest.raises(ValueError, match="scanner_angle_tolerance_deg"):
        ref.scanner_yaw(_ds({ref.ANGLE_TOLERANCE_KEY: -1}))


def test_compensated_sweep_leaves_its_residual_beside_the_calibration():
    cfg = re_.ErrorModelConfig(line_sweep=0.5 / 75.0, drive_rate=np.pi / 1.2, mount_yaw_sigma=np.deg2rad(0.2))
    b = re_.sweep_yaw([0.1], [0.2], cfg)[0]
    full = re_.sensor_covariances([0.0], [0.1], [0.2], cfg)[0, 2, 2]
    done = re_.sensor_covariances([0.0], [0.1], [0.2], re_.ErrorModelConfig(
        **{**cfg.to_json(), "sweep_residual": ref.LINE_SWEEP_RESIDUAL}))[0, 2, 2]
    assert full == pytest.approx(b ** 2 + np.deg2rad(0.2) ** 2)
    assert done == pytest.approx((ref.LINE_SWEEP_RESIDUAL * b) ** 2 + np.deg2rad(0.2) ** 2)
    assert np.sqrt(done) < 0.5 * np.sqrt(full)  # the calibration is most of what is left


def test_line_sweep_to_take_out_from_the_dataset():
    sw = ref.line_sweep(_ds({"scanner": {**SCANNER, "mount_rpy": [0.0, 0.0, 0.1]}, "realism": REALISM}))
    assert sw.sweep == pytest.approx(1 / 150) and sw.drive_rate == pytest.approx(np.pi / 1.2)
    assert sw.lines == 90 and sw.period == 1.2 and sw.mount == (0.0, 0.0, 0.8, 0.0, 0.0, 0.1)
    assert sw.line_times()[1] == pytest.approx(1.2 / 90)
    # nothing to take out: the ideal simulation, a sweep set to 0, no rotating unit described
    for ds in (_ds({"scanner": SCANNER, "realism": {"profile": "ideal"}}),
               _ds({"scanner": SCANNER, "realism": REALISM, ref.LINE_SWEEP_KEY: 0}),
               _ds({ref.LINE_SWEEP_KEY: 0.0067}, simulated=False)):
        assert ref.line_sweep(ds) is None
    with pytest.raises(ValueError, match="extra.scanner"):
        ref.line_sweep(_ds({"scanner": {**SCANNER, "mount_rpy": ["up"]}, "realism": REALISM}))


def test_error_config_knows_whether_the_sweep_was_taken_out():
    ds = _ds({"scanner": SCANNER, "realism": REALISM, ref.MAP_ACCURACY_KEY: 0.04})
    assert ref.error_config(ds).sweep_residual == 1.0
    assert ref.error_config(ds, SimpleNamespace(line_sweep=None)).sweep_residual == 1.0
    assert ref.error_config(ds, SimpleNamespace(line_sweep={"sweep": 1 / 150})).sweep_residual == \
        pytest.approx(0.1 / np.sqrt(3))


L_WALLS = np.array([[-8.0, -5.0, 9.0, -5.0], [9.0, -5.0, 9.0, 6.0], [9.0, 6.0, -2.0, 6.0],
                    [-2.0, 6.0, -8.0, 1.0], [-8.0, 1.0, -8.0, -5.0]])


def _offset_points(pts, b, o):
    """Points as two scanners back to back measure them: the one of azimuths [0, pi) with range
    offset b[0] and optical-centre offset o[0] (its frame turned with the drive to the point's
    azimuth), the other with b[1], o[1]."""
    az = np.arctan2(pts[:, 1], pts[:, 0])
    h = (np.mod(az, 2 * np.pi) >= np.pi).astype(int)
    u = np.column_stack([np.cos(az), np.sin(az)])
    ot = np.asarray(o)[h]
    shift = np.asarray(b)[h][:, None] * u + np.column_stack([u[:, 0] * ot[:, 0] - u[:, 1] * ot[:, 1],
                                                             u[:, 1] * ot[:, 0] + u[:, 0] * ot[:, 1]])
    return pts + shift


def test_offsets_term_is_calibrated_against_drawn_scanner_offsets():
    """Monte Carlo: each scanner's range offset N(0, 12 mm) and optical-centre offset uniform in
    +-10 mm per axis, drawn as the model assumes; the scan registered with those offsets must
    have its pose error inside the predicted 1 / 2 sigma regions about 68 % / 95 % of the draws."""
    rng = np.random.default_rng(5)
    pose = np.array([1.0, 0.5, 0.2])
    pts = _points_on(L_WALLS, pose, step=0.2)
    cfg = re_.ErrorModelConfig(map_accuracy=0.0, range_offset_sigma=0.012, centre_offset_sigma=0.01 / np.sqrt(3))
    errs, covs = [], []
    for _ in range(300):
        moved = _offset_points(pts, rng.normal(0, 0.012, 2), rng.uniform(-0.01, 0.01, (2, 2)))
        est, _, ok, *_ = register_scan(moved, pose, L_WALLS, RegistrationConfig(map_corner_sigma=0.0))
        assert ok
        errs.append(est - pose)
        covs.append(re_.scan_geometry(moved, est, L_WALLS, cfg).offsets_covariance)
    cov = re_.coverage(np.array(errs), np.array(covs))
    for comp in ("x", "y", "yaw", "position"):
        assert 0.58 <= cov[comp]["1sigma"] <= 0.78, (comp, cov[comp])
        assert 0.90 <= cov[comp]["2sigma"] <= 0.99, (comp, cov[comp])
    # without stated offsets the term is none
    assert not re_.scan_geometry(pts, pose, L_WALLS).offsets_covariance.any()


def test_offsets_settings_from_the_dataset():
    from backend.pipelines import reference_scanner as rs

    cal = {**REALISM["calibration"], "offset_bound_mm": [10.0, 10.0, 10.0]}
    sim = rs.scanner_offsets(_ds({"scanner": SCANNER, "realism": {**REALISM, "calibration": cal,
                                                                  "range": {"offset_sigma": 0.012}}}))
    assert sim["range_offset_sigma"] == pytest.approx(0.012)
    assert sim["centre_offset_sigma"] == pytest.approx(0.01 / np.sqrt(3)) and sim["mount_z"] == 0.8
    # the ideal simulation: none; a real rotating unit that says nothing: the datasheet, an uncalibrated unit
    ideal = rs.scanner_offsets(_ds({"scanner": SCANNER, "realism": {"profile": "ideal"}}))
    assert ideal["range_offset_sigma"] == 0 and ideal["centre_offset_sigma"] == 0
    real = rs.scanner_offsets(_ds({"scanner": SCANNER}, simulated=False))
    assert real["range_offset_sigma"] == pytest.approx(0.035 / 3)
    assert real["centre_offset_sigma"] == pytest.approx(0.01 / np.sqrt(3))
    # the settings win
    s = rs.scanner_offsets(_ds({"scanner": SCANNER, rs.RANGE_OFFSET_KEY: 0.005, rs.CENTRE_OFFSET_KEY: 3.0},
                               simulated=False))
    assert s["range_offset_sigma"] == 0.005 and s["centre_offset_sigma"] == pytest.approx(0.003 / np.sqrt(3))
    with pytest.raises(ValueError, match=rs.RANGE_OFFSET_KEY):
        rs.scanner_offsets(_ds({rs.RANGE_OFFSET_KEY: -1}))
    cfg = ref.error_config(_ds({"scanner": SCANNER, "realism": {**REALISM, "range": {"offset_sigma": 0.012}}}))
    assert cfg.range_offset_sigma == pytest.approx(0.012) and cfg.mount_z == 0.8
