"""Tests of the synthetic session generator (mocap.synth) and its writer (mocap.io.session)."""

from __future__ import annotations

import json
import tomllib

import numpy as np
import pandas as pd
import pytest
from scipy import signal

from mocap.synth import lab as synth
from mocap.camera.dlt import camera_center, project, solve_dlt
from mocap.core.errors import MocapValueError
from mocap.synth.session import (
    JOINTS_COLUMNS,
    MARKERS3D_COLUMNS,
    OCCLUSIONS_COLUMNS,
    POINTS2D_COLUMNS,
    TRUTH_POINTS2D_COLUMNS,
    write_session,
)

VOLUME_CENTER = np.array(synth.VOLUME_CENTER_M)


@pytest.fixture(scope="module")
def session():
    return synth.make_session(seed=0)


@pytest.fixture(scope="module")
def trial(session):
    return session.trials[0]


@pytest.fixture(scope="module")
def written(session, tmp_path_factory):
    root = tmp_path_factory.mktemp("synth") / "session"
    write_session(session, root)
    return root


def _arrays(sess):
    """Every array of a session, flattened into a dict (for equality checks)."""
    out = {"cam_dlt": sess.cameras.dlt, "cam_K": sess.cameras.K, "calib_uv": sess.calib_uv_px}
    for tr in sess.trials:
        tool = tr.tool
        for name in ("joints", "joints_vel", "joints_acc", "joints_jerk", "positions_m", "velocities_m_s",
                     "accelerations_m_s2", "jerks_m_s3"):
            out[f"{tr.name}.{name}"] = getattr(tool, name)
        out[f"{tr.name}.uv"] = tr.uv_px
        out[f"{tr.name}.visible"] = tr.visible
        out[f"{tr.name}.windows"] = np.array([[w.frame_first, w.frame_last, len(w.cameras_seeing)] for w in tr.windows])
    return out


def _u_lab(tool):
    """Shaft direction from the truth joints, with the §f.1 formula written out here."""
    p1, p2 = tool.joints[:, 0], tool.joints[:, 1]
    u_rcm = np.stack([np.sin(p2), -np.sin(p1) * np.cos(p2), np.cos(p1) * np.cos(p2)], axis=1)
    return u_rcm @ tool.R_lab_rcm.T


# ------------------------------------------------------------------ determinism

@pytest.mark.slow
def test_same_seed_gives_identical_arrays_and_other_seed_differs():
    a = _arrays(synth.make_session(seed=7, duration_s=5.0))
    b = _arrays(synth.make_session(seed=7, duration_s=5.0))
    c = _arrays(synth.make_session(seed=8, duration_s=5.0))
    assert a.keys() == b.keys()
    for key in a:
        assert np.array_equal(a[key], b[key], equal_nan=a[key].dtype.kind == "f"), key
    for key in ("cam_dlt", "calib_uv", "trial_01.positions_m", "trial_01.uv"):
        assert a[key].shape != c[key].shape or not np.array_equal(a[key], c[key], equal_nan=True), key


@pytest.mark.slow
def test_streams_are_independent_of_duration_and_trial_count():
    short = synth.make_session(seed=3, duration_s=6.0)
    long = synth.make_session(seed=3, duration_s=12.0, n_trials=2)
    assert np.array_equal(short.cameras.dlt, long.cameras.dlt)
    assert np.array_equal(short.calib_uv_px, long.calib_uv_px)
    # Trial 1's trocar and frame do not depend on the duration or on other trials.
    assert np.array_equal(short.trials[0].tool.trocar_m, long.trials[0].tool.trocar_m)
    assert np.array_equal(short.trials[0].tool.R_lab_rcm, long.trials[0].tool.R_lab_rcm)
    assert not np.array_equal(long.trials[0].tool.trocar_m, long.trials[1].tool.trocar_m)
    same_n = synth.make_session(seed=3, duration_s=12.0, n_trials=1)
    for key, val in _arrays(same_n).items():
        assert np.array_equal(val, _arrays(long)[key], equal_nan=val.dtype.kind == "f"), key


