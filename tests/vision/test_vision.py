"""Tests of helixopt.vision.tracker: the microscope renderer and the OpenCV robot tracker.

Truth comes from rendered sequences whose poses we set. The error bounds are derived from an
independent model of the silhouette, not from the tracker: ``_exact_silhouette`` rasterises the
set of points within ``wire_radius`` of the helix centre line on a 0.2 µm grid with a k-d tree
(no OpenCV) and returns its centroid and principal axis in the body frame. For the paper's TS
(L = 75 µm, R = 15.75 µm, λ = 30 µm, N = 2.5, wire radius 4 µm) that silhouette's centroid moves
up to 1.62 µm from the helix centre with the rotation phase (lateral ∝ cos φ, axial ∝ sin 2φ,
because 2.5 turns leave half a turn unbalanced) and its axis tilts by up to ±4°: the *false
displacement* of the paper's Fig. 12, which a barycentre tracker cannot avoid frame by frame.
"""

from __future__ import annotations

import math
import os

import numpy as np
import pytest
from scipy.spatial import cKDTree

from helixopt.core.exceptions import ConfigError, HelixoptError
from helixopt.sim.microscope import MicroscopeRenderer, synthetic_video
from helixopt.vision.frames import VisionError
from helixopt.vision.tracker import STATUSES, Measurement, RobotTracker
from helixopt.vision.video import TRACK_COLUMNS, read_track, track_video, write_video

GEOM = {"length": 75e-6, "radius": 15.75e-6, "pitch": 30e-6, "wire_radius": 4e-6}
UM = 1e6


def _exact_silhouette(phase: float, h: float = 0.2e-6) -> tuple[float, float, float]:
    """Body-frame centroid (axial, lateral; m) and axis tilt (rad) of the ideal silhouette."""
    L, R, lam, r = GEOM["length"], GEOM["radius"], GEOM["pitch"], GEOM["wire_radius"]
    s = np.linspace(-L / 2, L / 2, 3000)
    tree = cKDTree(np.c_[s, R * np.cos(2 * np.pi * s / lam + phase)])
    gs = np.arange(-L / 2 - r, L / 2 + r, h)
    gl = np.arange(-R - r, R + r, h)
    S, Lg = np.meshgrid(gs, gl)
    P = np.c_[S.ravel(), Lg.ravel()]
    d, _ = tree.query(P, distance_upper_bound=1.01 * r)
    P = P[d <= r]
    c = P.mean(axis=0)
    Q = P - c
    C = Q.T @ Q / len(Q)
    tilt = 0.5 * math.atan2(2 * C[0, 1], C[0, 0] - C[1, 1])
    return float(c[0]), float(c[1]), tilt


def _exact_variance_difference(h: float = 0.2e-6) -> float:
    """σ_s² − σ_l² (m²) of the ideal silhouette at phase 0 (axial minus lateral variance)."""
    L, R, lam, r = GEOM["length"], GEOM["radius"], GEOM["pitch"], GEOM["wire_radius"]
    s = np.linspace(-L / 2, L / 2, 3000)
    tree = cKDTree(np.c_[s, R * np.cos(2 * np.pi * s / lam)])
    S, Lg = np.meshgrid(np.arange(-L / 2 - r, L / 2 + r, h), np.arange(-R - r, R + r, h))
    P = np.c_[S.ravel(), Lg.ravel()]
    d, _ = tree.query(P, distance_upper_bound=1.01 * r)
    P = P[d <= r]
    return float(np.var(P[:, 0]) - np.var(P[:, 1]))


@pytest.fixture(scope="module")
def silhouette_table() -> dict[str, np.ndarray]:
    """The exact silhouette on a 48-phase grid (the functions are smooth and 2π-periodic)."""
    ph = np.linspace(0, 2 * np.pi, 48, endpoint=False)
    vals = np.array([_exact_silhouette(p) for p in ph])
    return {"phase": ph, "along": vals[:, 0], "lat": vals[:, 1], "tilt": vals[:, 2]}


def _interp(table: dict, key: str, phase: np.ndarray) -> np.ndarray:
    p = np.mod(phase, 2 * np.pi)
    xp = np.r_[table["phase"], 2 * np.pi]
    fp = np.r_[table[key], table[key][0]]
    return np.interp(p, xp, fp)


def _arrays(ms: list[Measurement]) -> dict[str, np.ndarray]:
    return {
        "x": np.array([m.x for m in ms]),
        "y": np.array([m.y for m in ms]),
        "h": np.array([m.heading for m in ms]),
        "rx": np.array([m.raw_x for m in ms]),
        "ry": np.array([m.raw_y for m in ms]),
        "rh": np.array([m.raw_heading for m in ms]),
        "conf": np.array([m.confidence for m in ms]),
        "status": np.array([m.status for m in ms]),
    }


def _body_errors(v, x, y):
    """Position errors (m) split along and across the true heading."""
    dx, dy = x - v.x, y - v.y
    c, s = np.cos(v.heading), np.sin(v.heading)
    return dx * c + dy * s, -dx * s + dy * c


def _angle_err_deg(a, b):
    return np.degrees(np.abs(np.angle(np.exp(1j * (np.asarray(a) - np.asarray(b))))))


CLEAN = {"noise": 0.0, "illumination": 0.0, "blur": 0.0}
NOISY = {"noise": 8.0, "illumination": 0.35, "blur": 1.5}


# ---------------------------------------------------------------------------------------------
# the silhouette model itself
# ---------------------------------------------------------------------------------------------


