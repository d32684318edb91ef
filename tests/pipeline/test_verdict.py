"""The trial's verdict (docs/formats.md, "The verdict"): each rule of mocap.pipeline.verdict
caught on a synthetic session with the fault it is there for, and no false alarm on clean
sessions.

The faults are made from first principles, not with the code under test: the synthetic
session's true 3D markers are changed (a shaft that stretches, a trocar that moves) and
projected with the true cameras' DLT (truth/cameras.json) plus 0.5 px of Gaussian noise,
or its calibration clicks are relabelled (a wrong seed click of `mocap digitize
--calibration`: cam1's cube corners turned by a 90° rotation of the cube, or two corners
swapped) and the session calibrated again.
"""

from __future__ import annotations

import csv
import json
import shutil
from pathlib import Path

import numpy as np
import pytest
from helpers import CONDITIONING_STAGES, copy_trial_to, invoke, make_calibrated_session, pipeline_toml

PIPE_STAGES = (*CONDITIONING_STAGES, "shaft_check", "rcm")
NOISE_PX = 0.5


# ----------------------------------------------------------------- session and faults
@pytest.fixture(scope="module")
def session(tmp_path_factory):
    """A calibrated 4 s synthetic session (seed 1, 0.5 px); tests copy its trial."""
    root = tmp_path_factory.mktemp("verdict") / "s"
    make_calibrated_session(root, seed=1, duration_s=4.0)
    return root


def _copy(session, tmp_path, name="trial_01"):
    trial = copy_trial_to(session, tmp_path / "s", name)
    shutil.copytree(session / "truth", tmp_path / "s" / "truth")
    return trial


def _truth(trial):
    """(frames, markers, X (T, M, 3) m, dlts {camera: (11,)}, visible {camera: (T, M) bool})."""
    truth = Path(trial).parent / "truth"
    dlts = {c["name"]: np.array(c["dlt"], float) for c in json.loads((truth / "cameras.json").read_text())["cameras"]}
    rows = list(csv.DictReader(open(truth / "markers3d.csv")))
    frames = sorted({int(r["frame"]) for r in rows})
    markers = list(dict.fromkeys(r["marker"] for r in rows))
    X = np.full((len(frames), len(markers), 3), np.nan)
    for r in rows:
        X[int(r["frame"]), markers.index(r["marker"])] = [float(r["x_m"]), float(r["y_m"]), float(r["z_m"])]
    visible = {c: np.zeros((len(frames), len(markers)), bool) for c in dlts}
    for r in csv.DictReader(open(truth / "points2d.csv")):
        visible[r["camera"]][int(r["frame"]), markers.index(r["marker"])] = r["visible"] == "1"
    return np.array(frames), markers, X, dlts, visible


def _project(L, X):
    """DLT projection (eq. 1 of docs/equations.md): u, v of (..., 3) points."""
    den = X @ L[8:11] + 1.0
    return (X @ L[0:3] + L[3]) / den, (X @ L[4:7] + L[7]) / den


def _write_points2d(trial, X, *, noise_px=None, seed=0, keep=None, offsets=None):
    """Replace the trial's points2d.csv by the projections of ``X`` (T, M, 3) through the true
    cameras, with Gaussian noise (``noise_px``: camera -> SD, default 0.5 px), the session's
    occlusions, ``keep`` (camera -> (T, M) bool: rows written) and ``offsets`` (camera ->
    (T, M) px added to u: gross errors)."""
    frames, markers, _, dlts, visible = _truth(trial)
    rng = np.random.default_rng(seed)
    rows = [["frame", "camera", "marker", "u_px", "v_px"]]
    for cam, L in dlts.items():
        u, v = _project(L, X)
        sd = (noise_px or {}).get(cam, NOISE_PX)
        u = u + rng.normal(0, sd, u.shape) + (offsets or {}).get(cam, 0.0)
        v = v + rng.normal(0, sd, v.shape)
        show = visible[cam] & (keep[cam] if keep and cam in keep else True)
        for t, m in zip(*np.nonzero(show)):
            rows.append([int(frames[t]), cam, markers[m], f"{u[t, m]:.6f}", f"{v[t, m]:.6f}"])
    with open(Path(trial) / "points2d.csv", "w", newline="") as f:
        csv.writer(f).writerows(rows)


