"""Calibration from a wand alone (mocap.camera.wand_init): synthetic truth and real easyWand projects.

Real data: two easyWand 5.6 projects of a bat wind-tunnel study (biol-jsh/DLC-DLTdv-workflow on
GitHub, ``windtunnelCalibration{1,2}/extrinsicCalib_20230228_easyWandData.mat``: 4 cameras,
2560 x 1600 px, a 0.2896 m wand, background and z-axis points, the lab's camera profile and
easyWand's own wand score). The repository has no licence file, so the files are not copied here:
the test reads them by path from a local mirror of that repository (a bare git directory, e.g. the
``fetch`` tool's ``/work/.mirror/biol-jsh+DLC-DLTdv-workflow/repo``, or the folder named by
``MOCAP_EASYWAND_MIRROR``), or from ``shared/data/real/easywand-bat-windtunnel/`` holding the two
``.mat`` files. A fresh CI machine has neither, and the test is skipped saying so.
"""

from __future__ import annotations

import os
import subprocess
import warnings
from pathlib import Path

import numpy as np
import pytest

from mocap.camera.cameraset import CameraSet
from mocap.camera.distortion import BrownCamera
from mocap.camera.wand_init import (_reframed, axis_frame, parse_axes, reframe, triangulate_normalized,
                                    wand_only_calibrate)
from mocap.core.errors import MocapValueError, MocapWarning
from mocap.synth import make_session
from mocap.synth.wand import make_wand_calibration

from conftest import REAL_DATA


def true_cameras(s):
    return s.cameras.camera_set()


def marker_errors_m(cams, trial):
    """Trial markers' 3D RMS error (raw, and after the best similarity onto the truth), metres."""
    X = cams.triangulate(trial.uv_px).points_m.reshape(-1, 3)
    Y = trial.tool.positions_m[:, :2].reshape(-1, 3)
    ok = np.isfinite(X).all(axis=1)
    X, Y = X[ok], Y[ok]
    raw = np.sqrt(np.mean(np.sum((X - Y) ** 2, axis=1)))
    mx, my = X.mean(axis=0), Y.mean(axis=0)
    U, S, Vt = np.linalg.svd((Y - my).T @ (X - mx))
    D = np.diag([1.0, 1.0, np.sign(np.linalg.det(U @ Vt))])
    s = np.trace(np.diag(S) @ D) / np.sum((X - mx) ** 2)
    Z = s * (X - mx) @ (U @ D @ Vt).T + my
    return raw, np.sqrt(np.mean(np.sum((Z - Y) ** 2, axis=1)))


def truth_on_axis_points(s, w):
    """The true cameras placed in the lab frame their own triangulation of the axis pixels defines."""
    tc = true_cameras(s)
    uv = w.axis_uv_px.mean(axis=1)
    P = tc.triangulate(uv[:, :, None]).points_m[:, 0]
    Rl, o = axis_frame(P, parse_axes(w.axes))
    return _reframed(tc, Rl, o - Rl @ w.axis_points_m[0])


def calibrate(s, w, **kw):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", MocapWarning)
        return wand_only_calibrate(w.uv_px, [w.image_size_px] * s.cameras.n_cameras, w.length_m,
                                   axis_uv=w.axis_uv_px.mean(axis=1), axes=parse_axes(w.axes),
                                   origin_m=w.axis_points_m[0], **kw)


@pytest.fixture(scope="module")
def synthetic():
    s = make_session(seed=1, duration_s=6.0)
    w = make_wand_calibration(s.cameras, seed=1, n_frames=500)
    return s, w, calibrate(s, w, model="brown")


# ------------------------------------------------------------------ frame helpers

def test_parse_axes_forms_and_refusals():
    assert parse_axes("origin,+z") == ("+z",)
    assert parse_axes(" Origin , +X, -y ") == ("+x", "-y")
    for bad in ("+z", "origin", "origin,+x,+x", "origin,+x,-x", "origin,up", "origin,+x,+y,+z"):
        with pytest.raises(MocapValueError):
            parse_axes(bad)