@pytest.mark.slow
def test_written_files_are_byte_identical(tmp_path):
    sess = synth.make_session(seed=5, duration_s=4.0, n_trials=2, n_short_windows=2, n_long_windows=1)
    files_a = write_session(sess, tmp_path / "a")
    write_session(synth.make_session(seed=5, duration_s=4.0, n_trials=2, n_short_windows=2, n_long_windows=1),
                  tmp_path / "b")
    assert len(files_a) > 10
    for path in files_a:
        rel = path.relative_to(tmp_path / "a")
        assert path.read_bytes() == (tmp_path / "b" / rel).read_bytes(), rel
    other = tmp_path / "c"
    write_session(synth.make_session(seed=6, duration_s=4.0, n_trials=2, n_short_windows=2, n_long_windows=1), other)
    points = "trial_01/points2d.csv"
    assert (other / points).read_bytes() != (tmp_path / "a" / points).read_bytes()


# --------------------------------------------------------------------- cameras

@pytest.mark.slow
def test_camera_placement(session):
    cams = session.cameras
    assert cams.names == ("cam1", "cam2", "cam3", "cam4")
    dist = np.linalg.norm(cams.center_m - VOLUME_CENTER, axis=1)
    assert np.all((dist >= 4.0) & (dist <= 4.5))
    assert np.all((cams.center_m[:, 2] >= 1.5) & (cams.center_m[:, 2] <= 2.5))
    az = np.sort(np.rad2deg(np.arctan2(*(cams.center_m[:, 1::-1] - VOLUME_CENTER[1::-1]).T)) % 360)
    sep = np.diff(np.r_[az, az[0] + 360])
    assert np.all((sep > 60) & (sep < 120)), sep
    f = cams.K[:, [0, 1], [0, 1]]
    assert np.all((f >= 1390) & (f <= 1710))
    assert np.all(np.abs(cams.K[:, 0, 2] - 639.5) < 20) and np.all(np.abs(cams.K[:, 1, 2] - 511.5) < 20)
    assert np.all(cams.K[:, 0, 1] == 0)
    for c in range(cams.n_cameras):
        R = cams.R[c]
        assert np.allclose(R @ R.T, np.eye(3), atol=1e-12) and np.linalg.det(R) > 0
        # Looks at the volume centre; lab "up" is image "up" (v decreases).
        axis_dir = (VOLUME_CENTER - cams.center_m[c]) / np.linalg.norm(VOLUME_CENTER - cams.center_m[c])
        assert axis_dir @ R[2] > np.cos(np.deg2rad(2.0))
        uv = synth.project_with_distortion(cams.K[c], R, cams.t_m[c], [VOLUME_CENTER, VOLUME_CENTER + [0, 0, 0.5]])
        assert uv[1, 1] < uv[0, 1] - 50
    # The DLT's camera centre is the placed one; the origin is far from every principal plane.
    assert np.allclose(camera_center(cams.dlt), cams.center_m, atol=1e-9)
    depth0 = cams.depth_m(np.zeros(3))
    assert np.all(depth0 > 0.5 * np.median(cams.depth_m(session.object_points_m), axis=1))


@pytest.mark.slow
def test_true_dlt_is_recovered_from_noise_free_cube(session):
    for c in range(session.cameras.n_cameras):
        sol = solve_dlt(session.object_points_m, session.calib_uv_true_px[c])
        assert np.allclose(sol.dlt, session.cameras.dlt[c], rtol=1e-8, atol=1e-10)
        assert sol.rms_px < 1e-8


@pytest.mark.slow
def test_calibration_digitisation_noise(session):
    err = session.calib_uv_px - session.calib_uv_true_px
    assert err.shape == (4, 8, 2)
    assert 0.3 < err.std() < 0.7
    assert np.all(session.calib_uv_true_px == synth.make_session(seed=0, pixel_noise_px=0.0).calib_uv_px)