#: Cube corner labels of the synthetic calibration object (mocap/data/cube_1m.csv).
def _cube(calib):
    return {r["marker"]: tuple(float(r[k]) for k in ("x_m", "y_m", "z_m")) for r in csv.DictReader(open(calib / "object.csv"))}


def _relabel_calibration(trial, camera, mapping):
    """Relabel ``camera``'s clicks in calib/points2d.csv (old label -> new label) and calibrate again."""
    from mocap.pipeline.steps_camera import calibrate_folder

    calib = Path(trial).parent / "calib"
    rows = list(csv.reader(open(calib / "points2d.csv")))
    head = rows[0]
    ci, mi = head.index("camera"), head.index("marker")
    for r in rows[1:]:
        if r[ci] == camera:
            r[mi] = mapping.get(r[mi], r[mi])
    with open(calib / "points2d.csv", "w", newline="") as f:
        csv.writer(f).writerows(rows)
    calibrate_folder(calib)
    return json.loads((calib / "calibration.json").read_text())


def _turned_90(calib):
    """Label -> label of the corner that a 90° turn of the unit cube about its vertical axis puts there."""
    cube = _cube(calib)
    where = {p: k for k, p in cube.items()}
    return {k: where[(1.0 - y, x, z)] for k, (x, y, z) in cube.items()}


def _run(trial, tmp_path, *stages, name="verdict"):
    from mocap.pipeline.runner import load_pipeline, run_trial

    spec = tmp_path / f"{name}.toml"
    spec.write_text(pipeline_toml(name, *(stages or PIPE_STAGES)))
    res = run_trial(load_pipeline(spec), trial)
    assert res.status == "ok", res.reason
    q = json.loads((Path(trial) / "out" / "quality.json").read_text())
    assert (q["verdict"], q["verdict_reasons"]) == (res.verdict, res.verdict_reasons)
    return q


def _has(reasons, *words):
    return [r for r in reasons if all(w in r for w in words)]


def _figures(q):
    """The figures the rules read, printed by the tests (pytest -s) for docs/formats.md."""
    tri, cams = q["triangulation"], q["triangulation"]["cameras"]
    out = {"median_px": {c: round(v["median_px"], 3) for c, v in cams.items() if v["median_px"] is not None},
           "dropped": {c: f"{v['n_rejected']}/{v['n_used'] + v['n_rejected']}" for c, v in cams.items()},
           "gross": tri["gross_errors"]["n_dropped"], "reconstructed": tri["reconstructed_share"],
           "calib_rms_px": {c: round(v, 3) for c, v in q["calibration"].get("rms_px", {}).items()}}
    f = q.get("shaft", {}).get("filtered") or {}
    if f.get("sd_predicted_m"):
        out["shaft_sd_ratio"] = round(f["sd_m"] / f["sd_predicted_m"], 2)
    r = q.get("rcm") or {}
    if r.get("miss_predicted_rms_m"):
        out["miss_ratio"] = round(r["miss_rms_m"] / r["miss_predicted_rms_m"], 2)
        out["miss_mm"] = round(1e3 * r["miss_rms_m"], 3)
    print(json.dumps(out))
    return out


# ----------------------------------------------------------------- no false alarm
@pytest.mark.parametrize("seed", [1, 2, 3])
def test_clean_sessions_are_ok(tmp_path, seed):
    """Seeds 1-3 at the default 0.5 px, through triangulation, shaft check, RCM and dynamics:
    verdict ok, no reason (on main quality.json has no verdict: KeyError)."""
    root = tmp_path / "s"
    make_calibrated_session(root, seed=seed, duration_s=4.0)
    q = _run(root / "trial_01", tmp_path, *PIPE_STAGES, "dynamics")
    _figures(q)
    assert q["verdict"] == "ok", q["verdict_reasons"]
    assert q["verdict_reasons"] == []