def test_exact_silhouette_false_displacement_has_the_expected_symmetry(silhouette_table):
    # Independent of the image pipeline: half a turn unbalanced gives a lateral centroid
    # offset ∝ cos φ of order 2R/(πN)·(arc-length weighting) and an axial one ∝ sin 2φ.
    t = silhouette_table
    ph = t["phase"]
    assert np.max(np.abs(t["lat"])) == pytest.approx(1.62e-6, abs=0.05e-6)
    assert np.corrcoef(t["lat"], np.cos(ph))[0, 1] > 0.99
    assert np.corrcoef(t["along"], np.sin(2 * ph))[0, 1] > 0.99
    assert np.degrees(np.max(np.abs(t["tilt"]))) == pytest.approx(4.0, abs=0.2)
    # a uniform (not arc-length weighted) sine would give 2R/(5π) = 2.0 µm: same order
    assert np.max(np.abs(t["lat"])) < 2 * GEOM["radius"] / (5 * np.pi)


# ---------------------------------------------------------------------------------------------
# the barycentre measures the silhouette
# ---------------------------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("camera", "pos_tol", "ang_tol"),
    [
        # clean: 1/16-px vertex rounding and the integer-pixel wire width (16 px for 8 µm at
        # 0.5 µm/px, exact) leave only anti-aliasing quantisation: ≤ 0.1 px = 0.05 µm
        (CLEAN, 0.05e-6, 0.15),
        # noisy (σ = 8 grey levels on ~150, 35 % uneven light, 1.5 px blur): noise on N ≈ 6000
        # silhouette pixels moves the weighted centroid by σ_I/I·√N·(L/√12)/N ≈ 0.06 px; the
        # light gradient left after flattening and blur widening add ≲ 0.2 px → 0.15 µm bound
        (NOISY, 0.15e-6, 0.5),
    ],
    ids=["clean", "noisy"],
)
def test_raw_barycentre_matches_the_exact_silhouette_centroid(
    silhouette_table, camera, pos_tol, ang_tol
):
    cam = MicroscopeRenderer(seed=5, **camera)
    # rotation at 3.3 Hz, 30 fps: phases sweep the whole circle; the robot stays in view
    v = synthetic_video(
        40, renderer=cam, heading=2.2, start=(10e-6, -5e-6), rotation_frequency=3.3, seed=1
    )
    ms = RobotTracker(0.5).track(v.frames)
    a = _arrays(ms)
    assert set(a["status"]) == {"ok"}
    along, lat = _body_errors(v, a["rx"], a["ry"])
    e_along = along - _interp(silhouette_table, "along", v.phase)
    e_lat = lat - _interp(silhouette_table, "lat", v.phase)
    assert np.max(np.hypot(e_along, e_lat)) < pos_tol
    # axis: the heading is the silhouette's principal axis, tilted by the exact model's tilt
    tilt = _interp(silhouette_table, "tilt", v.phase)
    err = _angle_err_deg(a["rh"][10:], v.heading[10:] + tilt[10:])  # after the sign is fixed
    assert np.max(err) < ang_tol


# ---------------------------------------------------------------------------------------------
# error distributions against the truth
# ---------------------------------------------------------------------------------------------

FALSE_DISP_MAX = 1.62e-6  # from test_exact_silhouette_... above (max |centroid offset|)
TILT_MAX_DEG = 4.0


@pytest.mark.parametrize("impurities", [0, 30], ids=["no-impurities", "impurities"])
@pytest.mark.parametrize("camera", [CLEAN, NOISY], ids=["clean", "noisy"])
def test_centroid_and_heading_error_distributions(camera, impurities):
    cam = MicroscopeRenderer(seed=11, **camera)
    v = synthetic_video(
        150,
        renderer=cam,
        heading=0.0,
        turn_rate=0.25,
        start=(-110e-6, -50e-6),  # the 192 µm arc stays in the 320 × 240 µm view
        n_impurities=impurities,
        seed=4,
    )
    ms = RobotTracker(0.5).track(v.frames)
    a = _arrays(ms)
    ok = a["status"] == "ok"
    e = np.hypot(a["x"] - v.x, a["y"] - v.y)
    he = _angle_err_deg(a["h"], v.heading)
    sel = ok.copy()
    sel[:10] = False  # head/tail sign needs a few frames of motion
    q = {
        "median_um": float(np.median(e[ok]) * UM),
        "p95_um": float(np.percentile(e[ok], 95) * UM),
        "max_um": float(np.max(e[ok]) * UM),
        "heading_median_deg": float(np.median(he[sel])),
        "heading_p95_deg": float(np.percentile(he[sel], 95)),
        "heading_max_deg": float(np.max(he[sel])),
        "ok_fraction": float(ok.mean()),
    }
    print(f"\nerror distribution {camera} impurities={impurities}: {q}")
    if impurities == 0:
        # every frame is a clean detection; the error is the rotation-phase false
        # displacement (≤ 1.62 µm) plus the measurement error bounded in the test above
        assert ok.all()
        assert q["max_um"] < (FALSE_DISP_MAX + 0.15e-6) * UM
        assert q["heading_max_deg"] < TILT_MAX_DEG + 0.5
    else:
        # Impurities drifting past merge with the robot for a few frames. A merged blob more
        # than 8 % larger than the robot is reported "occluded"; below that it stays "ok"
        # with a bias of at most its mass share times its lever arm:
        #     0.08/1.08 · (L/2 + wire + largest impurity radius 8 µm) = 3.6 µm,
        # on top of the false displacement. Most frames have no contact, so the median obeys
        # the clean bound.
        bias_max = 0.08 / 1.08 * (GEOM["length"] / 2 + GEOM["wire_radius"] + 8e-6)
        assert q["ok_fraction"] > 0.8
        assert set(a["status"]) <= {"ok", "occluded"}
        assert q["median_um"] < (FALSE_DISP_MAX + 0.15e-6) * UM
        assert q["max_um"] < (FALSE_DISP_MAX + bias_max + 0.15e-6) * UM
        # heading: a point mass share m at body position (a, b) turns the principal axis by
        # ½·atan(2 m a b / (σ_s² − σ_l²)); with m = 0.074, a ≤ 41.5 µm, b ≤ 27.75 µm and the
        # silhouette's σ_s² − σ_l² (computed below from the exact model) that is the worst case
        m_, a_, b_ = 0.08 / 1.08, GEOM["length"] / 2 + GEOM["wire_radius"], 27.75e-6
        var_diff = _exact_variance_difference()
        turn_max = np.degrees(0.5 * np.arctan2(2 * m_ * a_ * b_, var_diff))
        assert q["heading_max_deg"] < TILT_MAX_DEG + turn_max
        assert q["heading_median_deg"] < TILT_MAX_DEG  # most frames: no contact
        bad = ~ok
        if bad.any():
            # occluded frames keep following the robot, with lower confidence. Their bias is
            # bounded by the larger of: a merged blob ≤ 12 % too big left unsplit,
            # 0.12/1.12·(L/2 + wire + 8 µm) = 4.9 µm, and the wire cut away under an opened
            # and dilated 8 µm impurity, ≤ 18 µm × 8 µm = 144 µm² of 1476 µm², 4.5 µm.
            occ_bias = 0.12 / 1.12 * (GEOM["length"] / 2 + GEOM["wire_radius"] + 8e-6)
            assert np.max(e[bad]) < FALSE_DISP_MAX + occ_bias
            assert np.max(a["conf"][bad]) < np.median(a["conf"][ok])