def test_axis_frame_recovers_a_known_rotation_and_origin():
    from scipy.spatial.transform import Rotation

    Rl = Rotation.from_rotvec([0.3, -0.5, 0.9]).as_matrix()     # lab axes (columns) in the old frame
    o = np.array([0.2, -1.0, 3.0])
    lab = np.array([[0, 0, 0], [0.7, 0, 0], [0, -0.4, 0]], dtype=float)   # origin, +x, -y in lab coordinates
    old = lab @ Rl.T + o
    R, origin = axis_frame(old, ("+x", "-y"))
    assert np.allclose(R, Rl, atol=1e-12) and np.allclose(origin, o, atol=1e-12)
    # One axis (+z): z exact, x from the given direction orthogonalised, right-handed.
    R1, _ = axis_frame(np.array([o, o + 2.0 * Rl[:, 2]]), ("+z",), camera_x=Rl[:, 0] + 0.3 * Rl[:, 2])
    assert np.allclose(R1, Rl, atol=1e-12)
    assert np.isclose(np.linalg.det(R1), 1.0)


def test_reframe_keeps_the_pixels_of_a_physical_point():
    rng = np.random.default_rng(3)
    from scipy.spatial.transform import Rotation

    R = Rotation.random(2, random_state=4).as_matrix()
    t = rng.normal(size=(2, 3)) + [0, 0, 5]
    Rl = Rotation.random(random_state=5).as_matrix()
    o = rng.normal(size=3)
    Xnew = rng.normal(size=(10, 3))
    Xold = Xnew @ Rl.T + o
    R2, t2 = reframe(R, t, Rl, o)
    assert np.allclose(np.einsum("cij,nj->cni", R, Xold) + t[:, None], np.einsum("cij,nj->cni", R2, Xnew) + t2[:, None])


def test_linear_triangulation_is_exact_on_noise_free_views():
    from scipy.spatial.transform import Rotation

    R = Rotation.from_rotvec([[0, 0, 0], [0, 0.4, 0], [0.1, -0.5, 0.05]]).as_matrix()
    t = np.array([[0, 0, 4.0], [-1.5, 0, 4.2], [1.8, 0.2, 4.1]])
    X = np.random.default_rng(0).uniform(-0.5, 0.5, (50, 3))
    Xc = np.einsum("cij,nj->cni", R, X) + t[:, None]
    xy = Xc[..., :2] / Xc[..., 2:3]
    xy[2, :10] = np.nan                               # camera 3 misses some points
    got = triangulate_normalized(xy, R, t, np.array([True, True, True]))
    assert np.allclose(got, X, atol=1e-9)
    only_one = triangulate_normalized(xy, R, t, np.array([True, False, False]))
    assert np.isnan(only_one).all()


# ------------------------------------------------------------------ synthetic wand session

def test_wand_only_brown_matches_the_true_cameras_up_to_a_similarity(synthetic):
    s, w, r = synthetic
    trial = s.trials[0]
    _, shape_w = marker_errors_m(r.cameras, trial)
    _, shape_t = marker_errors_m(true_cameras(s), trial)
    # The relative geometry: after the best similarity the wand cameras rebuild the markers as
    # well as the true ones (the trial's own pixel noise, 0.5 px, dominates both).
    assert shape_w <= 1.02 * shape_t
    # Camera centres in the lab frame within 3 cm of the truth 4-4.5 m away (the depth of a camera
    # trades against its focal length; measured 0.4-1.5 cm).
    assert np.max(np.linalg.norm(r.cameras.centers() - s.cameras.center_m, axis=1)) < 0.03
    assert len(r.dropped_frames) == 0


