import warnings

import numpy as np
import pandas as pd
import pytest

from helpers import CUBE, four_cameras
from mocap.camera.calibration import calibrate_cameras
from mocap.camera.dlt import (
    camera_center,
    check_control_points,
    decompose_dlt,
    dlt_from_projection,
    flip_image_origin,
    project,
    projection_from_dlt,
    solve_dlt,
)
from mocap.core.errors import MocapValueError, MocapWarning


def test_projection_dlt_round_trip():
    dlt, *_ = four_cameras()
    P = projection_from_dlt(dlt)
    assert P.shape == (4, 3, 4)
    np.testing.assert_allclose(dlt_from_projection(P * 3.7), dlt, rtol=1e-12)


@pytest.mark.parametrize("method", ["hartley", "lstsq"])
def test_noise_free_calibration_recovers_camera(method):
    dlt, K, Rs, Cs = four_cameras()
    for c in range(4):
        sol = solve_dlt(CUBE, project(dlt[c], CUBE), method=method)
        np.testing.assert_allclose(sol.dlt, dlt[c], rtol=1e-8, atol=1e-10)
        assert sol.rms_px < 1e-8
        geo = decompose_dlt(sol.dlt)
        np.testing.assert_allclose(geo.center_m, Cs[c], atol=1e-8)
        np.testing.assert_allclose(geo.K, K, atol=1e-6)
        np.testing.assert_allclose(geo.R, Rs[c], atol=1e-10)
        np.testing.assert_allclose(camera_center(sol.dlt), Cs[c], atol=1e-8)


def test_hartley_condition_number_is_small_for_the_cube():
    dlt, *_ = four_cameras()
    sol = solve_dlt(CUBE, project(dlt[0], CUBE))
    # equations.md §a.3: about 3 for the normalised cube system.
    assert 1.0 < sol.condition_number < 10.0


@pytest.mark.slow
def test_noisy_calibration_accuracy_matches_noise():
    rng = np.random.default_rng(3)
    dlt, _, _, Cs = four_cameras()
    errs, loo = [], []
    for _ in range(20):
        uv = project(dlt, CUBE) + rng.normal(0, 0.5, (4, 8, 2))
        res = calibrate_cameras(CUBE, uv, camera_names=list("abcd"), marker_names=list("12345678"))
        errs.append(res.reconstruction_rms_m)
        loo.append(res.leave_one_out_rms_m)
        # The residual of 16 equations over 11 unknowns: E[rms²] = σ² · 2(16-11)/16 per point.
        for s in res.solutions:
            assert s.rms_px < 1.5
    # 0.5 px at 4.2 m and f = 1500 px is ~1.4 mm per camera ray; the rebuilt control points
    # are fitted, the left-out ones are not, so leave-one-out must be clearly larger.
    assert 0.2e-3 < np.mean(errs) < 2e-3
    assert np.mean(loo) > 1.5 * np.mean(errs)
    assert np.mean(loo) < 6e-3


def test_refinement_does_not_increase_reprojection_error():
    rng = np.random.default_rng(5)
    dlt, *_ = four_cameras()
    X = rng.uniform(0, 1, (20, 3))
    uv = project(dlt[1], X) + rng.normal(0, 0.5, (20, 2))
    lin = solve_dlt(X, uv)
    ref = solve_dlt(X, uv, refine=True)
    assert ref.refined_from_rms_px == pytest.approx(lin.rms_px)
    assert ref.rms_px <= lin.rms_px + 1e-12
    assert ref.rms_px < lin.rms_px  # with noise there is always something to gain


def test_refinement_helps_when_depths_differ_widely():
    # Points spread from 1.5 m to 6 m in depth: the algebraic error weights them by D(X),
    # the reprojection refinement does not.
    rng = np.random.default_rng(8)
    dlt, *_ = four_cameras(distance=3.0)
    X = np.column_stack([rng.uniform(-1, 2.5, 40), rng.uniform(-1, 2.5, 40), rng.uniform(0, 1.5, 40)])
    uv = project(dlt[0], X) + rng.normal(0, 1.0, (40, 2))
    lin = solve_dlt(X, uv)
    ref = solve_dlt(X, uv, refine=True)
    assert ref.rms_px < lin.rms_px


def test_too_few_points():
    dlt, *_ = four_cameras()
    with pytest.raises(MocapValueError, match="at least 6"):
        solve_dlt(CUBE[:5], project(dlt[0], CUBE[:5]))


def test_coplanar_points_rejected():
    pts = np.array([[x, y, 0.0] for x in (0, 0.5, 1) for y in (0, 0.5, 1)])
    with pytest.raises(MocapValueError, match="one plane"):
        check_control_points(pts)
    line = np.column_stack([np.linspace(0, 1, 8)] * 3)
    with pytest.raises(MocapValueError, match="one line"):
        check_control_points(line)


def test_nearly_coplanar_warns():
    pts = CUBE.copy()
    pts[:, 2] *= 0.01
    with pytest.warns(MocapWarning, match="nearly coplanar"):
        check_control_points(pts)