@pytest.mark.parametrize("um_per_px", [0.3, 0.75, 1.0])
def test_errors_across_the_papers_image_scales(um_per_px):
    # 65-75 µm scale bars imply ≈ 0.3-1 µm/px. The wire is drawn an integer number of pixels
    # wide (8 µm → 27, 11, 8 px), so its width is off by ≤ 0.5 px, which moves the
    # silhouette's centroid by a small fraction of that: allow 0.25 µm over the exact bound.
    cam = MicroscopeRenderer(640, 480, um_per_px, seed=3, noise=6.0, illumination=0.3, blur=1.2)
    v = synthetic_video(45, renderer=cam, heading=0.5, start=(-10e-6, -10e-6), seed=1)
    a = _arrays(RobotTracker(um_per_px).track(v.frames))
    assert (a["status"] == "ok").all()
    e = np.hypot(a["x"] - v.x, a["y"] - v.y)
    assert np.max(e) < FALSE_DISP_MAX + 0.25e-6
    he = _angle_err_deg(a["h"][10:], v.heading[10:])
    assert np.max(he) < TILT_MAX_DEG + 0.6


def test_adaptive_threshold_tracks_as_well_under_uneven_light():
    cam = MicroscopeRenderer(seed=3, **NOISY)
    v = synthetic_video(60, renderer=cam, heading=-1.0, start=(30e-6, 40e-6), seed=2)
    for method in ("adaptive", 0.3):
        a = _arrays(RobotTracker(0.5, threshold=method).track(v.frames))
        assert (a["status"] == "ok").all()
        assert np.max(np.hypot(a["x"] - v.x, a["y"] - v.y)) < FALSE_DISP_MAX + 0.5e-6


# ---------------------------------------------------------------------------------------------
# the rotation-phase false displacement and smoothing (Fig. 12)
# ---------------------------------------------------------------------------------------------


def _cv_filter_gain(f: float, bandwidth: float) -> float:
    """|H(j2πf)| of the steady-state constant-velocity Kalman filter (second order,
    ζ = 1/√2, ω_n = 2π·bandwidth): H(s) = (2ζω_n s + ω_n²)/(s² + 2ζω_n s + ω_n²)."""
    w, wn, z = 2 * np.pi * f, 2 * np.pi * bandwidth, 1 / np.sqrt(2)
    return abs((2j * z * wn * w + wn**2) / (-(w**2) + 2j * z * wn * w + wn**2))


def _alias(f: float, fs: float = 30.0) -> float:
    return abs(f - fs * round(f / fs))