@pytest.mark.slow
def test_wand_only_brown_within_5_percent_of_the_true_cameras_on_the_axis_points():
    """Issue 25's criterion: 3D RMS of the trial markers within 1.05 x the true cameras placed in the
    lab by the same axis points. Met with 2000 wand frames; at 500 frames the wand cameras' own error
    at the axis points (0.2-0.5 mm) makes the ratio 0.95-1.2 (bench/calibrate.py prints both)."""
    s = make_session(seed=2, duration_s=6.0)
    w = make_wand_calibration(s.cameras, seed=2, n_frames=2000)
    r = calibrate(s, w, model="brown")
    raw_w, _ = marker_errors_m(r.cameras, s.trials[0])
    raw_t, _ = marker_errors_m(truth_on_axis_points(s, w), s.trials[0])
    assert raw_w <= 1.05 * raw_t


def test_wand_score_equals_what_the_pixel_noise_predicts(synthetic):
    """Predicted: first-order propagation of the true 0.5 px noise through the triangulation of each
    frame's two ends with the true cameras (bundle.predicted_length_sd, written independently of the
    adjustment); the observed SD of 497 frames has a 3.2 % standard error."""
    from mocap.camera.bundle import predicted_length_sd

    s, w, r = synthetic
    tc = true_cameras(s)
    ok = np.isfinite(r.lengths_m)
    X = tc.triangulate(np.where(ok[None, :, None, None], w.uv_px, np.nan)).points_m[ok]
    predicted = 100.0 * predicted_length_sd(tc, X, w.uv_px[:, ok], w.pixel_noise_px) / w.length_m
    assert r.wand_score == pytest.approx(predicted, rel=0.10)
    assert r.wand_score_predicted == pytest.approx(predicted, rel=0.06)      # from the fitted noise
    assert r.sigma_px == pytest.approx(w.pixel_noise_px, rel=0.05)
    # The mean length: unbiased within 4 standard errors.
    se = r.extra["length_sd_m"] / np.sqrt(ok.sum())
    assert abs(r.length_bias_m) < 4 * se


def test_outlier_frames_are_dropped_and_counted():
    s = make_session(seed=3, duration_s=2.0)
    w = make_wand_calibration(s.cameras, seed=3, n_frames=300)
    uv = w.uv_px.copy()
    bad = np.array([10, 50, 120, 200, 260])
    uv[1, bad, 0] += 40.0                                # a mis-clicked end in camera 2
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", MocapWarning)
        r = wand_only_calibrate(uv, [w.image_size_px] * 4, w.length_m, model="brown")
    seen = np.isfinite(uv[1, bad, 0]).all(axis=-1)
    assert set(bad[seen]) <= set(r.dropped_frames.tolist())
    assert len(r.dropped_frames) <= seen.sum() + 3
    assert np.isnan(r.lengths_m[bad[seen]]).all()
    assert r.wand_score < 0.4                           # the clean frames' score (~0.25 at 0.5 px)


def test_without_axis_points_the_frame_is_camera_1s_with_a_warning():
    s = make_session(seed=4, duration_s=2.0)
    w = make_wand_calibration(s.cameras, seed=4, n_frames=200)
    with pytest.warns(MocapWarning, match="camera 1"):
        r = wand_only_calibrate(w.uv_px, [w.image_size_px] * 4, w.length_m, model="dlt")
    lens = BrownCamera.from_dlt(r.cameras.dlt[0])
    assert np.allclose(lens.R, np.eye(3), atol=1e-6)
    # Camera 1's optical centre on its z axis, in front of the origin.
    c = r.cameras.centers()[0]
    assert abs(c[0]) < 1e-6 and abs(c[1]) < 1e-6 and c[2] < -1.0
    assert r.frame["source"] == "camera 1"
    # Distances between cameras are the truth's (the frame is rigid, the scale metric).
    d_true = np.linalg.norm(s.cameras.center_m[:, None] - s.cameras.center_m[None], axis=-1)
    d = np.linalg.norm(r.cameras.centers()[:, None] - r.cameras.centers()[None], axis=-1)
    assert np.allclose(d, d_true, rtol=0.005)         # 0.2 % measured with 200 frames


