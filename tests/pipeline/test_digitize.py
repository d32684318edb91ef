"""From rendered videos to points2d.csv (mocap.digitize, mocap.io.video), compared with the truth."""

import json
import warnings
from pathlib import Path

import numpy as np
import pytest

from mocap.camera.cameraset import CameraSet
from mocap.pipeline.digitize import digitize_calibration, digitize_trial
from mocap.camera.dlt import camera_center, project, solve_dlt
from mocap.core.errors import InputFileError, MocapValueError, MocapWarning
from mocap.io.calibration import default_object_path, read_object, write_calibration_json
from mocap.io.points2d import read_points2d
from mocap.io.video import check_videos, open_video, write_image_sequence, write_video
from mocap.video.render import render_frames, render_video_array
from mocap.camera.triangulate import triangulate_dlt
from helpers import pivot_tool, small_cameras

SIZE = (320, 256)
NAMES = ("cam1", "cam2", "cam3", "cam4")
TOML = """rate_hz = 100
[tool]
markers = ["T1", "T2"]
marker_spacing_m = 0.15
[video]
files = {{ {files} }}
{extra}
"""


def _files(ext=".avi", names=NAMES):
    return ", ".join(f'{c} = "video/{c}{ext}"' for c in names)


def make_session(root, *, T=100, codec="FFV1", ext=".avi", extra_toml="", visible=None, extra_blob=None):
    """calib/calibration.json + trial_01 with rendered videos; returns (dlt, truth uv (C, T, 2, 2), visible)."""
    dlt = small_cameras()
    write_calibration_json(root / "calib" / "calibration.json", CameraSet(NAMES, dlt).to_dict())
    uv = project(dlt, pivot_tool(T))
    if visible is None:
        visible = np.ones((4, T, 2), bool)
        visible[0, 30:45, 0] = False
        visible[2, 60:70, 1] = False
        visible[:, 80:83, :] = False                    # frames with no marker at all
    trial = root / "trial_01"
    for c in range(4):
        draw = uv[c]
        vis = visible[c]
        if extra_blob is not None and c in extra_blob:   # a third bright spot, one camera only
            draw = np.concatenate([uv[c], extra_blob[c][:, None, :]], axis=1)
            vis = np.concatenate([vis, np.ones((T, 1), bool)], axis=1)
        frames = render_frames(draw, size=SIZE, radius_px=3.0, visible=vis, reflection=[[40, 40, 4]], rng=c)
        write_video(trial / "video" / f"{NAMES[c]}{ext}", frames, fps=100, codec=codec)
    (trial / "trial.toml").write_text(TOML.format(files=_files(ext), extra=extra_toml))
    return dlt, uv, visible


@pytest.fixture(scope="module")
def digitized(tmp_path_factory):
    root = tmp_path_factory.mktemp("session")
    dlt, uv, visible = make_session(root, extra_toml="reflection_mask = true")
    calls = []
    with warnings.catch_warnings():
        warnings.simplefilter("error", MocapWarning)
        obs, report = digitize_trial(root / "trial_01", progress=lambda a, b: calls.append((a, b)),
                                     return_report=True)
    return root, dlt, uv, visible, obs, report, calls


@pytest.mark.slow
def test_centroids_labels_and_3d_match_the_truth(digitized):
    root, dlt, uv, visible, obs, report, calls = digitized
    assert obs.cameras == NAMES and obs.markers == ("T1", "T2") and obs.uv.shape == (4, 100, 2, 2)
    seen = obs.seen
    # Labels: every true sighting is found, under its own name, and nothing else.
    assert np.array_equal(seen, visible)
    err = np.linalg.norm(obs.uv - uv, axis=-1)[seen]
    assert np.median(err) < 0.03 and err.max() < 0.1            # px
    # 3D from video vs 3D from the true 2D points of the same sightings.
    x_video = triangulate_dlt(dlt, obs.uv).points_m
    x_true = triangulate_dlt(dlt, np.where(visible[..., None], uv, np.nan)).points_m
    d = np.linalg.norm(x_video - x_true, axis=-1)
    ok = np.isfinite(d)
    assert ok.sum() > 180
    assert np.median(d[ok]) < 1e-4 and d[ok].max() < 5e-4     # m
    # Frames without any marker are missing, not an error.
    assert not seen[:, 80:83].any()