@pytest.mark.parametrize(
    "f_rot",
    [
        4.24,  # 38.5 µm/s at 9.07 µm per turn: the paper's tracking speed
        28.0,  # near the step-out: aliased by the 30 fps camera to 2 Hz (its 2φ term to 4 Hz)
    ],
)
def test_smoothing_reduces_rotation_phase_false_displacement(silhouette_table, f_rot):
    # The raw false displacement is the silhouette model's: a cos φ lateral term and a sin 2φ
    # axial term. A 1 Hz smoother passes each with the filter gain at its (aliased)
    # frequency, so the predicted RMS reduction follows from the closed-form gain; the
    # camera's Nyquist limit makes the 28 Hz case (alias 2 Hz) much less reducible.
    cam = MicroscopeRenderer(seed=8, noise=3.0)
    v = synthetic_video(
        150,
        renderer=cam,
        heading=0.3,
        start=(-110e-6, -30e-6),
        speed=38.5e-6,
        rotation_frequency=f_rot,
        seed=6,
    )
    raw = _arrays(RobotTracker(0.5).track(v.frames))
    smo = _arrays(RobotTracker(0.5, smoothing=1.0).track(v.frames))
    assert (raw["status"] == "ok").all() and (smo["status"] == "ok").all()
    # the raw error IS the silhouette's false displacement (corr > 0.99 with the exact model)
    _, lat_raw = _body_errors(v, raw["x"], raw["y"])
    model_lat = _interp(silhouette_table, "lat", v.phase)
    assert np.corrcoef(lat_raw, model_lat)[0, 1] > 0.99
    k = slice(45, None)  # after 1.5 s the filter (1 Hz) has converged
    rms_raw = np.sqrt(np.mean((raw["x"][k] - v.x[k]) ** 2 + (raw["y"][k] - v.y[k]) ** 2))
    rms_smo = np.sqrt(np.mean((smo["x"][k] - v.x[k]) ** 2 + (smo["y"][k] - v.y[k]) ** 2))
    lat_rms = np.sqrt(np.mean(silhouette_table["lat"] ** 2))
    ax_rms = np.sqrt(np.mean(silhouette_table["along"] ** 2))
    g1 = _cv_filter_gain(_alias(f_rot), 1.0)
    g2 = _cv_filter_gain(_alias(2 * f_rot), 1.0)
    predicted = np.hypot(lat_rms, ax_rms) / np.hypot(g1 * lat_rms, g2 * ax_rms)
    measured = rms_raw / rms_smo
    print(
        f"\nf_rot={f_rot} Hz: false displacement RMS raw {rms_raw * UM:.3f} µm, "
        f"smoothed {rms_smo * UM:.3f} µm, reduction {measured:.2f} (predicted {predicted:.2f})"
    )
    # the discrete 30 Hz filter and the 3.5 s window differ a little from the continuous
    # steady state: within 25 %
    assert measured == pytest.approx(predicted, rel=0.25)
    assert measured > (3.0 if f_rot < 15 else 1.3)
    # a constant-velocity filter follows constant velocity without lag
    along_smo, _ = _body_errors(v, smo["x"], smo["y"])
    assert abs(np.mean(along_smo[k])) < 0.2e-6
    # the heading's phase wobble is smoothed as well
    hr = _angle_err_deg(raw["h"][k], v.heading[k])
    hs = _angle_err_deg(smo["h"][k], v.heading[k])
    assert np.sqrt(np.mean(hs**2)) < np.sqrt(np.mean(hr**2))
    if f_rot < 15:
        assert np.sqrt(np.mean(hs**2)) < 0.5 * np.sqrt(np.mean(hr**2))


def test_smoothing_follows_a_turn_with_bounded_lag():
    # 38.5 µm/s on a 0.5 rad/s turn (radius 77 µm): the CV model's lag on curvature is
    # a v²/(r ω_n²) ≈ 19.25 µm/s² / (2π·1 Hz)² ≈ 0.5 µm; bound 1.0 µm on the mean error
    cam = MicroscopeRenderer(seed=9, noise=3.0)
    v = synthetic_video(150, renderer=cam, heading=0.0, turn_rate=0.5, start=(0, -60e-6), seed=3)
    a = _arrays(RobotTracker(0.5, smoothing=1.0).track(v.frames))
    e = np.hypot(a["x"] - v.x, a["y"] - v.y)[45:]
    assert np.mean(e) < 1.0e-6


def test_wobble_heading_error_and_smoothing():
    # a 6° precession cone (spin-top motion) swings the imaged axis by ±6° at the rotation
    # rate on top of the ±4° silhouette tilt; the smoother removes most of it
    cam = MicroscopeRenderer(seed=4, noise=3.0)
    w = math.radians(6.0)
    v = synthetic_video(120, renderer=cam, heading=1.0, start=(-30e-6, -40e-6), wobble=w, seed=2)
    raw = _arrays(RobotTracker(0.5).track(v.frames))
    smo = _arrays(RobotTracker(0.5, smoothing=1.0).track(v.frames))
    hr = _angle_err_deg(raw["h"][45:], v.heading[45:])
    hs = _angle_err_deg(smo["h"][45:], v.heading[45:])
    assert np.max(hr) < 6.0 + TILT_MAX_DEG + 1.0
    assert np.max(hr) > 4.5  # the wobble is visible in the raw axis
    assert np.sqrt(np.mean(hs**2)) < 0.5 * np.sqrt(np.mean(hr**2))


def test_uneven_mass_offset_biases_the_barycentre_and_is_corrected_when_known():
    cam = MicroscopeRenderer(seed=1, noise=3.0)
    off = 5e-6
    v = synthetic_video(90, renderer=cam, heading=-0.4, start=(-40e-6, 20e-6), com_offset=off)
    a = _arrays(RobotTracker(0.5).track(v.frames))
    along, _ = _body_errors(v, a["x"], a["y"])
    # the silhouette's centre is 5 µm behind the centre of mass; the false displacement's
    # axial part (sin 2φ) averages out over the 12 turns
    assert np.mean(along[10:]) == pytest.approx(-off, abs=0.3e-6)
    b = _arrays(RobotTracker(0.5, com_offset=off).track(v.frames))
    along_b, _ = _body_errors(v, b["x"], b["y"])
    assert abs(np.mean(along_b[10:])) < 0.3e-6


# ---------------------------------------------------------------------------------------------
# head/tail sign, gating, impurities
# ---------------------------------------------------------------------------------------------


@pytest.mark.parametrize("heading", [0.7 + math.pi, -2.5, 1.4])
def test_head_tail_sign_is_resolved_by_motion(heading):
    cam = MicroscopeRenderer(seed=2, noise=4.0)
    v = synthetic_video(45, renderer=cam, heading=heading, start=(0, 0), seed=1)
    ms = RobotTracker(0.5).track(v.frames)
    resolved = np.array([m.heading_resolved for m in ms])
    assert not resolved[0]  # one frame cannot tell head from tail
    first = int(np.argmax(resolved))
    assert resolved[first:].all() and first <= 10
    err = _angle_err_deg([m.heading for m in ms[first:]], v.heading[first:])
    assert np.max(err) < TILT_MAX_DEG + 1.0