def test_profile_held_fixed_keeps_the_intrinsics():
    s = make_session(seed=5, duration_s=2.0, distortion_k1=-0.1)
    w = make_wand_calibration(s.cameras, seed=5, n_frames=300)
    c = s.cameras
    profile = [(c.K[i], np.array([c.k1, 0, 0, 0, 0])) for i in range(4)]
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", MocapWarning)
        r = wand_only_calibrate(w.uv_px, [w.image_size_px] * 4, w.length_m, model="brown", profile=profile,
                                intrinsics="fixed", distortion_terms=())
    for i, lens in enumerate(r.cameras.lenses):
        assert np.array_equal(lens.K, c.K[i]) and lens.dist[0] == c.k1
    assert r.wand_score < 0.4
    with pytest.raises(MocapValueError, match="brown"):
        wand_only_calibrate(w.uv_px, [w.image_size_px] * 4, w.length_m, model="dlt", profile=profile)


@pytest.mark.parametrize("k1, kept", [(0.0, False), (-0.1, True)])
def test_distortion_term_kept_only_when_the_lens_has_it(k1, kept):
    s = make_session(seed=4, duration_s=2.0, distortion_k1=k1)
    w = make_wand_calibration(s.cameras, seed=4, n_frames=300)
    r = calibrate(s, w, model="brown")
    test = r.extra["distortion_test"]
    assert test["terms"]["k1"]["kept"] is kept and test["terms"]["k1"]["dof"] == 4
    assert r.distortion_terms == (("k1",) if kept else ())
    if kept:
        # The estimate is the lens's, within 5 standard errors in every camera.
        t = test["terms"]["k1"]
        assert np.all(np.abs(np.array(t["estimate"]) - k1) < 5 * np.array(t["se"]))
    else:
        assert test["dropped"] == ["k1"] and all(lens.dist[0] == 0 for lens in r.cameras.lenses)
    untested = calibrate(s, w, model="brown", distortion_test=False)
    assert untested.distortion_terms == ("k1",) and untested.extra["distortion_test"] is None


def test_too_few_frames_refused():
    s = make_session(seed=6, duration_s=2.0)
    w = make_wand_calibration(s.cameras, seed=6, n_frames=20)
    uv = w.uv_px.copy()
    uv[:, 5:] = np.nan
    with pytest.raises(MocapValueError, match="frames"):
        wand_only_calibrate(uv, [w.image_size_px] * 4, w.length_m)


# ------------------------------------------------------------------ real easyWand projects

EASYWAND_FILES = ("windtunnelCalibration1/extrinsicCalib_20230228_easyWandData.mat",
                  "windtunnelCalibration2/extrinsicCalib_20230228_easyWandData.mat")


def _easywand_file(rel, tmp_path) -> Path:
    """One project's .mat by path (shared data folder, or the blob of a local mirror), else skip."""
    local = REAL_DATA / "easywand-bat-windtunnel" / Path(rel).name
    if local.is_file():
        return local
    mirror = Path(os.environ.get("MOCAP_EASYWAND_MIRROR", "/work/.mirror/biol-jsh+DLC-DLTdv-workflow/repo"))
    if not mirror.is_dir():
        pytest.skip(f"real easyWand projects absent: no {local} and no mirror of biol-jsh/DLC-DLTdv-workflow at "
                    f"{mirror} (set MOCAP_EASYWAND_MIRROR to a clone's git directory)")
    out = tmp_path / Path(rel).name
    try:
        blob = subprocess.run(["git", "--git-dir", str(mirror), "show", f"HEAD:{rel}"], capture_output=True,
                              check=True).stdout
    except (OSError, subprocess.CalledProcessError) as exc:
        pytest.skip(f"real easyWand project {rel} not readable from {mirror}: {exc}")
    out.write_bytes(blob)
    return out


