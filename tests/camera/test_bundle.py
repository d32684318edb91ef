"""Wand bundle adjustment: accuracy against the true cameras, the wand length, robustness, bad inputs."""

import numpy as np
import pytest

from mocap.camera.bundle import (
    Wand,
    bundle_adjust,
    predicted_length_sd,
    spread_frames,
    usable_frames,
)
from mocap.camera.calibration import calibrate_cameras
from mocap.core.errors import MocapValueError, MocapWarning
from mocap.synth import make_session

pytest.importorskip("cv2")

MILD, STRONG = -0.1, 0.5


def _true_cameras(session):
    return session.cameras.camera_set()


def _cube_calibration(session):
    return calibrate_cameras(session.object_points_m, session.calib_uv_px, camera_names=session.cameras.names,
                             marker_names=session.object_names, leave_one_out=False).cameras


def _rms_mm(cams, trial):
    X = cams.triangulate(trial.uv_px).points_m
    return 1e3 * np.sqrt(np.nanmean(np.sum((X - trial.tool.positions_m[:, :2]) ** 2, axis=-1)))


def _shape_rms_mm(cams, trial):
    """RMS error after the best similarity onto the truth (Umeyama): the error the lab frame does not explain."""
    X = cams.triangulate(trial.uv_px).points_m.reshape(-1, 3)
    Y = trial.tool.positions_m[:, :2].reshape(-1, 3)
    ok = np.isfinite(X).all(axis=1)
    X, Y = X[ok], Y[ok]
    mx, my = X.mean(axis=0), Y.mean(axis=0)
    U, S, Vt = np.linalg.svd((Y - my).T @ (X - mx))
    D = np.diag([1.0, 1.0, np.sign(np.linalg.det(U @ Vt))])
    R = U @ D @ Vt
    s = np.trace(np.diag(S) @ D) / np.sum((X - mx) ** 2)
    Z = s * (X - mx) @ R.T + my
    return 1e3 * np.sqrt(np.mean(np.sum((Z - Y) ** 2, axis=1)))


def _length_sd_mm(cams, trial):
    X = cams.triangulate(trial.uv_px).points_m
    return 1e3 * np.nanstd(np.linalg.norm(X[:, 1] - X[:, 0], axis=-1))


# ------------------------------------------------------------------ pure helpers

def test_usable_frames_need_two_cameras_seeing_both_markers():
    uv = np.zeros((3, 4, 2, 2))
    uv[1:, 0] = np.nan                      # frame 0: one camera
    uv[0, 1, 0] = np.nan                    # frame 1: cam0 misses T1, cams 1-2 see both
    uv[:, 2, 1] = np.nan                    # frame 2: nobody sees T2
    np.testing.assert_array_equal(usable_frames(uv), [False, True, False, True])


def test_spread_frames_reach_the_ends_and_do_not_repeat():
    x = np.linspace(0.0, 1.0, 101)
    pts = np.column_stack([x, np.zeros((101, 5))])
    pick = spread_frames(pts, 5)
    assert len(set(pick)) == 5
    np.testing.assert_allclose(np.sort(x[pick]), [0.0, 0.25, 0.5, 0.75, 1.0])


def test_predicted_length_spread_matches_monte_carlo():
    s = make_session(seed=4, duration_s=8.0, n_short_windows=1, n_long_windows=1, pixel_noise_px=0.0)
    cams = _true_cameras(s)
    trial = s.trials[0]
    X = trial.tool.positions_m[:, :2]
    rng = np.random.default_rng(0)
    sigma = 0.5
    noisy = trial.uv_true_px + rng.normal(0.0, sigma, trial.uv_true_px.shape)
    noisy[~trial.visible] = np.nan
    Xh = cams.triangulate(noisy).points_m
    measured = np.nanstd(np.linalg.norm(Xh[:, 1] - Xh[:, 0], axis=-1))
    predicted = predicted_length_sd(cams, X, noisy, sigma)
    assert predicted == pytest.approx(measured, rel=0.08)


# ------------------------------------------------------------------ bad inputs