@pytest.mark.slow
def test_outputs_written(digitized):
    root, dlt, uv, visible, obs, report, calls = digitized
    trial = root / "trial_01"
    back = read_points2d(trial / "points2d.csv", require_frame=True)
    assert back.cameras == NAMES and back.markers == ("T1", "T2")
    np.testing.assert_allclose(back.uv, obs.uv, atol=1e-4, equal_nan=True)
    rep = json.loads((trial / "out" / "digitize.json").read_text())
    assert rep["labelling"]["marker_spacing_m"] == pytest.approx(0.15, abs=1e-3)
    assert rep["cameras"]["cam1"]["masked_reflection_px"] > 0       # the static reflection
    assert rep["cameras"]["cam1"]["frames_without_blobs"] == 3
    for c in NAMES:
        ov = open_video(trial / "out" / "overlay" / f"{c}.avi")
        assert ov.n_frames == 100 and ov.info.size == SIZE
    assert calls[-1][0] == calls[-1][1] == 2 * 4 * 100              # detection + overlay passes
    assert all(a <= b for a, b in calls)
    # No truth beside this trial: the found share is over every camera x frame x marker
    # slot, occluded ones included, and the file says so.
    assert rep["sightings"] == {"found": int(visible.sum()), "slots": 4 * 100 * 2, "denominator": "slots",
                                "found_share": visible.sum() / 800, "visibility_from": None}
    assert not [p for p in (trial / "out").iterdir() if p.name.startswith(".staging")]


@pytest.mark.slow
def test_more_blobs_than_markers_and_image_folders(tmp_path):
    T = 40
    extra = {1: np.stack([np.linspace(40, 280, T), np.full(T, 200.0)], -1)}   # seen by cam2 only
    dlt, uv, visible = make_session(tmp_path, T=T, codec="png", ext="", extra_blob=extra,
                                    extra_toml='overlay = "png"')
    obs, report = digitize_trial(tmp_path / "trial_01", return_report=True)
    assert np.array_equal(obs.seen, visible)
    err = np.linalg.norm(obs.uv - uv, axis=-1)[obs.seen]
    assert err.max() < 0.1
    assert report["cameras"]["cam2"]["frames_with_more_blobs_than_markers"] == T
    assert report["labelling"]["dropped_tracks"] >= 1
    assert len(list((tmp_path / "trial_01" / "out" / "overlay" / "cam1").glob("*.png"))) == T


@pytest.mark.slow
def test_seed_from_trial_toml_reverses_the_rule(tmp_path):
    T = 30
    dlt = small_cameras()
    uv = project(dlt, pivot_tool(T))
    seed = f'[video.seed]\nframe = 0\ncam1 = {{ T1 = [{uv[0, 0, 1, 0]:.2f}, {uv[0, 0, 1, 1]:.2f}] }}'
    make_session(tmp_path, T=T, codec="GREY", extra_toml=seed, visible=np.ones((4, T, 2), bool))
    obs = digitize_trial(tmp_path / "trial_01", overlay=False)
    err = np.linalg.norm(obs.uv[:, :, ::-1] - uv, axis=-1)          # names swapped by the seed
    assert err.max() < 0.1


# ------------------------------------------------------------------ outputs: never unasked, all or nothing

def test_existing_points2d_is_refused_without_overwrite(tmp_path):
    """points2d.csv is the trial's input: digitize refuses to replace it unless --overwrite,
    before any video is decoded (here there are none), in one line naming the file."""
    from helpers import invoke

    write_calibration_json(tmp_path / "calib" / "calibration.json", CameraSet(NAMES, small_cameras()).to_dict())
    trial = tmp_path / "trial_01"
    trial.mkdir()
    (trial / "trial.toml").write_text(TOML.format(files=_files(), extra=""))
    mine = "frame,camera,marker,u_px,v_px\n0,cam1,T1,1.0,2.0\n"
    (trial / "points2d.csv").write_text(mine)
    with pytest.raises(InputFileError, match=r"points2d\.csv.*exists.*--overwrite"):
        digitize_trial(trial)
    r = invoke(["digitize", trial])
    lines = [ln for ln in r.stderr.splitlines() if ln.strip()]
    assert r.exit_code == 2 and len(lines) == 1 and "points2d.csv" in lines[0] and "--overwrite" in lines[0]
    assert (trial / "points2d.csv").read_text() == mine
    # With --overwrite it goes on (and fails on the first missing video).
    r = invoke(["digitize", trial, "--overwrite"])
    assert r.exit_code == 2 and "cam1.avi" in r.stderr and (trial / "points2d.csv").read_text() == mine
    calib = tmp_path / "calib"
    (calib / "points2d.csv").write_text(mine)
    r = invoke(["digitize", calib, "--calibration"])
    assert r.exit_code == 2 and "--overwrite" in r.stderr and (calib / "points2d.csv").read_text() == mine