def easywand_project(path):
    """Observations (upper-left pixels), the lab's profile as easyWand started from it, and its score."""
    import scipy.io as sio

    d = sio.loadmat(path, squeeze_me=True, struct_as_record=False)["easyWandData"]
    C = int(d.nCams)
    H = d.imageHeight.astype(float)
    W = d.imageWidth.astype(float)

    def flip(a, n_pts):
        # DLTdv/easyWand rows: pt1 (cam1 X Y, cam2 X Y, ...), pt2 (...); y up from the lower-left.
        a = np.asarray(a, dtype=float).reshape(len(a), n_pts, C, 2).transpose(2, 0, 1, 3).copy()
        a[..., 1] = H[:, None, None] - a[..., 1]
        return a

    uv = flip(d.wandPts, 2)                                      # (C, T, 2, 2)
    bg = flip(d.backgroundPts, 1)[:, :, 0]
    ax = flip(d.axisPts, 1)[:, :, 0]
    pp = d.principalPoints.astype(float).reshape(-1, 2)
    nl = np.asarray(d.nlin, dtype=float).reshape(-1, 5)           # k1 k2 t1 t2 k3 per camera
    # The profile easyWand started from (estFocalLengths, pp_est = the profile's), its distortion,
    # in upper-left pixels: the principal point flipped with the pixels, t1 with the y axis.
    f0 = d.estFocalLengths.astype(float)
    profile = [(np.array([[f0[c], 0, pp[c, 0]], [0, f0[c], H[c] - pp[c, 1]], [0, 0, 1]]),
                np.array([nl[c, 0], nl[c, 1], -nl[c, 2], nl[c, 3], nl[c, 4]])) for c in range(C)]
    sizes = [(int(W[c]), int(H[c])) for c in range(C)]
    return uv, bg, ax, profile, sizes, float(d.wandLen), float(d.wandScore)


def easywand_folder(path, folder, *, intrinsics):
    """The project as a lab brings it to mocap: its xypts files and profile as easyWand has them
    (lower-left pixels, for the points and the profile alike), ``[dltdv] image_height_px``."""
    import scipy.io as sio

    d = sio.loadmat(path, squeeze_me=True, struct_as_record=False)["easyWandData"]
    C = int(d.nCams)
    H = d.imageHeight.astype(float)
    assert np.all(H == H[0])                  # one image_height_px for the folder
    folder.mkdir(parents=True, exist_ok=True)

    def xypts(name, a, n_pts):
        head = ",".join(f"pt{p + 1}_cam{c + 1}_{ax}" for p in range(n_pts) for c in range(C) for ax in "XY")
        np.savetxt(folder / name, np.asarray(a, dtype=float).reshape(len(a), -1), delimiter=",", header=head,
                   comments="", fmt="%.17g")

    xypts("wand_xypts.csv", d.wandPts, 2)
    xypts("background_xypts.csv", d.backgroundPts, 1)
    xypts("axis_xypts.csv", d.axisPts, 1)
    pp = d.principalPoints.astype(float).reshape(-1, 2)
    nl = np.asarray(d.nlin, dtype=float).reshape(-1, 5)
    f0 = d.estFocalLengths.astype(float)
    (folder / "profile.txt").write_text("".join(
        f"{c + 1} {float(f0[c])!r} {int(d.imageWidth[c])} {int(H[c])} {float(pp[c, 0])!r} {float(pp[c, 1])!r} 1 "
        + " ".join(repr(float(v)) for v in nl[c]) + "\n" for c in range(C)))
    (folder / "calib.toml").write_text(
        f"[wand]\nlength_m = {float(d.wandLen)!r}\n[cameras]\ncamera_profile = \"profile.txt\"\n"
        f"intrinsics = \"{intrinsics}\"\n[frame]\naxes = \"origin,+z\"\n[dltdv]\nimage_height_px = {float(H[0])!r}\n")
    return folder