@pytest.mark.slow
def test_geometry_that_leaves_the_image_is_refused():
    with pytest.raises(MocapValueError, match="outside camera"):
        synth.make_cameras(np.random.default_rng(0), focal_px=(6000.0, 6000.0))
    with pytest.raises(MocapValueError, match="outside camera"):
        synth.make_cameras(np.random.default_rng(0), check_points=[[0.5, 0.5, 0.75], [5.0, 0.5, 0.75]])
    # A 2 s trial used to be refused; its occlusion windows now shrink to fit (tests/synth/
    # test_short_trials_and_ratings.py).
    assert 1 <= len(synth.make_session(seed=0, duration_s=2.0).trials[0].windows) <= 4


# ------------------------------------------------------------------- projection

@pytest.mark.slow
def test_noise_free_points_are_the_dlt_projection(session, trial):
    X = trial.tool.positions_m[:, :2]
    for c in range(4):
        assert np.allclose(trial.uv_true_px[c], project(session.cameras.dlt[c], X), rtol=0, atol=1e-8)
    w, h = session.cameras.image_size_px
    assert (w, h) == (1280, 1024)
    for uv in (trial.uv_true_px, session.calib_uv_true_px):
        assert np.all((uv[..., 0] > 0) & (uv[..., 0] < w - 1) & (uv[..., 1] > 0) & (uv[..., 1] < h - 1))
    # Observations: noise of the requested SD, NaN exactly where not visible.
    assert np.array_equal(np.isnan(trial.uv_px).any(axis=-1), ~trial.visible)
    err = (trial.uv_px - trial.uv_true_px)[trial.visible]
    assert abs(err.std() - 0.5) < 0.02 and abs(err.mean()) < 0.02


@pytest.mark.slow
def test_distortion_changes_projection_and_matches_opencv():
    cv2 = pytest.importorskip("cv2")
    plain = synth.make_session(seed=2, duration_s=4.0, n_short_windows=1, n_long_windows=1)
    dist = synth.make_session(seed=2, duration_s=4.0, n_short_windows=1, n_long_windows=1, distortion_k1=-0.08)
    assert np.array_equal(plain.cameras.dlt, dist.cameras.dlt)
    X = dist.trials[0].tool.positions_m[:, :2]
    assert np.allclose(plain.trials[0].uv_true_px, plain.cameras.project(X), atol=1e-9)
    diff = np.linalg.norm(dist.trials[0].uv_true_px - plain.trials[0].uv_true_px, axis=-1)
    assert diff.max() > 0.05
    assert np.linalg.norm(dist.calib_uv_true_px - plain.calib_uv_true_px, axis=-1).max() > 2.0
    cams = dist.cameras
    for c in range(cams.n_cameras):
        rvec, _ = cv2.Rodrigues(cams.R[c])
        ref, _ = cv2.projectPoints(dist.object_points_m, rvec, cams.t_m[c], cams.K[c],
                                   np.array([cams.k1, cams.k2, 0.0, 0.0, 0.0]))
        assert np.allclose(ref[:, 0], dist.calib_uv_true_px[c], atol=1e-6)


# ------------------------------------------------------------------- tool truth