# ----------------------------------------------------------------- the wrong-click calibration
def test_cube_labels_turned_90_degrees_fit_the_calibration_but_the_trial_is_doubtful(session, tmp_path):
    """cam1's corner labels turned by a rotation of the cube: the calibration fits them as
    exactly as the true ones (it cannot see the fault), the trial's data can."""
    trial = _copy(session, tmp_path)
    cal = _relabel_calibration(trial, "cam1", _turned_90(trial.parent / "calib"))
    rms = {c["name"]: c["rms_px"] for c in cal["cameras"]} if "cameras" in cal else None
    q = _run(trial, tmp_path)
    fig = _figures(q)
    assert max(q["calibration"]["rms_px"].values()) < 1.0, rms      # the calibration looks fine
    assert q["verdict"] == "doubtful"
    reasons = q["verdict_reasons"]
    assert _has(reasons, "cam1", "median reprojection residual"), reasons
    assert _has(reasons, "cam1", "dropped"), reasons
    assert _has(reasons, "dropped as gross errors (>"), reasons
    assert _has(reasons, "trocar miss"), reasons
    assert not _has(reasons, "cam2") and not _has(reasons, "cam3") and not _has(reasons, "cam4"), reasons
    assert fig["median_px"]["cam1"] > 3 * np.median([fig["median_px"][c] for c in ("cam2", "cam3", "cam4")])


def test_two_corners_swapped_in_one_camera_is_a_bad_calibration(session, tmp_path):
    """One wrong click (P1 and P2 exchanged in cam1): cam1's calibration RMS far above the others'."""
    trial = _copy(session, tmp_path)
    _relabel_calibration(trial, "cam1", {"P1": "P2", "P2": "P1"})
    q = _run(trial, tmp_path)
    _figures(q)
    assert q["verdict"] == "doubtful"
    assert _has(q["verdict_reasons"], "cam1", "calibration RMS"), q["verdict_reasons"]


# ----------------------------------------------------------------- one rule each
def test_one_noisy_camera_is_an_outlier(tmp_path_factory, tmp_path):
    """Six cameras, cam1 digitised with 4 px of noise (a blurred or badly focused camera), the
    others 0.5 px. (With four cameras the least squares share cam1's error with the others
    enough that its median stays at 2.5 x theirs: below the rule's 3 x, docs/formats.md.)"""
    root = tmp_path_factory.mktemp("six") / "s"
    make_calibrated_session(root, seed=1, duration_s=4.0, n_cameras=6)
    trial = _copy(root, tmp_path)
    _write_points2d(trial, _truth(trial)[2], noise_px={"cam1": 4.0})
    q = _run(trial, tmp_path)
    _figures(q)
    reasons = q["verdict_reasons"]
    assert q["verdict"] == "doubtful"
    assert _has(reasons, "cam1", "median reprojection residual"), reasons
    assert not [r for r in reasons if "cam1" not in r], reasons


def test_a_camera_that_loses_many_observations_is_an_outlier(session, tmp_path):
    """12 % of cam1's observations 60 px off (a reflection taken for the marker): dropped as gross
    errors; cam1's dropped share far above the others' (and the gross share over 1 %)."""
    trial = _copy(session, tmp_path)
    frames, markers, X, _, _ = _truth(trial)
    bad = np.random.default_rng(5).random(X.shape[:2]) < 0.12
    _write_points2d(trial, X, offsets={"cam1": 60.0 * bad})
    q = _run(trial, tmp_path)
    _figures(q)
    reasons = q["verdict_reasons"]
    assert _has(reasons, "cam1", "of its", "dropped"), reasons
    assert not _has(reasons, "cam2") and not _has(reasons, "cam3") and not _has(reasons, "cam4"), reasons


def test_gross_errors_over_one_per_cent(session, tmp_path):
    """3 % of every camera's observations 60 px off: no camera stands out, the gross share does."""
    trial = _copy(session, tmp_path)
    X = _truth(trial)[2]
    rng = np.random.default_rng(6)
    offsets = {c: 60.0 * (rng.random(X.shape[:2]) < 0.03) for c in ("cam1", "cam2", "cam3", "cam4")}
    _write_points2d(trial, X, offsets=offsets)
    q = _run(trial, tmp_path)
    _figures(q)
    reasons = q["verdict_reasons"]
    assert _has(reasons, "dropped as gross errors (> 1 %)"), reasons
    assert not _has(reasons, "cam"), reasons