def wand_only_folder(folder):
    from mocap.pipeline.steps_camera import wand_only_calibrate_folder

    with warnings.catch_warnings():
        warnings.simplefilter("ignore", MocapWarning)
        return wand_only_calibrate_folder(folder, model="brown", distortion_terms=())[0]


@pytest.mark.parametrize("rel", EASYWAND_FILES)
def test_real_easywand_project_wand_score_within_5_percent_of_easywands(rel, tmp_path):
    """The folder as easyWand has it (lower-left points and profile), through mocap's folder path."""
    path = _easywand_file(rel, tmp_path)
    *_, length, score = easywand_project(path)
    r = wand_only_folder(easywand_folder(path, tmp_path / "calib", intrinsics="refine"))
    assert r.wand_score <= 1.05 * score
    # Not a degenerate fit: the wand's mean length is its given length within 1 %, the residuals a
    # few pixels at most (easyWand's own DLT residuals are 1.1-2.2 px on these projects).
    assert abs(r.length_bias_m) < 0.01 * length
    assert np.all(r.rms_px < 3.0)
    # Over every frame, the dropped ones included, still no worse than 1.25 x easyWand's.
    assert r.extra["wand_score_all_frames"] <= 1.25 * score


@pytest.mark.parametrize("rel", EASYWAND_FILES)
def test_real_easywand_profile_flipped_with_lower_left_points(rel, tmp_path):
    """Intrinsics held at the profile, the score tells whether the principal point is where the lens
    has it: the folder path (profile as-is, [dltdv] image_height_px) scores as the profile flipped to
    upper-left in this test (easywand_project: ``H - ppy``, ``-t1``) does. Measured: 0.636 / 0.353,
    against 0.772 / 0.685 with the profile left unflipped (easyWand's own: 0.558 / 0.245)."""
    path = _easywand_file(rel, tmp_path)
    uv, bg, ax, profile, sizes, length, score = easywand_project(path)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", MocapWarning)
        want = wand_only_calibrate(uv, sizes, length, background_uv=bg, axis_uv=ax, axes=("+z",), profile=profile,
                                   intrinsics="fixed", model="brown", distortion_terms=())
    r = wand_only_folder(easywand_folder(path, tmp_path / "calib", intrinsics="fixed"))
    assert r.wand_score == pytest.approx(want.wand_score, rel=1e-6)
    np.testing.assert_allclose(r.rms_px, want.rms_px, rtol=1e-6)


# ------------------------------------------------------------------ the folder, end to end