def _origin_near_camera(distance_m, noise_px, seed=1):
    """Camera 0 of four_cameras in a frame whose origin is ``distance_m`` from its centre
    (towards the cube, ~4 m away): object points and their (noisy) pixels."""
    dlt, *_ = four_cameras()
    C = camera_center(dlt[0])
    toward = (np.array([0.5, 0.5, 0.5]) - C) / np.linalg.norm(np.array([0.5, 0.5, 0.5]) - C)
    shift = C + distance_m * toward
    T = np.eye(4)
    T[:3, 3] = shift
    P_new = projection_from_dlt(dlt[0]) @ T  # the same camera in a frame whose origin is at `shift`
    X_new = CUBE - shift
    uv = project(dlt_from_projection(P_new), X_new) + np.random.default_rng(seed).normal(0, noise_px, (8, 2))
    return X_new, uv


def _principal_plane_warnings(fn):
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        out = fn()
    return out, [str(w.message) for w in caught if "principal plane" in str(w.message)]


def test_origin_near_principal_plane_warns_for_lstsq_only():
    """Audit s5 #4: the warning belongs to the method that fails there. The plain L12 = 1
    least squares degrades as the origin nears the principal plane; the normalised solution
    is gauge-free and fits as well as anywhere."""
    X, uv = _origin_near_camera(0.05, 0.5)                      # origin depth ~1 % of the points'
    far_X, far_uv = _origin_near_camera(4.0, 0.5)               # origin inside the volume
    reference = solve_dlt(far_X, far_uv).rms_px
    lstsq, warned = _principal_plane_warnings(lambda: solve_dlt(X, uv, method="lstsq"))
    assert lstsq.rms_px > 1.1 * reference                        # it does fail ...
    assert len(warned) == 1 and "'lstsq'" in warned[0] and "--method hartley" in warned[0]
    hartley, warned = _principal_plane_warnings(lambda: solve_dlt(X, uv))
    assert hartley.rms_px == pytest.approx(reference, rel=1e-6)  # ... and hartley does not
    assert warned == []
    # lstsq on exact pixels, or refined, fits: nothing to warn about
    X0, uv0 = _origin_near_camera(0.05, 0.0)
    assert _principal_plane_warnings(lambda: solve_dlt(X0, uv0, method="lstsq"))[1] == []
    refined, warned = _principal_plane_warnings(lambda: solve_dlt(X, uv, method="lstsq", refine=True))
    assert refined.rms_px <= reference * 1.01 and warned == []


def test_flip_image_origin_round_trip():
    dlt, *_ = four_cameras()
    H = 1024.0
    flipped = flip_image_origin(dlt[2], H)
    uv = project(dlt[2], CUBE)
    uvf = project(flipped, CUBE)
    np.testing.assert_allclose(uvf[:, 0], uv[:, 0], atol=1e-9)
    np.testing.assert_allclose(uvf[:, 1], H - uv[:, 1], atol=1e-9)
    np.testing.assert_allclose(flip_image_origin(flipped, H), dlt[2], atol=1e-12)


# ---------------------------------------------------------------- real data

def _vaila(real_data):
    base = real_data("vaila-dlt3d-8cam")
    X = np.loadtxt(base / "ref3d" / "ref3d_realworld.csv", delimiter=",")
    obs, ref = [], []
    for c in range(1, 9):
        px = pd.read_csv(base / "pixelcoords" / f"c0{c}_markers_1_line.csv")
        obs.append(px.iloc[0].to_numpy(float)[1:].reshape(-1, 2))
        # The upstream header is wrong (PROVENANCE.md); the 11 values are L1..L11 in order.
        coeff = pd.read_csv(base / "dlt3d" / f"c0{c}_markers_1_line.dlt3d")
        ref.append(coeff.iloc[0].to_numpy(float)[1:])
    return X, np.array(obs), np.array(ref)


def test_vaila_coefficients_reproduced(real_data):
    X, obs, ref = _vaila(real_data)
    rms_ref = [4.99, 6.53, 10.60, 8.19, 6.24, 7.35, 12.09, 7.84]  # PROVENANCE.md, px
    for c in range(8):
        sol = solve_dlt(X, obs[c], method="lstsq")
        # vailá writes 6 decimals: agreement to half the last digit.
        np.testing.assert_allclose(sol.dlt, ref[c], rtol=0, atol=5.1e-7)
        assert sol.rms_px == pytest.approx(rms_ref[c], abs=0.006)
        # The normalised solution minimises a different algebraic error: close, not equal.
        assert solve_dlt(X, obs[c]).rms_px == pytest.approx(sol.rms_px, rel=0.03)