def test_gross_errors_under_one_per_cent_are_ok(session, tmp_path):
    """0.3 % of the observations 60 px off: dropped, re-triangulated, and the trial is ok."""
    trial = _copy(session, tmp_path)
    X = _truth(trial)[2]
    rng = np.random.default_rng(7)
    offsets = {c: 60.0 * (rng.random(X.shape[:2]) < 0.003) for c in ("cam1", "cam2", "cam3", "cam4")}
    _write_points2d(trial, X, offsets=offsets)
    q = _run(trial, tmp_path)
    assert q["triangulation"]["gross_errors"]["n_dropped"] > 0
    assert q["verdict"] == "ok", q["verdict_reasons"]


def test_a_moving_trocar_misses_far_more_than_the_noise_predicts(session, tmp_path):
    """The whole tool carried ±6 mm along x at 0.5 Hz (the abdominal wall moving): the shaft
    lines no longer pass through one point; the shaft stays rigid."""
    trial = _copy(session, tmp_path)
    X = _truth(trial)[2].copy()
    t = np.arange(X.shape[0]) / 100.0
    X[..., 0] += 0.006 * np.sin(2 * np.pi * 0.5 * t)[:, None]
    _write_points2d(trial, X)
    q = _run(trial, tmp_path)
    fig = _figures(q)
    reasons = q["verdict_reasons"]
    assert _has(reasons, "trocar miss"), reasons
    assert not _has(reasons, "shaft rigidity"), reasons
    assert fig["miss_ratio"] > 3


def test_a_shaft_that_stretches_fails_the_rigidity_check(session, tmp_path):
    """T2 sliding ±3 mm along the shaft at 0.8 Hz (a marker loose on the tool): the lines through
    the trocar are unchanged, the shaft length is not."""
    trial = _copy(session, tmp_path)
    X = _truth(trial)[2].copy()
    u = (X[:, 1] - X[:, 0]) / np.linalg.norm(X[:, 1] - X[:, 0], axis=1, keepdims=True)
    t = np.arange(X.shape[0]) / 100.0
    X[:, 1] += 0.003 * np.sin(2 * np.pi * 0.8 * t)[:, None] * u
    _write_points2d(trial, X)
    q = _run(trial, tmp_path)
    fig = _figures(q)
    reasons = q["verdict_reasons"]
    assert _has(reasons, "shaft rigidity"), reasons
    assert not _has(reasons, "trocar miss"), reasons
    assert fig["shaft_sd_ratio"] > 3


def test_a_nearly_empty_reconstruction(session, tmp_path):
    """Only cam1 sees the tool in 70 % of the frames (the others occluded): 30 % reconstructed."""
    trial = _copy(session, tmp_path)
    X = _truth(trial)[2]
    T = X.shape[0]
    seen = np.ones(X.shape[:2], bool)
    seen[int(0.3 * T):] = False
    _write_points2d(trial, X, keep={c: seen for c in ("cam2", "cam3", "cam4")})
    q = _run(trial, tmp_path, "triangulate")
    _figures(q)
    assert q["triangulation"]["reconstructed_share"] < 0.35
    assert _has(q["verdict_reasons"], "of the samples triangulated"), q["verdict_reasons"]


def test_one_nearly_empty_marker(session, tmp_path):
    """T2 seen by two cameras in only 20 % of the frames, T1 throughout."""
    trial = _copy(session, tmp_path)
    X = _truth(trial)[2]
    seen = np.ones(X.shape[:2], bool)
    seen[int(0.2 * X.shape[0]):, 1] = False
    _write_points2d(trial, X, keep={c: seen for c in ("cam2", "cam3", "cam4")})
    q = _run(trial, tmp_path, "triangulate")
    assert q["triangulation"]["reconstructed_share"] > 0.5
    assert _has(q["verdict_reasons"], "marker T2", "triangulated"), q["verdict_reasons"]