@pytest.fixture(scope="module")
def small_session():
    return make_session(seed=2, duration_s=8.0, n_short_windows=1, n_long_windows=1)


def test_too_few_frames_with_two_cameras_is_an_error_naming_the_trial(small_session):
    s = small_session
    uv = np.array(s.trials[0].uv_px)
    uv[1:, 30:] = np.nan                    # after frame 30 only cam1 sees anything
    with pytest.raises(MocapValueError, match=r"wand trial 'trial_x'.*only \d+ frames where two or more"):
        bundle_adjust(_cube_calibration(s), s.object_points_m, s.calib_uv_px, [Wand("trial_x", uv)])


def test_a_wand_distance_that_disagrees_with_the_data_is_refused(small_session):
    s = small_session
    with pytest.raises(MocapValueError, match=r"wand trial 'trial_x': marker distance 0.16 m disagrees .*\+6"):
        bundle_adjust(_cube_calibration(s), s.object_points_m, s.calib_uv_px,
                      [Wand("trial_x", s.trials[0].uv_px, 0.16)])


def test_wrong_observation_shape_names_the_trial(small_session):
    s = small_session
    with pytest.raises(MocapValueError, match="wand trial 'trial_x'"):
        bundle_adjust(_cube_calibration(s), s.object_points_m, s.calib_uv_px,
                      [Wand("trial_x", s.trials[0].uv_px[:3])])


def test_unknown_model_and_terms_are_refused(small_session):
    s = small_session
    cams = _cube_calibration(s)
    with pytest.raises(MocapValueError, match="camera model"):
        bundle_adjust(cams, s.object_points_m, s.calib_uv_px, [Wand("t", s.trials[0].uv_px)], model="fisheye")
    with pytest.raises(MocapValueError, match="distortion terms"):
        bundle_adjust(cams, s.object_points_m, s.calib_uv_px, [Wand("t", s.trials[0].uv_px)], model="brown",
                      distortion_terms=("k7",))


# ------------------------------------------------------------------ accuracy

@pytest.fixture(scope="module")
def sessions():
    return {k1: make_session(seed=1, duration_s=20.0, distortion_k1=k1) for k1 in (0.0, MILD, STRONG)}


@pytest.mark.slow
@pytest.mark.parametrize("k1, model", [(0.0, "dlt"), (MILD, "dlt"), (0.0, "brown"), (MILD, "brown"),
                                       (STRONG, "brown")])
def test_wand_refinement_approaches_the_true_cameras(sessions, k1, model):
    s = sessions[k1]
    trial = s.trials[0]
    cube = _cube_calibration(s)
    true = _true_cameras(s)
    res = bundle_adjust(cube, s.object_points_m, s.calib_uv_px, [Wand("trial_01", trial.uv_px)], model=model)
    e_cube, e_wand, e_true = _rms_mm(cube, trial), _rms_mm(res.cameras, trial), _rms_mm(true, trial)
    # Never worse than the cube-only DLT; the 1.05 x on this session.
    assert e_wand <= e_cube
    assert e_wand <= 1.05 * e_true
    # Up to the lab frame (which only the cube's 8 noisy corners fix), the cameras are the true ones.
    assert _shape_rms_mm(res.cameras, trial) <= 1.01 * _shape_rms_mm(true, trial)
    # The wand distance comes out right and its spread is what the pixel noise predicts.
    w = res.wands[0]
    assert w.distance_estimated and w.distance_m == pytest.approx(0.15, rel=2e-3)
    assert _length_sd_mm(res.cameras, trial) <= 1.02 * _length_sd_mm(true, trial)
    assert w.length_sd_after_m == pytest.approx(w.length_sd_predicted_m, rel=0.1)
    assert res.sigma_px == pytest.approx(0.5, rel=0.1)
    assert res.cameras.models == ((model,) * 4)
    # The model fits: the control points agree with the wand's pixel noise, nothing is rejected.
    assert "rejected" not in res.extra and res.extra["cube_check"]["p_value"] > 0.01