@pytest.mark.slow
def test_tool_geometry_and_rcm_joints(trial):
    tool = trial.tool
    assert tool.marker_names == ("T1", "T2", "tip") and tool.tool_markers == ("T1", "T2")
    T1, T2, tip = (tool.positions_m[:, i] for i in range(3))
    assert np.allclose(np.linalg.norm(T2 - T1, axis=1), 0.15, rtol=0, atol=1e-12)
    assert np.allclose(np.linalg.norm(tip - T2, axis=1), 0.25, rtol=0, atol=1e-12)
    # The shaft line passes through the trocar.
    d = (T2 - T1) / np.linalg.norm(T2 - T1, axis=1, keepdims=True)
    r = tool.trocar_m - T1
    miss = np.linalg.norm(r - np.sum(r * d, axis=1, keepdims=True) * d, axis=1)
    assert miss.max() <= 1e-12
    # tip = C + s3 u with the RCM joint convention; s3 > 0 inside; T2 outside.
    u = _u_lab(tool)
    s3 = tool.joints[:, 2]
    assert np.allclose(tip, tool.trocar_m + s3[:, None] * u, rtol=0, atol=1e-12)
    assert np.allclose(d, u, atol=1e-12)
    assert np.all((s3 > 0.05) & (s3 < 0.2))
    assert np.all(((T2 - tool.trocar_m) * u).sum(axis=1) < -0.05)
    # Inverse kinematics of §f.2 from the two markers gives back the joints.
    u_rcm = d @ tool.R_lab_rcm
    assert np.allclose(np.arcsin(u_rcm[:, 0]), tool.joints[:, 1], atol=1e-12)
    assert np.allclose(np.arctan2(-u_rcm[:, 1], u_rcm[:, 2]), tool.joints[:, 0], atol=1e-12)
    # The RCM frame: proper rotation, x_C horizontal, z_C pointing down, tilted a few degrees.
    R = tool.R_lab_rcm
    assert np.allclose(R.T @ R, np.eye(3), atol=1e-12) and np.isclose(np.linalg.det(R), 1.0)
    assert abs(R[2, 0]) < 1e-12
    assert 2.0 <= np.rad2deg(np.arccos(-R[2, 2])) <= 5.0
    assert np.linalg.norm(tool.trocar_m - np.array(synth.TROCAR_NOMINAL_M)) < 0.06


@pytest.mark.slow
def test_motion_statistics():
    for seed in range(4):
        tool = synth.make_session(seed=seed).trials[0].tool
        speed = np.linalg.norm(tool.velocities_m_s, axis=-1)
        # The insertion-speed cap (0.15 m/s) can keep a trial's fastest tip movement lower.
        assert 0.2 <= speed[:, 2].max() <= 0.7, seed
        assert speed[:, :2].max() <= 1.05, seed
        phi = np.rad2deg(tool.joints[:, :2])
        assert np.abs(phi).max() <= 30.0 and np.abs(phi).max() > 15.0, seed
        assert np.all(phi.std(axis=0) > 5.0), seed  # enough spread for the trocar estimate
        assert tool.joints[:, 2].max() - tool.joints[:, 2].min() > 0.08, seed
        m = tool.motion
        assert np.all((m.move_duration_s >= 0.4 - 1e-12) & (m.move_duration_s <= 1.5))
        pauses = m.move_start_s - np.r_[0.0, (m.move_start_s + m.move_duration_s)[:-1]]
        assert np.all((pauses >= 0.2) & (pauses <= 1.0))


@pytest.mark.slow
@pytest.mark.parametrize("tremor_scale, tol", [
    (1.0, (0.01, 0.08, 0.15, 0.25, 0.01, 0.04)),   # 8-12 Hz tremor: 100 Hz differences are biased
    (0.0, (0.003, 0.01, 0.03, 0.04, 0.003, 0.005)),
])
def test_truth_derivatives_match_finite_differences(tremor_scale, tol):
    trial = synth.make_session(seed=0, tremor_scale=tremor_scale).trials[0]
    tool = trial.tool
    dt = 1.0 / trial.rate_hz

    def rel_err(fd, truth):
        return np.sqrt(np.mean((fd - truth) ** 2)) / np.sqrt(np.mean(truth**2))

    X, V, A, J = tool.positions_m, tool.velocities_m_s, tool.accelerations_m_s2, tool.jerks_m_s3
    assert rel_err((X[2:] - X[:-2]) / (2 * dt), V[1:-1]) < tol[0]
    assert rel_err((V[2:] - V[:-2]) / (2 * dt), A[1:-1]) < tol[1]
    assert rel_err((A[2:] - A[:-2]) / (2 * dt), J[1:-1]) < tol[2]
    assert rel_err((X[4:] - 2 * X[3:-1] + 2 * X[1:-3] - X[:-4]) / (2 * dt**3), J[2:-2]) < tol[3]
    q, qd, qdd = tool.joints, tool.joints_vel, tool.joints_acc
    assert rel_err((q[2:] - q[:-2]) / (2 * dt), qd[1:-1]) < tol[4]
    assert rel_err((q[2:] - 2 * q[1:-1] + q[:-2]) / dt**2, qdd[1:-1]) < tol[5]