def test_ratings_exceeded(session, tmp_path):
    """A robot whose motors are rated for a third of the speed the trial needs."""
    import mocap

    trial = _copy(session, tmp_path)
    text = (Path(mocap.__file__).parent / "data" / "rcm_robot.toml").read_text()
    assert "max_speed_rad_s = 314.16" in text
    (trial / "robot.toml").write_text(text.replace("max_speed_rad_s = 314.16", "max_speed_rad_s = 100.0"))
    q = _run(trial, tmp_path, *PIPE_STAGES, ("dynamics", {"robot": "robot.toml"}))
    reasons = q["verdict_reasons"]
    assert _has(reasons, "drive ratings exceeded", "peak motor speed"), reasons
    assert len(reasons) == 1, reasons
    # the same trial with the shipped robot: within 25 % of every rating, ok
    q = _run(trial, tmp_path, *PIPE_STAGES, "dynamics")
    assert q["verdict"] == "ok", q["verdict_reasons"]


# ----------------------------------------------------------------- the command line
def test_strict_exits_3_on_a_doubtful_trial_and_the_tables_say_why(session, tmp_path):
    """`mocap run --strict` on the turned-labels trial: exit 3 and one `doubtful:` line; without
    --strict exit 0; the batch table's verdict, n_warnings and reason; the report's first line."""
    trial = _copy(session, tmp_path)
    _relabel_calibration(trial, "cam1", _turned_90(trial.parent / "calib"))
    spec = tmp_path / "p.toml"
    spec.write_text(pipeline_toml("p", *PIPE_STAGES, ("report", {"formats": ["html"]})))
    table = tmp_path / "batch.csv"
    r = invoke(["run", spec, trial, "--quiet", "--table", table])
    assert r.exit_code == 0, r.stdout + r.stderr
    row = next(csv.DictReader(open(table)))
    q = json.loads((trial / "out" / "quality.json").read_text())
    assert row["verdict"] == "doubtful"
    assert row["reason"] == q["verdict_reasons"][0]
    assert int(row["n_warnings"]) == len(q["warnings"]) > 0
    # the triangulated share under its name and, for old scripts, its round-1 name
    share = 100 * q["triangulation"]["reconstructed_share"]
    assert float(row["triangulated_%"]) == float(row["reconstructed_%"]) == pytest.approx(share, rel=1e-5)
    page = (trial / "out" / "report" / "report.html").read_text()
    body = page.split("<body>", 1)[1]
    assert body.startswith("<div id='verdict' class='verdict verdict-doubtful'><p>Verdict: <b>doubtful</b>")
    assert q["verdict_reasons"][0].replace("'", "&#x27;") in body.split("</p>", 1)[0]
    assert r.stdout.splitlines()[1].split()[1:3] == ["ok", "doubtful"]     # the end table: status, verdict
    r = invoke(["run", spec, trial, "--quiet", "--strict", "--force"])
    assert r.exit_code == 3, r.stdout + r.stderr
    lines = [ln for ln in r.stderr.splitlines() if ln.startswith("doubtful:")]
    assert len(lines) == 1 and str(trial) in lines[0] and "cam1" in lines[0], r.stderr
    # up to date: the recorded verdict, the same exit
    r = invoke(["run", spec, trial, "--quiet", "--strict"])
    assert r.exit_code == 3, r.stdout + r.stderr


def test_strict_exits_0_on_an_ok_trial(session, tmp_path):
    """The clean trial: exit 0 with --strict, `ok` in the end table, the report's first line."""
    trial = _copy(session, tmp_path)
    spec = tmp_path / "p.toml"
    spec.write_text(pipeline_toml("p", *PIPE_STAGES, ("report", {"formats": ["html"]})))
    r = invoke(["run", spec, trial, "--quiet", "--strict"])
    assert r.exit_code == 0, r.stdout + r.stderr
    head, row = r.stdout.splitlines()[:2]
    assert head.split()[:5] == ["trial", "status", "verdict", "n_warnings", "reason"]
    assert row.split()[1:3] == ["ok", "ok"]
    body = (trial / "out" / "report" / "report.html").read_text().split("<body>", 1)[1]
    assert body.startswith("<p id='verdict' class='verdict verdict-ok'>Verdict: <b>ok</b>")


def _swap_uv(trial):
    rows = list(csv.reader(open(trial / "points2d.csv")))
    iu, iv = rows[0].index("u_px"), rows[0].index("v_px")
    for r in rows[1:]:
        r[iu], r[iv] = r[iv], r[iu]
    with open(trial / "points2d.csv", "w", newline="") as f:
        csv.writer(f).writerows(rows)