@pytest.mark.slow
def test_cli_synth_wand_session_calibrates_and_triangulates(tmp_path):
    import json

    from helpers import invoke

    root = tmp_path / "s"
    res = invoke(["synth", root, "--calibration", "wand", "--wand-frames", 300, "--duration", 2, "--seed", 3])
    assert res.exit_code == 0, res.output
    calib = root / "calib"
    assert not (calib / "object.csv").exists() and (calib / "wand_xypts.csv").is_file()
    res = invoke(["calibrate", calib, "--model", "brown", "--dltdv-out", tmp_path / "coefs.csv"])
    assert res.exit_code == 0, res.output
    assert "wand score" in res.stdout and "coefs_profile.txt" in res.stdout
    body = json.loads((calib / "calibration.json").read_text())
    assert body["method"] == "wand only" and body["frame"]["source"] == "axis points"
    w = body["wand_only"]
    assert body["wand_score"] == w["wand_score"] and 0.1 < w["wand_score"] < 0.5
    assert w["n_frames_dropped"] == len(w["dropped_frames"]) == 0
    assert w["files"]["wand"] == "wand_xypts.csv" and w["files"]["axis"] == "axis_xypts.csv"
    for cam in body["cameras"]:
        assert cam["model"] == "brown" and 0.3 < cam["rms_px"] < 1.0 and cam["n_points"] > 300
    # The trial's markers, triangulated with the file's cameras, land on the truth within a few mm.
    cams = CameraSet.load(calib / "calibration.json")
    s = make_session(seed=3, duration_s=2.0)
    raw, _ = marker_errors_m(cams, s.trials[0])
    assert raw < 0.004
    # The DLTdv8 export (undistorted cameras' coefficients + profile) gives the same 3D.
    from mocap.camera.distortion import ProfileLens
    from mocap.io.calibration import read_dltdv_coefficients
    from mocap.io.camera_profile import read_camera_profile

    profiles = read_camera_profile(tmp_path / "coefs_profile.txt")
    assert [p.image_size_px for p in profiles] == [tuple(c["image_size_px"]) for c in body["cameras"]]
    assert profiles[0].image_size_px == (1280.0, 1024.0)
    dlt = read_dltdv_coefficients(tmp_path / "coefs.csv")
    exported = CameraSet(cams.names, dlt).with_profiles(
        [ProfileLens(p.camera_matrix(), p.distortion()) for p in profiles])
    uv = s.trials[0].uv_px
    a = cams.triangulate(uv).points_m
    b = exported.triangulate(uv).points_m
    ok = np.isfinite(a).all(axis=-1)
    assert ok.mean() > 0.5 and np.nanmax(np.abs(a - b)[ok]) < 1e-6


def _folder(tmp_path, toml, *, n=60):
    s = make_session(seed=8, duration_s=1.0)
    w = make_wand_calibration(s.cameras, seed=8, n_frames=n)
    from mocap.synth.wand import write_wand_calibration

    write_wand_calibration(w, tmp_path)
    (tmp_path / "calib.toml").write_text(toml)
    return tmp_path


@pytest.mark.parametrize("toml, field", [
    ("[cameras]\nimage_size_px = [1280, 1024]\n", "wand.length_m"),
    ("[wand]\nlength_m = -1\n[cameras]\nimage_size_px = [1280, 1024]\n", "wand.length_m"),
    ("[wand]\nlength_m = 0.5\n", "cameras.image_size_px"),
    ("[wand]\nlength_m = 0.5\n[cameras]\nimage_size_px = [[1280, 1024]]\n", "cameras.image_size_px"),
    ("[wand]\nlength_m = 0.5\n[cameras]\nimage_size_px = [1280, 1024]\nintrinsics = \"fixed\"\n",
     "cameras.intrinsics"),
    ("[wand]\nlength_m = 0.5\n[cameras]\nimage_size_px = [1280, 1024]\n", "frame.axes"),
    ("[wand]\nlength_m = 0.5\n[cameras]\nimage_size_px = [1280, 1024]\n[frame]\naxes = \"origin,+x,+y\"\n"
     "origin_m = [0.5, 0.5]\n", "frame.origin_m"),
    ("[wand]\nlength_m = 0.5\n[cameras]\nimage_size_px = [1280, 1024]\ncamera_profle = \"p.txt\"\n",
     "cameras.camera_profle"),
    ("[wand]\nlength_m = 0.5\n[camera]\nimage_size_px = [1280, 1024]\n", "camera"),
])
def test_bad_calib_toml_is_one_line_naming_the_field(tmp_path, toml, field):
    from mocap.core.errors import InputFileError
    from mocap.io.wand import read_wand_folder

    folder = _folder(tmp_path, toml)
    with pytest.raises(InputFileError) as exc:
        read_wand_folder(folder)
    assert exc.value.field == field and "\n" not in str(exc.value)