def test_gating_keeps_the_robot_when_a_similar_decoy_appears():
    cam = MicroscopeRenderer(seed=6, noise=3.0)
    v = synthetic_video(60, renderer=cam, heading=0.0, start=(-60e-6, -30e-6), seed=1)
    decoy = MicroscopeRenderer(seed=7, noise=0.0)
    frames = v.frames.copy()
    for k in range(20, 60):  # a second helix, 80 µm away, enters at frame 20
        d = decoy.render(40e-6, 50e-6, 1.2, 0.3 * k)
        frames[k] = np.minimum(frames[k], d)
    a = _arrays(RobotTracker(0.5).track(frames))
    assert (a["status"] == "ok").all()
    assert np.max(np.hypot(a["x"] - v.x, a["y"] - v.y)) < FALSE_DISP_MAX + 0.2e-6


def test_search_window_follows_the_robot_and_a_jump_beyond_it_is_still_found():
    cam = MicroscopeRenderer(seed=8, noise=3.0)
    v = synthetic_video(40, renderer=cam, heading=0.5, start=(-40e-6, -20e-6), seed=2)
    frames = v.frames.copy()
    x, y = v.x.copy(), v.y.copy()
    for k in range(25, 40):  # the robot jumps 40 µm sideways at frame 25: inside the gate,
        x[k] -= 40e-6 * math.sin(0.5)  # outside the window around the prediction
        y[k] += 40e-6 * math.cos(0.5)
        frames[k] = cam.render(x[k], y[k], v.heading[k], v.phase[k])
    tr = RobotTracker(0.5)
    ms = []
    for k, f in enumerate(frames):
        ms.append(tr.update(f, v.t[k]))
        if k == 20:  # steady state: the window holds the robot, not most of the frame
            ru, rv = tr._window_half(v.t[k] + 1 / 30)
            assert (2 * ru) * (2 * rv) < 0.3 * 640 * 480
    a = _arrays(ms)
    assert (a["status"] == "ok").all()
    assert np.max(np.hypot(a["rx"] - x, a["ry"] - y)) < FALSE_DISP_MAX + 0.2e-6


def test_robot_touching_an_impurity_is_reported_occluded_and_not_swapped():
    cam = MicroscopeRenderer(seed=2, noise=4.0)
    v = synthetic_video(60, renderer=cam, heading=0.5, start=(-20e-6, -10e-6), seed=1)
    tr = RobotTracker(0.5)
    out = []
    # a 12 µm impurity beside the robot's middle drifts in (frames 0-20), stays pressed
    # 4 µm into the helix envelope (R + wire = 19.75 µm) for 20 frames, and drifts away
    reach = GEOM["radius"] + GEOM["wire_radius"] + 12e-6
    gap = np.interp(
        np.arange(60), [0, 20, 40, 60], [reach + 25e-6, reach - 4e-6, reach - 4e-6, reach + 25e-6]
    )
    for k in range(60):
        h = v.heading[k]
        imp = [[v.x[k] - math.sin(h) * gap[k], v.y[k] + math.cos(h) * gap[k], 12e-6, 0.6]]
        f = cam.render(v.x[k], v.y[k], h, v.phase[k], impurities=imp)
        out.append(tr.update(f))
    a = _arrays(out)
    st = a["status"]
    # contact from the exact projected centre line: overlap = wire + impurity radius minus
    # the distance from the impurity centre (0, gap) to the curve (s, R cos(2πs/λ + φ))
    sc = np.linspace(-GEOM["length"] / 2, GEOM["length"] / 2, 2000)
    overlap = np.array(
        [
            GEOM["wire_radius"]
            + 12e-6
            - np.min(np.hypot(sc, gap[k] - GEOM["radius"] * np.cos(2 * np.pi * sc / 30e-6 + ph)))
            for k, ph in enumerate(v.phase)
        ]
    )
    occ = st == "occluded"
    assert (st[overlap < -1.5e-6] == "ok").all()  # apart (1.5 µm for the blur)
    assert occ[overlap > 1.0e-6].all()  # the contact is reported, not hidden
    assert occ.sum() >= 10
    assert set(st) == {"ok", "occluded"}
    e = np.hypot(a["x"] - v.x, a["y"] - v.y)
    # separated by the morphological opening: the part of the wire under the dilated
    # impurity is lost, which biases the barycentre by at most a few µm
    assert np.max(e[occ]) < 4e-6
    assert np.max(a["conf"][occ]) < 0.7 <= np.min(a["conf"][st == "ok"])


def test_impurity_stuck_to_the_robot_moves_with_it():
    # a 2.5 µm particle stuck 30 µm ahead of the centre, inside the helix envelope: it adds
    # at most its own area, π(2.5 µm)² = 20 µm² (1.3 % of the 1476 µm² silhouette), so the
    # blob stays "ok"-sized and the barycentre moves forward by at most
    # 20·0.55/(1476·0.75 + 20·0.55) · 30 µm = 0.30 µm (less where the wire covers it)
    cam = MicroscopeRenderer(seed=2, noise=3.0)
    v = synthetic_video(
        90, renderer=cam, heading=0.9, start=(-40e-6, -40e-6), attached=[[30e-6, 0.0, 2.5e-6]]
    )
    ref = synthetic_video(
        90, renderer=MicroscopeRenderer(seed=2, noise=3.0), heading=0.9, start=(-40e-6, -40e-6)
    )
    a = _arrays(RobotTracker(0.5).track(v.frames))
    b = _arrays(RobotTracker(0.5).track(ref.frames))
    assert (a["status"] == "ok").all()
    bias, _ = _body_errors(v, a["rx"] - b["rx"] + v.x, a["ry"] - b["ry"] + v.y)
    assert 0.02e-6 < np.mean(bias) < 0.30e-6 + 0.05e-6