def test_triangulate_with_u_and_v_swapped_is_an_error(session, tmp_path):
    """On main: exit 0 after "0.0 % of samples reconstructed" and an empty markers3d.csv."""
    trial = _copy(session, tmp_path)
    _swap_uv(trial)
    r = invoke(["triangulate", trial])
    assert r.exit_code == 2, r.stdout + r.stderr
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1, r.stderr
    assert lines[0].startswith(f"error: {trial / 'points2d.csv'}: nothing could be reconstructed")
    assert "expected pixels that the calibration" in lines[0]
    assert not (trial / "out" / "markers3d.csv").exists()
    assert not (trial / "out" / "triangulation.json").exists()


def test_pipeline_triangulate_stage_with_nothing_reconstructed_fails(session, tmp_path):
    """The pipeline's triangulate stage: the trial fails as bad input (exit 2), out/ untouched.
    (On main a pipeline of the triangulate stage alone wrote the empty markers3d.csv, status
    ok; with later stages the trial failed in 'fill', "no marker has a single 3D sample".)"""
    from mocap.pipeline.runner import load_pipeline, run_trial

    trial = _copy(session, tmp_path)
    _swap_uv(trial)
    spec = tmp_path / "p.toml"
    spec.write_text(pipeline_toml("p", "triangulate"))
    res = run_trial(load_pipeline(spec), trial)
    assert res.status == "failed" and res.bad_input
    assert res.reason.startswith(f"{trial / 'points2d.csv'}: nothing could be reconstructed"), res.reason
    assert not (trial / "out" / "markers3d.csv").exists()
    r = invoke(["run", spec, trial, "--quiet"])
    assert r.exit_code == 2, r.stdout + r.stderr


# ----------------------------------------------------------------- the wrong seed click, end to end
def test_a_wrong_seed_click_in_digitize_calibration_makes_the_trial_doubtful(session, tmp_path):
    """`mocap digitize --calibration` on images of the cube, with cam1's one seed click on P2
    where P1 was asked for (the issue's case): the labels come out turned 90° about the cube's
    vertical axis, the calibration fits them to well under a pixel, and the trial is doubtful,
    naming cam1. (On main: verdict absent, exit 0.)"""
    from mocap.io.video import write_image_sequence
    from mocap.pipeline.digitize import digitize_calibration
    from mocap.pipeline.steps_camera import calibrate_folder
    from mocap.video.render import render_video_array

    trial = _copy(session, tmp_path)
    calib = trial.parent / "calib"
    _, _, _, dlts, _ = _truth(trial)
    cube = _cube(calib)
    X = np.array(list(cube.values()))
    names = list(cube)
    uv = {}
    for c, (cam, L) in enumerate(dlts.items()):
        uv[cam] = np.stack(_project(L, X), axis=-1)                     # (8, 2)
        frames = render_video_array(uv[cam][None], size=(1280, 1024), radius_px=8.0, rng=c)
        write_image_sequence(calib / "video" / cam, frames)
    seed = {cam: {"P1": tuple(uv[cam][names.index("P1")] + 1.0)} for cam in dlts}
    seed["cam1"] = {"P1": tuple(uv["cam1"][names.index("P2")] + 1.0)}     # the wrong corner
    digitize_calibration(calib, seed=seed, overlay=False, overwrite=True)
    labelled = {r["marker"]: (float(r["u_px"]), float(r["v_px"]))
                for r in csv.DictReader(open(calib / "points2d.csv")) if r["camera"] == "cam1"}
    # cam1's labels are those of the corners a quarter turn away (one way or the other)
    turned = _turned_90(calib)
    back = {v: k for k, v in turned.items()}
    err = [max(np.hypot(*(np.array(labelled[m[k]]) - uv["cam1"][names.index(k)])) for k in names)
           for m in (turned, back)]
    assert min(err) < 1.0, err
    calibrate_folder(calib)
    q = _run(trial, tmp_path)
    _figures(q)
    assert max(q["calibration"]["rms_px"].values()) < 1.0
    assert q["verdict"] == "doubtful"
    assert _has(q["verdict_reasons"], "cam1", "median reprojection residual"), q["verdict_reasons"]
    assert not [r for r in q["verdict_reasons"] if any(c in r for c in ("cam2", "cam3", "cam4"))], q["verdict_reasons"]
