"""Review of issue 25's wand-only calibration: the wand score's definition, and errors naming the right file."""

from __future__ import annotations

import warnings

import numpy as np
import pytest

from mocap.camera.wand_init import parse_axes, wand_only_calibrate
from mocap.core.errors import InputFileError, MocapWarning
from mocap.synth import make_session
from mocap.synth.wand import make_wand_calibration, write_wand_calibration


@pytest.fixture(scope="module")
def small():
    s = make_session(seed=4, duration_s=1.0)
    w = make_wand_calibration(s.cameras, seed=4, n_frames=60)
    return s, w


def test_wand_score_is_easywands_sample_sd_over_mean(small):
    """easyWand: ``std(wandLen)/mean(wandLen)*100`` with MATLAB's std, the sample SD (N - 1)."""
    s, w = small
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", MocapWarning)
        r = wand_only_calibrate(w.uv_px, [w.image_size_px] * s.cameras.n_cameras, w.length_m,
                                axis_uv=w.axis_uv_px.mean(axis=1), axes=parse_axes(w.axes), model="dlt",
                                distortion_terms=())
    L = r.lengths_m[np.isfinite(r.lengths_m)]
    n = len(L)
    sample_sd = np.sqrt(np.sum((L - L.sum() / n) ** 2) / (n - 1))
    assert n >= 40
    assert r.wand_score == pytest.approx(100.0 * sample_sd / L.mean(), rel=1e-12)
    assert r.extra["length_sd_m"] == pytest.approx(sample_sd, rel=1e-12)
    if not len(r.dropped_frames):
        assert r.extra["wand_score_all_frames"] == pytest.approx(r.wand_score, rel=1e-12)


def test_axis_point_seen_by_one_camera_names_the_axis_file(small, tmp_path):
    from mocap.pipeline.steps_camera import wand_only_calibrate_folder

    _, w = small
    write_wand_calibration(w, tmp_path)
    ax = tmp_path / "axis_xypts.csv"
    lines = ax.read_text().splitlines()
    header = lines[0].split(",")
    keep = {"pt2_cam1_X", "pt2_cam1_Y"}                 # the +x point seen by camera 1 only
    rows = []
    for line in lines[1:]:
        cells = line.split(",")
        rows.append(",".join("NaN" if h.startswith("pt2_") and h not in keep else c for h, c in zip(header, cells)))
    ax.write_text("\n".join([lines[0]] + rows) + "\n")
    with pytest.raises(InputFileError) as exc:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", MocapWarning)
            wand_only_calibrate_folder(tmp_path, model="dlt", distortion_terms=())
    msg = str(exc.value)
    assert "axis_xypts.csv" in msg and "wand_xypts.csv" not in msg and "\n" not in msg
    assert "pt2" in msg


@pytest.fixture(scope="module")
def folder500(tmp_path_factory):
    s = make_session(seed=5, duration_s=1.0)
    w = make_wand_calibration(s.cameras, seed=5, n_frames=450)
    out = tmp_path_factory.mktemp("wand450")
    write_wand_calibration(w, out)
    return out


def test_cli_wand_frames_given_is_used_on_a_wand_only_folder(folder500, tmp_path):
    """--wand-frames 400 was taken for "not given" (the --wand default) and replaced by 2000."""
    import json

    from helpers import invoke

    out = tmp_path / "calibration.json"
    res = invoke(["calibrate", folder500, "--model", "dlt", "--wand-frames", 400, "--output", out])
    assert res.exit_code == 0, res.output
    w = json.loads(out.read_text())["wand_only"]
    assert w["n_frames_usable"] > 400 and w["n_frames_adjusted"] == 400


@pytest.mark.parametrize("n", [0, -5, 19])
def test_cli_too_few_wand_frames_is_refused(folder500, tmp_path, n):
    from helpers import invoke

    res = invoke(["calibrate", folder500, "--model", "dlt", "--wand-frames", n, "--output", tmp_path / "c.json"])
    assert res.exit_code == 2 and "--wand-frames" in res.output
    assert not (tmp_path / "c.json").exists()


def test_cli_image_height_on_a_wand_only_folder_is_not_silently_ignored(folder500, tmp_path):
    """--image-height flips a cube folder's xypts; on a wand-only folder it was dropped without a word
    (the pixels then read upper-left), so lower-left wand files calibrated mirrored."""
    from helpers import invoke

    res = invoke(["calibrate", folder500, "--model", "dlt", "--image-height", 1024, "--output", tmp_path / "c.json"])
    assert res.exit_code == 2 and "image_height_px" in res.output and "calib.toml" in res.output
    assert not (tmp_path / "c.json").exists()


def test_dlt_with_a_distorting_profile_names_the_profile(small, tmp_path):
    from mocap.pipeline.steps_camera import wand_only_calibrate_folder

    _, w = small
    write_wand_calibration(w, tmp_path)
    lines = [f"{c} 1500 1280 1024 640 512 1 -0.1 0 0 0 0" for c in range(1, 5)]
    (tmp_path / "lab_profile.txt").write_text("\n".join(lines) + "\n")
    toml = (tmp_path / "calib.toml").read_text().replace("[cameras]", "[cameras]\ncamera_profile = \"lab_profile.txt\"")
    (tmp_path / "calib.toml").write_text(toml)
    with pytest.raises(InputFileError) as exc:
        wand_only_calibrate_folder(tmp_path, model="dlt", distortion_terms=())
    assert "lab_profile.txt" in str(exc.value) and "wand_xypts.csv" not in str(exc.value)