@pytest.mark.slow
def test_truth_jerk_is_exact_step_size_convergence(trial):
    motion = trial.tool.motion
    t = trial.time_s[5:-5]
    near = np.min(np.abs(t[:, None] - motion.breakpoints_s[None, :]), axis=1) < 0.01
    t = t[~near]  # the snap jumps at movement boundaries; keep stencils away from them
    exact = motion.marker_jets(t)[..., 3]

    def fd_jerk(h):  # 4th-order central stencil of the third derivative
        f = {k: motion.positions_m(t + k * h) for k in (-3, -2, -1, 1, 2, 3)}
        return (-f[3] + 8 * f[2] - 13 * f[1] + 13 * f[-1] - 8 * f[-2] + f[-3]) / (8 * h**3)

    scale = np.abs(exact).max()
    e1 = np.abs(fd_jerk(2e-3) - exact).max()
    e2 = np.abs(fd_jerk(1e-3) - exact).max()
    assert e2 < 1e-5 * scale
    assert e1 / e2 > 8.0  # 4th-order convergence towards the analytic jerk
    # Jerk is continuous across movement boundaries (minimum-snap profile).
    b = motion.breakpoints_s[(motion.breakpoints_s > 0.1) & (motion.breakpoints_s < trial.time_s[-1])]
    jl, jr = motion.marker_jets(b - 1e-9)[..., 3], motion.marker_jets(b + 1e-9)[..., 3]
    assert np.abs(jl - jr).max() < 1e-4 * scale


@pytest.mark.slow
def test_tremor_is_present_at_8_to_12_hz():
    def band_stats(tool):
        sos = signal.butter(4, 6.0, "highpass", fs=100.0, output="sos")
        hp = signal.sosfiltfilt(sos, tool.positions_m[:, :2], axis=0)
        f, P = signal.periodogram(hp, fs=100.0, axis=0)
        P = P.sum(axis=(1, 2))
        band = (f >= 8) & (f <= 12)
        return f[np.argmax(P)], P[band].sum()

    tool = synth.make_session(seed=1).trials[0].tool
    fpk, band = band_stats(tool)
    assert 8.0 <= fpk <= 12.0
    still = synth.make_session(seed=1, tremor_scale=0.0).trials[0].tool
    assert band_stats(still)[1] < 0.02 * band
    t = tool.time_s
    amp = np.linalg.norm(tool.positions_m - tool.motion.marker_jets(t, tremor=False)[..., 0], axis=-1)
    assert 0.1e-3 <= amp[:, :2].max() <= 0.35e-3


# ------------------------------------------------------------------- occlusions