@pytest.mark.slow
def test_interrupted_digitize_leaves_the_previous_outputs_whole(tmp_path, monkeypatch):
    """A digitisation that fails while writing its overlays (the slow part) publishes
    nothing: the previous points2d.csv, digitize.json and every previous overlay stay (the
    same files, not rewritten), and no staging folder or temporary file is left."""
    import mocap.io.video as video_io

    make_session(tmp_path, T=30, codec="GREY")
    trial = tmp_path / "trial_01"
    digitize_trial(trial, workers=1)
    out = trial / "out"
    before = {p: (p.stat().st_ino, p.stat().st_mtime_ns, p.read_bytes())
              for p in [trial / "points2d.csv", out / "digitize.json", *sorted((out / "overlay").iterdir())]}
    assert len(before) == 2 + 4
    real = video_io.write_video

    def failing(path, frames, **kw):
        if Path(path).name == "cam3.avi":              # cam1 and cam2 are written first (one worker)
            raise OSError(28, "No space left on device", str(path))
        return real(path, frames, **kw)

    monkeypatch.setattr(video_io, "write_video", failing)
    with pytest.raises(OSError):
        digitize_trial(trial, workers=1, overwrite=True)
    after = {p: (p.stat().st_ino, p.stat().st_mtime_ns, p.read_bytes()) for p in before}
    assert after == before
    assert sorted(p.name for p in (out / "overlay").iterdir()) == [f"{c}.avi" for c in NAMES]
    assert sorted(p.name for p in out.iterdir()) == ["digitize.json", "overlay"]
    assert not [p for p in trial.iterdir() if p.name.startswith(".")]
    # A digitisation without overlays removes the earlier ones: they showed other detections.
    monkeypatch.setattr(video_io, "write_video", real)
    digitize_trial(trial, overlay=False, overwrite=True)
    assert sorted(p.name for p in out.iterdir()) == ["digitize.json"]
    assert (trial / "points2d.csv").stat().st_ino != before[trial / "points2d.csv"][0]


# ------------------------------------------------------------------ bad input

def _tiny(path, n=5, size=(64, 48), fps=100, codec="FFV1"):
    frames = render_video_array(np.full((n, 1, 2), 30.0), size=size, rng=0)
    write_video(path, frames, fps=fps, codec=codec)


@pytest.mark.slow
def test_missing_unreadable_and_mismatched_videos(tmp_path):
    dlt = small_cameras()
    write_calibration_json(tmp_path / "calib" / "calibration.json", CameraSet(NAMES, dlt).to_dict())
    trial = tmp_path / "trial_01"
    (trial / "video").mkdir(parents=True)
    (trial / "trial.toml").write_text(TOML.format(files=_files(), extra=""))
    with pytest.raises(InputFileError, match=r"cam1\.avi.*video not found"):
        digitize_trial(trial)
    for c in NAMES:
        _tiny(trial / "video" / f"{c}.avi")
    (trial / "video" / "cam2.avi").write_bytes(b"not a video at all")
    with pytest.raises(InputFileError, match=r"cam2\.avi.*(cannot be opened|no frame)"):
        digitize_trial(trial)
    _tiny(trial / "video" / "cam2.avi", n=7)
    with pytest.raises(InputFileError, match=r"cam2\.avi.*7 frames.*cam1.*5"):
        digitize_trial(trial)
    _tiny(trial / "video" / "cam2.avi", fps=50)
    with pytest.raises(InputFileError, match=r"cam2\.avi.*50 fps.*cam1.*100 fps"):
        digitize_trial(trial)
    # A consistent but different rate from rate_hz only warns.
    for c in NAMES:
        _tiny(trial / "video" / f"{c}.avi", fps=50)
    with pytest.warns(MocapWarning, match="rate_hz"), pytest.raises(MocapValueError, match="no marker"):
        digitize_trial(trial, overlay=False)
    assert not (trial / "points2d.csv").exists()