def test_wand_score_matches_a_monte_carlo_of_the_pixel_noise():
    """The score's expected value without predicted_length_sd: the true ends projected by the true
    cameras, re-noised (the generator's 0.5 px) 30 times, triangulated by the true cameras with the
    generator's visibility; the SD of those lengths over the mean. 300 frames: the score's own
    standard error is about 1/sqrt(2 * 300) = 4 %."""
    s = make_session(seed=6, duration_s=1.0)
    w = make_wand_calibration(s.cameras, seed=6, n_frames=300)
    c = s.cameras
    tc = c.camera_set()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", MocapWarning)
        r = wand_only_calibrate(w.uv_px, [w.image_size_px] * c.n_cameras, w.length_m,
                                axis_uv=w.axis_uv_px.mean(axis=1), axes=parse_axes(w.axes), model="dlt",
                                distortion_terms=())
    kept = np.isfinite(r.lengths_m)
    clean = tc.project(w.ends_m[kept].reshape(-1, 3)).reshape(c.n_cameras, kept.sum(), 2, 2)
    visible = np.isfinite(w.uv_px[:, kept])
    rng = np.random.default_rng(0)
    L = []
    for _ in range(30):
        uv = np.where(visible, clean + rng.normal(0.0, w.pixel_noise_px, clean.shape), np.nan)
        X = tc.triangulate(uv).points_m
        L.append(np.linalg.norm(X[:, 1] - X[:, 0], axis=-1))
    L = np.concatenate(L)
    L = L[np.isfinite(L)]
    mc_score = 100.0 * np.std(L, ddof=1) / np.mean(L)
    assert r.wand_score == pytest.approx(mc_score, rel=0.15)
    assert r.wand_score_predicted == pytest.approx(mc_score, rel=0.10)


def test_lower_left_wand_folder_exports_and_reads_back_lower_left(small, tmp_path):
    """A wand-only folder as easyWand has it (xypts and profile lower-left, [dltdv] image_height_px):
    the --dltdv-out coefficients and profile come out lower-left too, and a lower-left trial read back
    with them gives the 3D of calibration.json's cameras on the same (upper-left) pixels."""
    import pandas as pd

    from mocap.pipeline.steps_camera import triangulate_trial, wand_only_calibrate_folder

    s, w = small
    W, H = w.image_size_px
    calib = tmp_path / "calib"
    write_wand_calibration(w, calib)
    for name in ("wand_xypts.csv", "axis_xypts.csv"):          # to DLTdv7 / easyWand's lower-left pixels
        df = pd.read_csv(calib / name)
        ys = [c for c in df.columns if c.endswith("_Y")]
        df[ys] = H - df[ys]
        df.to_csv(calib / name, index=False, float_format="%.17g", na_rep="NaN")
    c = s.cameras
    lines = [" ".join(repr(float(v)) for v in (i + 1, K[0, 0], W, H, K[0, 2], H - K[1, 2], K[1, 1] / K[0, 0], c.k1, c.k2,
                                                0, 0, 0)) for i, K in enumerate(np.asarray(c.K))]
    (calib / "lab_profile.txt").write_text("\n".join(lines) + "\n")
    toml = (calib / "calib.toml").read_text().replace("[cameras]\nimage_size_px", "[cameras]\ncamera_profile = "
                                                      "\"lab_profile.txt\"\n#image_size_px")
    (calib / "calib.toml").write_text(toml + f"\n[dltdv]\nimage_height_px = {H}\n")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", MocapWarning)
        r, _, _, _ = wand_only_calibrate_folder(calib, model="brown", distortion_terms=(), dltdv_out=calib / "coefs.csv")
    written = [[float(v) for v in ln.split()] for ln in (calib / "coefs_profile.txt").read_text().splitlines()]
    for cam, vals in zip(r.cameras.lenses, written):            # the profile is lower-left, as it was read
        assert vals[5] == pytest.approx(H - cam.K[1, 2], abs=1e-9) and vals[9] == pytest.approx(-cam.dist[2])
    # a lower-left trial: the wand's ends as two markers
    trial = tmp_path / "trial"
    trial.mkdir()
    cols, data = [], []
    for m in range(2):
        for k in range(c.n_cameras):
            cols += [f"pt{m + 1}_cam{k + 1}_X", f"pt{m + 1}_cam{k + 1}_Y"]
            data += [w.uv_px[k, :, m, 0], H - w.uv_px[k, :, m, 1]]
    pd.DataFrame(np.array(data).T, columns=cols).to_csv(trial / "xypts.csv", index=False, float_format="%.17g",
                                                        na_rep="NaN")
    (trial / "trial.toml").write_text(f'calibration = "{calib / "coefs.csv"}"\n[tool]\nmarkers = ["T1", "T2"]\n'
                                      f'[dltdv]\nmarkers = ["T1", "T2"]\ncamera_profile = "{calib / "coefs_profile.txt"}"\n'
                                      f"image_height_px = {H}\n")
    back, _ = triangulate_trial(trial, weighting="none", write=False, uncertainty=False)
    direct = r.cameras.triangulate(w.uv_px, weighting="none").points_m
    ok = np.isfinite(direct).all(axis=-1)
    assert ok.mean() > 0.5 and np.abs(back.points_m - direct)[ok].max() < 1e-6