# ---------------------------------------------------------------------------------------------
# lost frames, empty frames, the frame edge
# ---------------------------------------------------------------------------------------------


def test_lost_frames_are_predicted_then_lost_then_reacquired():
    cam = MicroscopeRenderer(seed=2, noise=4.0)
    v = synthetic_video(75, renderer=cam, heading=0.4, start=(-60e-6, -20e-6), n_impurities=8)
    frames = v.frames.copy()
    gone = range(25, 55)  # the robot vanishes for 1 s (e.g. out of focus); impurities stay
    for k in gone:
        frames[k] = cam.render(0, 0, 0, 0, robot=False, impurities=v.impurities[k])
    tr = RobotTracker(0.5, predict_horizon=0.5)
    a = _arrays(tr.track(frames))
    st = a["status"]
    assert (st[:25] == "ok").all()
    pred = np.arange(25, 55)[st[25:55] == "predicted"]
    lost = np.arange(25, 55)[st[25:55] == "lost"]
    # 0.5 s horizon at 30 fps: frames 25..39 predicted, the rest lost
    assert pred.tolist() == list(range(25, 40)) and lost.tolist() == list(range(40, 55))
    # the constant-velocity prediction beats standing still: after 0.5 s the robot has
    # moved 19 µm; the prediction stays within 5 µm
    ep = np.hypot(a["x"][pred] - v.x[pred], a["y"][pred] - v.y[pred])
    assert np.max(ep) < 5e-6
    assert np.all(np.diff(a["conf"][pred]) < 0) and np.all(a["conf"][pred] < 0.3)
    assert np.isnan(a["x"][lost]).all() and (a["conf"][lost] == 0).all()
    assert st[55] == "ok"  # reacquired at once by the full-frame search
    assert np.hypot(a["x"][55] - v.x[55], a["y"][55] - v.y[55]) < FALSE_DISP_MAX + 0.2e-6


def test_empty_frames_are_reported_empty():
    cam = MicroscopeRenderer(seed=2, noise=4.0)
    v = synthetic_video(30, renderer=cam, heading=0.4, start=(0, 0))
    frames = v.frames.copy()
    frames[10] = 0  # a dropped (black) frame
    frames[11] = 128  # a uniform frame
    frames[12] = cam.empty()  # illumination and noise, nothing in view
    a = _arrays(RobotTracker(0.5).track(frames))
    st = a["status"]
    assert list(st[10:13]) == ["empty"] * 3
    assert (st[:10] == "ok").all() and (st[13:] == "ok").all()
    # while the track is live the position is the prediction, with low confidence
    assert np.all(np.isfinite(a["x"][10:13])) and np.all(a["conf"][10:13] < 0.3)
    # a tracker that has never seen the robot reports NaN
    fresh = RobotTracker(0.5)
    m = fresh.update(cam.empty())
    assert m.status == "empty" and math.isnan(m.x) and m.confidence == 0.0
    m = fresh.update(np.zeros((480, 640), np.uint8))
    assert m.status == "empty" and math.isnan(m.y)


def test_robot_leaving_through_the_frame_edge():
    cam = MicroscopeRenderer(seed=2, noise=4.0)
    v = synthetic_video(45, renderer=cam, heading=0.0, start=(100e-6, 0.0), speed=80e-6, seed=1)
    a = _arrays(RobotTracker(0.5).track(v.frames))
    st = a["status"]
    # fully in view while x + L/2 + wire < 160 µm (half the 320 µm field)
    right = v.x + 0.5 * GEOM["length"] + GEOM["wire_radius"]
    inside = right < 159.5e-6
    assert (st[inside] == "ok").all()
    cut = (~inside) & (v.x - 0.5 * GEOM["length"] < 140e-6)  # ≥ 20 µm still visible
    assert (st[cut] == "edge").all()
    # the centre is found from the visible inner end (half a length away): ≤ 3 µm
    e = np.hypot(a["x"] - v.x, a["y"] - v.y)
    assert np.max(e[cut]) < 3e-6
    assert np.max(a["conf"][cut]) <= 0.5
    gone = v.x - 0.5 * GEOM["length"] - GEOM["wire_radius"] > 161e-6
    assert set(st[gone]) <= {"predicted", "lost", "empty"}


def test_robot_starting_cut_by_the_edge_is_found():
    cam = MicroscopeRenderer(seed=2, noise=4.0)
    f = cam.render(-150e-6, 0.0, 0.0, 0.0)  # left end outside the frame
    m = RobotTracker(0.5).update(f)
    assert m.status == "edge" and 0 < m.confidence <= 0.5
    assert abs(m.x - (-150e-6)) < 5e-6


def test_status_vocabulary():
    assert STATUSES == ("ok", "predicted", "lost", "occluded", "edge", "empty")
    m = Measurement(t=0.0, x=0.0, y=0.0, heading=0.0, confidence=1.0, status="ok")
    assert m.found
    with pytest.raises(AttributeError):
        m.x = 1.0  # frozen


# ---------------------------------------------------------------------------------------------
# coordinates and the renderer
# ---------------------------------------------------------------------------------------------