@pytest.mark.slow
def test_occlusion_windows(trial):
    vis, N = trial.visible, trial.n_frames
    n_seen = vis.sum(axis=0)  # (T, M)
    in_window = np.zeros_like(n_seen, dtype=bool)
    for w in trial.windows:
        m = trial.markers.index(w.marker)
        assert np.all(n_seen[w.frame_first:w.frame_last + 1, m] < 2)
        in_window[w.frame_first:w.frame_last + 1, m] = True
        assert w.frame_first >= 50 and w.frame_last <= N - 51  # not at the ends
    # Elsewhere every marker is seen by two cameras or more: gaps are exactly the windows.
    assert np.all(n_seen[~in_window] >= 2)
    durations = np.array([w.duration_s for w in trial.windows])
    spans = durations + 1.0 / trial.rate_hz  # between the valid samples around the gap
    assert np.any(durations > 0.2) and np.all(durations[durations > 0.2] >= 0.3)
    assert np.any(spans < 0.2) and len(trial.windows) >= 3
    assert set(w.marker for w in trial.windows) == {"T1", "T2"}
    # Frame 0: every camera sees every marker (readers order cameras by first appearance).
    assert vis[:, 0].all()
    # Random occlusions cover about gap_rate of the samples outside the windows.
    share = 1.0 - vis[:, ~in_window].mean()
    assert abs(share - 0.03) < 0.006
    # Even with many random occlusions, gaps stay confined to the windows.
    busy = synth.make_session(seed=0, duration_s=8.0, gap_rate=0.25).trials[0]
    busy_in = np.zeros((busy.n_frames, 2), dtype=bool)
    for w in busy.windows:
        busy_in[w.frame_first:w.frame_last + 1, busy.markers.index(w.marker)] = True
    assert np.all(busy.visible.sum(axis=0)[~busy_in] >= 2)
    assert 0.2 < 1.0 - busy.visible[:, ~busy_in].mean() < 0.25
    none = synth.make_session(seed=0, gap_rate=0.0).trials[0]
    n_none = none.visible.sum(axis=0)
    assert np.all(n_none[~in_window] == 4) and len(none.windows) == len(trial.windows)


@pytest.mark.slow
def test_edge_windows_on_request():
    tr = synth.make_session(seed=4, duration_s=6.0, edge_windows=True).trials[0]
    firsts = [w.frame_first for w in tr.windows]
    lasts = [w.frame_last for w in tr.windows]
    assert 0 in firsts and tr.n_frames - 1 in lasts
    for w in tr.windows:
        m = tr.markers.index(w.marker)
        assert np.all(tr.visible[:, w.frame_first:w.frame_last + 1, m].sum(axis=0) < 2)


def test_random_occlusion_intervals():
    vis = synth.random_occlusions(np.random.default_rng(1), n_cameras=3, n_frames=4000, n_markers=2,
                                  rate_hz=100.0, gap_rate=0.05)
    occluded = ~vis
    assert np.all(occluded.sum(axis=1) == round(0.05 * 3999))
    for c in range(3):
        for m in range(2):
            x = np.r_[0, occluded[c, :, m].astype(int), 0]
            starts, stops = np.flatnonzero(np.diff(x) == 1), np.flatnonzero(np.diff(x) == -1)
            lengths = stops - starts
            assert lengths.min() >= 3 and lengths.max() <= 50 + 3


# ------------------------------------------------------------------------ files