@pytest.mark.slow
def test_bad_trial_toml(tmp_path):
    dlt = small_cameras()
    write_calibration_json(tmp_path / "calib" / "calibration.json", CameraSet(NAMES, dlt).to_dict())
    trial = tmp_path / "trial_01"
    trial.mkdir()
    (trial / "trial.toml").write_text("rate_hz = 100\n")
    with pytest.raises(InputFileError, match="no \\[video\\] table"):
        digitize_trial(trial)
    (trial / "trial.toml").write_text('[video]\nfiles = { cam9 = "v.avi", cam1 = "w.avi" }\n')
    with pytest.raises(InputFileError, match="cam9.*not in the calibration"):
        digitize_trial(trial)
    (trial / "trial.toml").write_text('[video]\nfiles = { cam1 = "v.avi" }\n')
    with pytest.raises(InputFileError, match="at least two cameras"):
        digitize_trial(trial)
    (trial / "trial.toml").write_text('[video]\nfiles = { cam1 = "v.avi", cam2 = "w.avi" }\nthreshold = "bright"\n')
    with pytest.raises(InputFileError, match="video.threshold"):
        digitize_trial(trial)


# ------------------------------------------------------------------ video I/O

@pytest.mark.slow
def test_video_round_trips_and_atomic_writes(tmp_path):
    frames = render_video_array(np.array([[[20.0, 20.0]]] * 4), size=(48, 40), rng=0)
    for name, codec in [("a.avi", "FFV1"), ("b.mkv", None), ("c.avi", "GREY")]:
        write_video(tmp_path / name, frames, fps=25, codec=codec)
        r = open_video(tmp_path / name)
        assert (r.n_frames, r.info.fps, r.info.size) == (4, 25.0, (48, 40))
        assert np.array_equal(np.stack(list(r)), frames)             # lossless
    write_image_sequence(tmp_path / "seq", list(frames.astype(np.uint16) * 257))
    r = open_video(tmp_path / "seq")
    got = np.stack(list(r))
    assert got.dtype == np.uint16 and np.array_equal(got, frames.astype(np.uint16) * 257)
    assert r.info.fps is None and len(r.sample(2)) == 2

    def broken():
        yield frames[0]
        raise RuntimeError("camera unplugged")

    with pytest.raises(RuntimeError):
        write_video(tmp_path / "d.avi", broken(), fps=25)
    with pytest.raises(RuntimeError):
        write_image_sequence(tmp_path / "seq2", broken())
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a.avi", "b.mkv", "c.avi", "seq"]
    with pytest.raises(MocapValueError, match="no frames"):
        write_video(tmp_path / "e.avi", [], fps=25)
    with pytest.raises(MocapValueError, match="four-character"):
        write_video(tmp_path / "e.avi", frames, fps=25, codec="FFV1X")
    with pytest.raises(InputFileError, match="no image files"):
        open_video(tmp_path)
    with pytest.raises(InputFileError, match="no videos given"):
        check_videos({})


# ------------------------------------------------------------------ calibration

@pytest.mark.slow
def test_digitize_calibration_images_of_the_cube(tmp_path):
    names, X = read_object(default_object_path())
    dlt = small_cameras(focal=450.0, target=(0.5, 0.5, 0.5))
    calib = tmp_path / "calib"
    uv = project(dlt, X)                                          # (C, 8, 2)
    dist = np.linalg.norm(X[None] - camera_center(dlt)[:, None], axis=-1)     # (C, 8) m
    radius = 2.5 * dist.mean() / dist                                         # nearer corners look bigger
    for c, cam in enumerate(NAMES):
        frames = render_video_array(uv[c][None].repeat(5, axis=0), size=SIZE, radius_px=radius[c], rng=c)
        write_video(calib / "video" / f"{cam}.avi", frames, fps=25)
    seed = {cam: {"P1": tuple(uv[c, 0] + 2.0)} for c, cam in enumerate(NAMES)}
    obs = digitize_calibration(calib, seed=seed)
    assert obs.cameras == NAMES and obs.markers == names
    assert np.abs(obs.uv[:, 0] - uv).max() < 0.1
    assert (calib / "points2d.csv").is_file() and (calib / "overlay" / "cam1.png").is_file()
    sol = solve_dlt(X, obs.uv[0, 0])
    assert sol.rms_px < 0.1
    # With the previous calibration instead of a seed.
    obs2 = digitize_calibration(calib, initial_calibration=CameraSet(NAMES, dlt), output=False)
    np.testing.assert_allclose(obs2.uv, obs.uv)
    with pytest.raises(MocapValueError, match="cam1.*seed one point"):
        digitize_calibration(calib, output=False)