def test_world_and_pixel_frames_agree_with_center_and_scale():
    cam = MicroscopeRenderer(320, 240, 1.0, seed=0, noise=0.0, illumination=0.0, blur=0.0)
    c = (1e-3, -2e-3)
    f = cam.render(c[0] + 20e-6, c[1] + 10e-6, math.pi / 2, 0.0, center=c)
    tr = RobotTracker(1.0, center=c)
    m = tr.update(f)
    # the world point (c + (20, 10) µm) maps 20 px right of and 10 px above the centre
    u, v = cam.world_to_pixel(c[0] + 20e-6, c[1] + 10e-6, c)
    assert (float(u), float(v)) == pytest.approx((159.5 + 20, 119.5 - 10), abs=1e-9)
    along, lat, _ = _exact_silhouette(0.0)
    # heading π/2: body axial → +y, lateral → -x
    assert m.raw_x == pytest.approx(c[0] + 20e-6 - lat, abs=0.1e-6)
    assert m.raw_y == pytest.approx(c[1] + 10e-6 + along, abs=0.1e-6)
    assert abs(math.remainder(m.raw_heading - math.pi / 2, math.pi)) < math.radians(0.5)


def test_renderer_outline_changes_with_phase_and_noise_is_seeded():
    cam = MicroscopeRenderer(seed=3)
    a = cam.render(0, 0, 0.3, 0.0)
    b = cam.render(0, 0, 0.3, math.pi / 2)
    assert np.mean(a != b) > 0.01
    c1 = MicroscopeRenderer(seed=3).render(0, 0, 0.3, 0.0)
    assert np.array_equal(a, c1)
    bg = cam.background
    assert bg.min() >= 200 * (1 - 0.25) - 1 and bg.max() <= 200
    fresh = MicroscopeRenderer(seed=3, fresh_noise=True, noise=5.0).empty().astype(float)
    resid = fresh - MicroscopeRenderer(seed=3, noise=0.0).empty()
    assert np.std(resid) == pytest.approx(5.0, rel=0.05)
    banked = MicroscopeRenderer(seed=3, noise=5.0).empty().astype(float)
    resid = banked - MicroscopeRenderer(seed=3, noise=0.0).empty()
    assert np.std(resid) == pytest.approx(5.0, rel=0.05)


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"um_per_px": 0}, "um_per_px"),
        ({"um_per_px": -1}, "um_per_px"),
        ({"width": 8}, "width"),
        ({"illumination": 1.0}, "illumination"),
        ({"contrast": 1.5}, "contrast"),
        ({"noise": float("nan")}, "noise"),
    ],
)
def test_renderer_rejects_bad_configuration(kwargs, match):
    with pytest.raises(ConfigError, match=match):
        MicroscopeRenderer(**kwargs)


def test_render_rejects_bad_arguments():
    cam = MicroscopeRenderer()
    with pytest.raises(ConfigError, match="pitch × turns"):
        cam.render(0, 0, 0, 0, length=100e-6)
    with pytest.raises(ConfigError, match="impurities"):
        cam.render(0, 0, 0, 0, impurities=[1, 2, 3])
    with pytest.raises(ConfigError, match="radius"):
        cam.render(0, 0, 0, 0, impurities=[[0, 0, -1e-6]])
    with pytest.raises(ConfigError, match="heading"):
        cam.render(0, 0, float("inf"), 0)
    with pytest.raises(TypeError):
        cam.render(0, 0, 0, 0, colour="red")


def test_tracker_rejects_bad_input():
    tr = RobotTracker(0.5)
    with pytest.raises(VisionError, match="frame"):
        tr.update(np.zeros(100, np.uint8))
    with pytest.raises(VisionError, match="float"):
        tr.update(np.full((48, 64), 2.0))
    with pytest.raises(VisionError, match="dtype"):
        tr.update(np.zeros((48, 64), np.int32))
    tr.update(np.zeros((48, 64), np.uint8), t=1.0)
    with pytest.raises(ConfigError, match="must not decrease"):
        tr.update(np.zeros((48, 64), np.uint8), t=0.5)
    with pytest.raises(ConfigError, match="threshold"):
        RobotTracker(0.5, threshold="magic")
    with pytest.raises(ConfigError, match="um_per_px"):
        RobotTracker(float("nan"))
    with pytest.raises(ConfigError, match="smoothing"):
        RobotTracker(0.5, smoothing=-1.0)
    with pytest.raises(TypeError):
        RobotTracker(0.5, bogus=1)
    assert issubclass(VisionError, HelixoptError) and issubclass(VisionError, ValueError)


def test_tracker_accepts_colour_uint16_and_float_frames():
    cam = MicroscopeRenderer(seed=1)
    f = cam.render(0, 0, 0.2, 0.0)
    ref = RobotTracker(0.5).update(f)
    for g in (np.dstack([f, f, f]), f.astype(np.uint16) << 8, f / 255.0):
        m = RobotTracker(0.5).update(g)
        assert m.status == "ok"
        assert math.hypot(m.x - ref.x, m.y - ref.y) < 0.05e-6


# ---------------------------------------------------------------------------------------------
# video files
# ---------------------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def video(tmp_path_factory):
    cam = MicroscopeRenderer(seed=2, noise=4.0)
    v = synthetic_video(60, renderer=cam, heading=0.5, start=(-30e-6, -20e-6), n_impurities=10)
    path = write_video(v.frames, tmp_path_factory.mktemp("vid") / "robot.avi", fps=30.0)
    return v, path