@pytest.mark.slow
def test_written_layout_and_columns(written, session, trial):
    assert sorted(p.name for p in written.iterdir()) == ["calib", "session.toml", "trial_01", "truth"]
    assert not (written / "calib" / "calibration.json").exists()
    setup = tomllib.loads((written / "session.toml").read_text())
    assert setup == {"rcm": {"frame_rotation": session.frame_rotation.tolist()}}
    obj = pd.read_csv(written / "calib" / "object.csv")
    assert list(obj.columns) == ["marker", "x_m", "y_m", "z_m"]
    assert np.array_equal(obj[["x_m", "y_m", "z_m"]].to_numpy(), session.object_points_m)
    cal = pd.read_csv(written / "calib" / "points2d.csv")
    assert list(cal.columns) == POINTS2D_COLUMNS == ["frame", "camera", "marker", "u_px", "v_px"]
    assert len(cal) == 32 and (cal.frame == 0).all()
    assert list(pd.unique(cal.camera)) == ["cam1", "cam2", "cam3", "cam4"]
    assert np.allclose(cal[["u_px", "v_px"]].to_numpy().reshape(4, 8, 2), session.calib_uv_px, atol=1e-6)

    toml = tomllib.loads((written / "trial_01" / "trial.toml").read_text())
    assert toml["rate_hz"] == 100 and toml["calibration"] == "../calib/calibration.json"
    assert toml["tool"] == {"markers": ["T1", "T2"], "tip_offset_m": 0.25}
    assert toml["rcm"] == {"trocar_m": "estimate"}
    assert toml["gaps"] == {"max_gap_s": 0.2} and toml["lowpass"] == {"cutoff_hz": 5.0, "order": 4}

    pts = pd.read_csv(written / "trial_01" / "points2d.csv")
    assert list(pts.columns) == POINTS2D_COLUMNS
    assert len(pts) == trial.visible.sum() and not pts.isna().any().any()
    cam_idx = pts.camera.map({n: i for i, n in enumerate(session.cameras.names)}).to_numpy()
    mk_idx = pts.marker.map({"T1": 0, "T2": 1}).to_numpy()
    key = pts.frame.to_numpy() * 100 + cam_idx * 10 + mk_idx
    assert np.all(np.diff(key) > 0)  # ordered by frame, camera, marker
    assert np.allclose(pts[["u_px", "v_px"]].to_numpy(), trial.uv_px[cam_idx, pts.frame, mk_idx], atol=1e-6)


@pytest.mark.slow
def test_written_truth(written, session, trial):
    truth = written / "truth"
    m3 = pd.read_csv(truth / "markers3d.csv")
    assert list(m3.columns) == MARKERS3D_COLUMNS
    assert list(m3.columns[:6]) == ["frame", "time_s", "marker", "x_m", "y_m", "z_m"]
    assert list(pd.unique(m3.marker)) == ["T1", "T2", "tip"] and len(m3) == 3 * trial.n_frames
    T = trial.n_frames
    assert np.allclose(m3[["x_m", "y_m", "z_m"]].to_numpy().reshape(T, 3, 3), trial.tool.positions_m, atol=1e-9)
    assert np.allclose(m3[["jx_m_s3", "jy_m_s3", "jz_m_s3"]].to_numpy().reshape(T, 3, 3), trial.tool.jerks_m_s3,
                       atol=1e-9)
    jt = pd.read_csv(truth / "joints.csv")
    assert list(jt.columns) == JOINTS_COLUMNS
    # the joints in the session's frame (session.toml): the §f.1 formula written out gives the tip
    q = jt[["phi1_rad", "phi2_rad", "s3_m"]].to_numpy()
    R = session.frame_rotation
    u = np.stack([np.sin(q[:, 1]), -np.sin(q[:, 0]) * np.cos(q[:, 1]), np.cos(q[:, 0]) * np.cos(q[:, 1])], axis=1)
    assert np.allclose(trial.tool.trocar_m + q[:, 2:] * (u @ R.T), trial.tool.tip_m, atol=1e-8)
    assert np.allclose(q[:, 2], trial.tool.joints[:, 2], atol=1e-9)             # s3 has no frame
    assert np.abs(q[:, :2] - trial.tool.joints[:, :2]).max() > 0.05          # phi1, phi2 have one
    q_s, dq_s, ddq_s = session.truth_joints(trial)
    assert np.allclose(q, q_s, atol=1e-9)
    assert np.allclose(jt[["phi1_rad_s", "phi2_rad_s", "s3_m_s"]].to_numpy(), dq_s, atol=1e-9)
    assert np.allclose(jt[["phi1_rad_s2", "phi2_rad_s2", "s3_m_s2"]].to_numpy(), ddq_s, atol=1e-9)
    # in the motion's own frame, the joints it was drawn with
    q_m, dq_m, ddq_m = trial.tool.joints_in(trial.tool.R_lab_rcm)
    assert np.allclose(q_m, trial.tool.joints, atol=1e-12) and np.allclose(dq_m, trial.tool.joints_vel, atol=1e-11)
    assert np.allclose(ddq_m, trial.tool.joints_acc, atol=1e-10)
    assert np.allclose(jt[["tip_x_m", "tip_y_m", "tip_z_m"]].to_numpy(), trial.tool.tip_m, atol=1e-9)
    assert np.allclose(jt.time_s, np.arange(T) / 100.0, atol=1e-12)

    troc = json.loads((truth / "trocar.json").read_text())
    assert np.allclose(troc["trocar_m"], trial.tool.trocar_m, rtol=0, atol=0)
    assert np.array_equal(np.array(troc["frame_rotation"]), session.frame_rotation)
    assert np.array_equal(np.array(troc["motion_frame_rotation"]), trial.tool.R_lab_rcm)

    cams = json.loads((truth / "cameras.json").read_text())
    assert [c["name"] for c in cams["cameras"]] == ["cam1", "cam2", "cam3", "cam4"]
    for c, cam in enumerate(cams["cameras"]):
        assert np.array_equal(cam["dlt"], session.cameras.dlt[c])
        assert cam["image_size_px"] == [1280, 1024] and cam["distortion"] == {"k1": 0.0, "k2": 0.0}
        assert np.array_equal(cam["center_m"], session.cameras.center_m[c])
        assert np.array(cam["K"]).shape == (3, 3) and np.array(cam["R"]).shape == (3, 3)

    p2 = pd.read_csv(truth / "points2d.csv")
    assert list(p2.columns) == TRUTH_POINTS2D_COLUMNS
    assert len(p2) == 4 * T * 2 and set(p2.visible) == {0, 1}
    assert p2.visible.sum() == trial.visible.sum()
    uv = p2[["u_px", "v_px"]].to_numpy().reshape(T, 4, 2, 2).transpose(1, 0, 2, 3)
    assert np.allclose(uv, trial.uv_true_px, atol=1e-6)

    occ = pd.read_csv(truth / "occlusions.csv", keep_default_na=False)
    assert list(occ.columns) == OCCLUSIONS_COLUMNS
    assert [(r.marker, r.frame_first, r.frame_last) for r in occ.itertuples()] == [
        (w.marker, w.frame_first, w.frame_last) for w in trial.windows]