@pytest.mark.slow
def test_strong_distortion_needs_the_brown_model(sessions):
    # The DLT cannot model the lens: refined on the wand it fits the middle of the images
    # (shape error near the truth) but the distorted cube corners still misplace the lab frame.
    s = sessions[STRONG]
    trial = s.trials[0]
    cube = _cube_calibration(s)
    true = _true_cameras(s)
    wand = [Wand("trial_01", trial.uv_px)]
    forced = bundle_adjust(cube, s.object_points_m, s.calib_uv_px, wand, model="dlt",
                           keep_cube_if_inconsistent=False)
    assert _shape_rms_mm(forced.cameras, trial) <= 1.03 * _shape_rms_mm(true, trial)
    assert _rms_mm(forced.cameras, trial) > 1.5 * _rms_mm(true, trial)
    # The data show it: the cube corners disagree with the wand far beyond the pixel noise, so by
    # default the refinement is dropped, with a warning that names the Brown model.
    assert forced.extra["cube_check"]["p_value"] < 1e-6
    with pytest.warns(MocapWarning, match="--model brown"):
        dlt = bundle_adjust(cube, s.object_points_m, s.calib_uv_px, wand, model="dlt")
    assert "cube-only" in dlt.extra["rejected"]
    np.testing.assert_array_equal(dlt.cameras.dlt, cube.dlt)
    assert _rms_mm(dlt.cameras, trial) <= _rms_mm(cube, trial)
    assert dlt.wands[0].length_sd_after_m == dlt.wands[0].length_sd_before_m
    brown = bundle_adjust(cube, s.object_points_m, s.calib_uv_px, wand, model="brown")
    assert "rejected" not in brown.extra and brown.extra["cube_check"]["p_value"] > 0.01


@pytest.mark.slow
@pytest.mark.parametrize("seed", [2, 3])
def test_a_cube_digitised_in_several_frames_fixes_the_lab_frame(seed):
    # Seeds 2 and 3: one digitised frame of the cube misplaces the lab frame by ~0.85 mm even for
    # the true cameras (the Cramér-Rao spread is ~0.6 mm), beyond the 1.05 x target. Ten frames
    # of the static cube, each weighted as the mean it is, bring it within.
    s = make_session(seed=seed, duration_s=20.0, calib_frames=10)
    one = make_session(seed=seed, duration_s=1.0)
    np.testing.assert_array_equal(s.calib_uv_frames_px[:, 0], one.calib_uv_px)
    np.testing.assert_allclose(s.calib_uv_px, s.calib_uv_frames_px.mean(axis=1))
    trial = s.trials[0]
    cube = _cube_calibration(s)
    n = np.full(s.calib_uv_px.shape[:2], 10)
    for model in ("dlt", "brown"):
        res = bundle_adjust(cube, s.object_points_m, s.calib_uv_px, [Wand("trial_01", trial.uv_px)], model=model,
                            object_frames=n)
        assert _rms_mm(res.cameras, trial) <= 1.05 * _rms_mm(_true_cameras(s), trial)
        assert "rejected" not in res.extra
        if model == "dlt":      # without distortion the 10-frame cube alone is within 1-5 % of the truth too
            assert _rms_mm(res.cameras, trial) <= 1.005 * _rms_mm(cube, trial)


@pytest.mark.slow
def test_mislabelled_points_and_a_known_distance(sessions):
    s = sessions[0.0]
    trial = s.trials[0]
    uv = np.array(trial.uv_px)
    rng = np.random.default_rng(1)
    swap = rng.random(uv.shape[1]) < 0.05                 # 5 % of frames: cam2 swaps T1 and T2
    uv[1, swap] = uv[1, swap][:, ::-1]
    cube = _cube_calibration(s)
    res = bundle_adjust(cube, s.object_points_m, s.calib_uv_px, [Wand("trial_01", uv, 0.15)], max_frames=300)
    assert _rms_mm(res.cameras, trial) <= 1.05 * _rms_mm(_true_cameras(s), trial)
    assert not res.wands[0].distance_estimated and res.wands[0].distance_m == 0.15