def test_track_video_writes_csv_and_npz_ready_for_training(video, tmp_path):
    v, path = video
    outs = [tmp_path / "track.csv", tmp_path / "track.npz"]
    s = track_video(path, um_per_px=0.5, out=outs, progress=False)
    assert s["frames"] == s["frames_expected"] == 60
    assert s["complete"] and s["error"] is None and s["fps"] == 30.0
    assert s["status_counts"]["ok"] == 60 and s["ok_fraction"] == 1.0
    assert s["columns"] == list(TRACK_COLUMNS)
    for o in outs:
        d = read_track(o)
        assert list(d) == list(TRACK_COLUMNS)
        assert len(d["t_s"]) == 60
        np.testing.assert_allclose(d["t_s"], np.arange(60) / 30.0)
        # MJPG compression adds ~1 grey level of block noise: the bound is the in-memory one
        e = np.hypot(d["x_um"] - v.x * UM, d["y_um"] - v.y * UM)
        assert np.max(e) < (FALSE_DISP_MAX + 0.3e-6) * UM
        assert set(d["status"]) == {"ok"}
    header = outs[0].read_text().splitlines()[0]  # a plain CSV: the header comes first
    assert header == ",".join(TRACK_COLUMNS)


def test_track_video_fps_override_and_max_frames(video, tmp_path):
    _, path = video
    s = track_video(
        path, um_per_px=0.5, fps=60.0, out=tmp_path / "t.csv", progress=False, max_frames=12
    )
    d = read_track(tmp_path / "t.csv")
    assert s["frames"] == 12 and s["fps"] == 60.0
    np.testing.assert_allclose(d["t_s"], np.arange(12) / 60.0)


def test_truncated_video_keeps_the_frames_already_tracked(video, tmp_path):
    _, path = video
    data = path.read_bytes()
    cut = tmp_path / "cut.avi"
    cut.write_bytes(data[: len(data) // 2])
    s = track_video(cut, um_per_px=0.5, out=tmp_path / "cut.npz", progress=False)
    assert not s["complete"] and "truncated" in s["error"]
    assert 0 < s["frames"] < s["frames_expected"] == 60
    d = read_track(tmp_path / "cut.npz")
    assert len(d["frame"]) == s["frames"]


def test_video_corrupted_in_the_middle_does_not_crash(video, tmp_path):
    _, path = video
    data = bytearray(path.read_bytes())
    rng = np.random.default_rng(0)
    mid = len(data) // 2
    data[mid : mid + 4000] = rng.integers(0, 256, 4000, dtype=np.uint8).tobytes()
    bad = tmp_path / "bad.avi"
    bad.write_bytes(bytes(data))
    s = track_video(bad, um_per_px=0.5, out=tmp_path / "bad.csv", progress=False)
    d = read_track(tmp_path / "bad.csv")
    assert len(d["frame"]) == s["frames"] > 0
    assert sum(s["status_counts"].values()) == s["frames"]


def test_a_failure_inside_the_tracker_keeps_the_frames_already_tracked(
    video, tmp_path, monkeypatch
):
    _, path = video
    real = RobotTracker.update

    def flaky(self, frame, t=None):
        if self._k >= 19:  # the 21st frame
            raise RuntimeError("simulated failure")
        return real(self, frame, t)

    monkeypatch.setattr(RobotTracker, "update", flaky)
    with pytest.warns(RuntimeWarning, match="writing the 20 frames"):
        s = track_video(path, um_per_px=0.5, out=tmp_path / "f.csv", progress=False)
    assert s["frames"] == 20 and not s["complete"]
    assert "RuntimeError: simulated failure" in s["error"]
    assert len(read_track(tmp_path / "f.csv")["frame"]) == 20


def test_unreadable_videos_raise_vision_error(tmp_path):
    junk = tmp_path / "junk.avi"
    junk.write_bytes(os.urandom(5000))
    with pytest.raises(VisionError, match="cannot open"):
        track_video(junk, um_per_px=0.5, out=tmp_path / "j.csv", progress=False)
    with pytest.raises(VisionError, match="no video file"):
        track_video(tmp_path / "missing.avi", um_per_px=0.5, out=tmp_path / "j.csv")
    assert not (tmp_path / "j.csv").exists()


def test_track_video_rejects_bad_arguments(video, tmp_path):
    _, path = video
    with pytest.raises(ConfigError, match="out"):
        track_video(path, um_per_px=0.5, out=tmp_path / "t.txt")
    with pytest.raises(ConfigError, match="um_per_px"):
        track_video(path, um_per_px=0.0, out=tmp_path / "t.csv")
    with pytest.raises(ConfigError, match="fps"):
        track_video(path, um_per_px=0.5, fps=-3, out=tmp_path / "t.csv", progress=False)
    with pytest.raises(TypeError):
        track_video(path, um_per_px=0.5, out=tmp_path / "t.csv", tracker={"bogus": 1})


def test_write_video_checks_its_input(tmp_path):
    with pytest.raises(ConfigError, match=r"\.avi"):
        write_video([np.zeros((32, 32), np.uint8)], tmp_path / "v.gif")
    with pytest.raises(ConfigError, match="uint8"):
        write_video([np.zeros((32, 32))], tmp_path / "v.avi")
    with pytest.raises(ConfigError, match="unlike frame 0"):
        write_video(
            [np.zeros((32, 32), np.uint8), np.zeros((16, 32), np.uint8)], tmp_path / "v.avi"
        )
    with pytest.raises(ConfigError, match="empty"):
        write_video([], tmp_path / "v.avi")


def test_read_track_rejects_other_files(tmp_path):
    p = tmp_path / "x.csv"
    p.write_text("a,b\n1,2\n")
    with pytest.raises(VisionError, match="lacks the columns"):
        read_track(p)
    with pytest.raises(VisionError, match="no trajectory"):
        read_track(tmp_path / "none.npz")