@pytest.mark.slow
def test_several_trials_layout(tmp_path):
    sess = synth.make_session(seed=9, duration_s=4.0, n_trials=2, n_short_windows=2, n_long_windows=1)
    write_session(sess, tmp_path / "s")
    root = tmp_path / "s"
    assert (root / "trial_02" / "trial.toml").is_file() and (root / "trial_02" / "points2d.csv").is_file()
    for name in ("markers3d.csv", "joints.csv", "trocar.json", "points2d.csv", "occlusions.csv"):
        assert (root / "truth" / name).is_file() and (root / "truth" / "trial_02" / name).is_file()
    t2 = json.loads((root / "truth" / "trial_02" / "trocar.json").read_text())
    assert np.array_equal(t2["trocar_m"], sess.trials[1].tool.trocar_m)


@pytest.mark.slow
def test_write_refuses_non_empty_folder(tmp_path):
    sess = synth.make_session(seed=0, duration_s=3.0, n_short_windows=1, n_long_windows=1)
    root = tmp_path / "existing"
    root.mkdir()
    write_session(sess, root)  # an empty folder is fine
    with pytest.raises(MocapValueError, match="existing"):
        write_session(sess, root)
    files = write_session(sess, root, overwrite=True)
    assert all(p.is_file() for p in files)
    (tmp_path / "afile").write_text("x")
    with pytest.raises(MocapValueError, match="afile"):
        write_session(sess, tmp_path / "afile", overwrite=True)
    # Nothing half-written is left behind (atomic writes).
    assert not list(root.rglob("*.tmp"))