def test_vaila_reconstruction_and_leave_one_out(real_data):
    from mocap.camera.cameraset import CameraSet

    X, obs, ref = _vaila(real_data)
    cams = CameraSet(tuple(f"c{i}" for i in range(1, 9)), ref)
    err = cams.triangulate(obs, weighting="none").points_m - X
    d = np.linalg.norm(err, axis=1)
    # PROVENANCE.md: RMS 41.1 mm, mean 35.0, max 86.1 mm with all 8 cameras.
    assert np.sqrt(np.mean(d**2)) == pytest.approx(0.0411, abs=0.0005)
    assert d.mean() == pytest.approx(0.0350, abs=0.0005)
    assert d.max() == pytest.approx(0.0861, abs=0.0005)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", MocapWarning)
        res = calibrate_cameras(X, obs, camera_names=cams.names, marker_names=[str(i) for i in range(25)],
                                method="lstsq")
    assert res.leave_one_out_rms_m == pytest.approx(0.0491, abs=0.0025)  # PROVENANCE: 49.1 mm
    # The known flaw: centre-pole points 21-25 reconstruct 72-86 mm off.
    assert np.all(np.linalg.norm(err[20:], axis=1) > 0.07)


def test_vaila_corner_poles_only(real_data):
    X, obs, _ = _vaila(real_data)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", MocapWarning)
        res = calibrate_cameras(X[:20], obs[:, :20], camera_names=[f"c{i}" for i in range(8)],
                                marker_names=[str(i) for i in range(20)], method="lstsq")
    rms = [s.rms_px for s in res.solutions]
    # PROVENANCE.md: 2.5-5.8 px per camera and 9 mm RMS on the 20 corner-pole points.
    assert 2.3 < min(rms) and max(rms) < 6.0
    e = res.cameras.triangulate(obs[:, :20], weighting="none").points_m - X[:20]
    assert np.sqrt(np.mean(np.sum(e**2, axis=1))) == pytest.approx(0.009, abs=0.0005)
    # ... and puts the centre pole at X = 1.10 m rather than the listed 1.22 m.
    centre = res.cameras.triangulate(obs[:, 20:], weighting="none").points_m
    np.testing.assert_allclose(centre[:, 0], 1.10, atol=0.01)


def test_dltx_six_point_reference(real_data):
    base = real_data("dltx-readme-6pt")
    cp = pd.read_csv(base / "control_points.csv")
    ref = pd.read_csv(base / "reference_reconstruction.csv")
    X = cp[["X", "Y", "Z"]].to_numpy(float)
    obs = np.stack([cp[["cam1_u", "cam1_v"]].to_numpy(float), cp[["cam2_u", "cam2_v"]].to_numpy(float)])
    res = calibrate_cameras(X, obs, camera_names=["cam1", "cam2"], marker_names=[str(p) for p in cp["point"]],
                            method="hartley", leave_one_out=False)
    q = ref.iloc[0]
    uv = np.array([[q.cam1_u, q.cam1_v], [q.cam2_u, q.cam2_v]], dtype=float)
    p = res.cameras.triangulate(uv[:, None, :], weighting="none").points_m[0]
    # dltx (Hartley-normalised, like ours) prints (-0.1317, 0.8715, 2549.753); the true
    # point is (0, 0, 2550). Units are the file's (probably mm).
    np.testing.assert_allclose(p, [q.X, q.Y, q.Z], atol=0.05)
    assert np.linalg.norm(p - [0, 0, 2550]) < 1.0


def _vgg_house(real_data):
    """VGG Model House: the 672 points (world origin ~ camera 0) and each view's corners."""
    base = real_data("vgg-model-house")
    X = np.loadtxt(base / "3D" / "house.p3d")
    idx = [ln.split() for ln in (base / "2D" / "house.nview-corners").read_text().splitlines() if ln.strip()]
    views = []
    for v in range(10):
        corners = np.loadtxt(base / "2D" / f"house.00{v}.corners")
        seen = [i for i, row in enumerate(idx) if row[v] != "*"]
        views.append((X[seen], corners[[int(idx[i][v]) for i in seen]]))
    return views


def test_vgg_house_lstsq_warned_where_it_fails(real_data):
    """Audit s5 #4 on real data: PROVENANCE.md, the L12 = 1 least squares fails for views 0-2
    (origin almost in their principal planes); the normalised DLT fits every view < 1 px.
    The warning must name exactly the views where lstsq fits worse, and never hartley's."""
    for v, (X, uv) in enumerate(_vgg_house(real_data)):
        hartley, warned_h = _principal_plane_warnings(lambda: solve_dlt(X, uv, who=f"view{v}"))
        lstsq, warned_l = _principal_plane_warnings(lambda: solve_dlt(X, uv, method="lstsq", who=f"view{v}"))
        assert hartley.rms_px < 1.0 and warned_h == []
        fails = lstsq.rms_px > 1.1 * hartley.rms_px
        assert bool(warned_l) == fails, (v, lstsq.rms_px, hartley.rms_px, warned_l)
        if v <= 2:                                   # PROVENANCE.md: 7.3, 20.9, 1.6 px
            assert fails and f"view{v}" in warned_l[0] and f"{lstsq.rms_px:.3g} px" in warned_l[0]