def test_reader_averages_axis_frames_and_flips_lower_left_pixels(tmp_path):
    from mocap.io.wand import is_wand_folder, read_wand_folder

    folder = _folder(tmp_path, "[wand]\nlength_m = 0.5\n[cameras]\nimage_size_px = [1280, 1024]\n"
                               "[frame]\naxes = \"origin,+x,+y\"\n")
    assert is_wand_folder(folder)
    wf = read_wand_folder(folder)
    s = make_session(seed=8, duration_s=1.0)
    w = make_wand_calibration(s.cameras, seed=8, n_frames=60)
    assert np.allclose(wf.axis_uv_px, w.axis_uv_px.mean(axis=1), atol=1e-5)
    assert np.allclose(wf.uv_px, w.uv_px, atol=1e-5, equal_nan=True)
    (folder / "calib.toml").write_text("[wand]\nlength_m = 0.5\n[cameras]\nimage_size_px = [1280, 1024]\n"
                                       "[frame]\naxes = \"origin,+x,+y\"\n[dltdv]\nimage_height_px = 1024\n")
    flipped = read_wand_folder(folder)
    assert np.allclose(flipped.uv_px[..., 1], 1024 - w.uv_px[..., 1], atol=1e-5, equal_nan=True)
    (folder / "object.csv").write_text("marker,x_m,y_m,z_m\n")
    assert not is_wand_folder(folder)


def test_folder_profile_read_by_camera_profile_gives_sizes_and_is_flipped_with_lower_left_points(tmp_path):
    from mocap.core.errors import InputFileError
    from mocap.io.wand import read_wand_folder

    folder = _folder(tmp_path, "[wand]\nlength_m = 0.5\n[cameras]\ncamera_profile = \"lab.txt\"\n"
                               "[frame]\naxes = \"origin,+x,+y\"\n")
    lines = [f"{c} {1700 + 10 * c} 1280 1024 {640 + c} {512 - c} 1 -0.15 0.12 0.001 0.002 0" for c in range(1, 5)]
    (folder / "lab.txt").write_text("\n".join(lines) + "\n")
    wf = read_wand_folder(folder)
    assert wf.image_size_px == [(1280, 1024)] * 4 and len(wf.profiles) == 4
    K = wf.profiles[1].camera_matrix()
    assert K[0, 0] == 1720 and K[0, 2] == 642 and K[1, 2] == 510
    # Lower-left xypts: the profile is in the points' origin, so it is flipped with them.
    (folder / "calib.toml").write_text("[wand]\nlength_m = 0.5\n[cameras]\ncamera_profile = \"lab.txt\"\n"
                                       "[frame]\naxes = \"origin,+x,+y\"\n[dltdv]\nimage_height_px = 1024\n")
    flipped = read_wand_folder(folder)
    assert flipped.profiles[1].camera_matrix()[1, 2] == 1024 - 510 and flipped.profiles[0].t1 == -0.001
    assert flipped.profiles[0].t2 == 0.002 and flipped.profiles[0].ppx_px == 641
    # A size that contradicts the profile, and a profile with the wrong number of cameras, are refused.
    (folder / "calib.toml").write_text("[wand]\nlength_m = 0.5\n[cameras]\ncamera_profile = \"lab.txt\"\n"
                                       "image_size_px = [1920, 1080]\n[frame]\naxes = \"origin,+x,+y\"\n")
    with pytest.raises(InputFileError) as exc:
        read_wand_folder(folder)
    assert exc.value.field == "cameras.image_size_px" and "lab.txt" in str(exc.value)
    (folder / "calib.toml").write_text("[wand]\nlength_m = 0.5\n[cameras]\ncamera_profile = \"lab.txt\"\n"
                                       "[frame]\naxes = \"origin,+x,+y\"\n")
    (folder / "lab.txt").write_text("\n".join(lines[:3]) + "\n")
    with pytest.raises(InputFileError, match="3 camera"):
        read_wand_folder(folder)
    (folder / "lab.txt").write_text("1 1700 1280 1024 640\n")
    with pytest.raises(InputFileError) as exc:
        read_wand_folder(folder)
    assert exc.value.row == 1
