"""Write a synthetic session (:mod:`mocap.synth`) in the docs/formats.md layout.

```
session/
  session.toml                                                                 (the robot's RCM frame)
  calib/object.csv, calib/points2d.csv
  trial_01/trial.toml, trial_01/points2d.csv
  trial_02/ ...
  truth/markers3d.csv, joints.csv, trocar.json, points2d.csv, occlusions.csv   (trial_01)
  truth/cameras.json, truth/session.json                                       (whole session)
  truth/trial_02/markers3d.csv, ...                                            (trial k >= 2)
```

``calib/calibration.json`` is not written: that is the output of ``mocap calibrate``.
``session.toml`` states the session's RCM frame (``[rcm] frame_rotation``, the pipeline's
default frame), and ``truth/joints.csv`` holds the exact joints in that frame, so the
pipeline's ``joints.csv`` equals it to the noise out of the box.
Every file goes through :func:`mocap.io.atomic.atomic_write`.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pandas as pd

from mocap.core.errors import MocapValueError
from mocap.io.atomic import atomic_write, write_text_atomic

#: Float formats: pixels to 1e-6 px, truth metres (and derivatives, seconds) to 1e-9.
PIXEL_FORMAT = "%.6f"
TRUTH_FORMAT = "%.9f"

MARKERS3D_COLUMNS = [
    "frame", "time_s", "marker", "x_m", "y_m", "z_m",
    "vx_m_s", "vy_m_s", "vz_m_s", "ax_m_s2", "ay_m_s2", "az_m_s2", "jx_m_s3", "jy_m_s3", "jz_m_s3",
]
JOINTS_COLUMNS = [
    "frame", "time_s", "phi1_rad", "phi2_rad", "s3_m", "phi1_rad_s", "phi2_rad_s", "s3_m_s",
    "phi1_rad_s2", "phi2_rad_s2", "s3_m_s2", "tip_x_m", "tip_y_m", "tip_z_m",
]
POINTS2D_COLUMNS = ["frame", "camera", "marker", "u_px", "v_px"]
TRUTH_POINTS2D_COLUMNS = POINTS2D_COLUMNS + ["visible"]
OCCLUSIONS_COLUMNS = ["marker", "frame_first", "frame_last", "n_frames", "duration_s", "cameras_seeing"]


def _write_csv(path: Path, df: pd.DataFrame, float_format: str, written: list) -> None:
    with atomic_write(path, "w") as fh:
        df.to_csv(fh, index=False, float_format=float_format, lineterminator="\n")
    written.append(path)


def _write_json(path: Path, obj, written: list) -> None:
    write_text_atomic(path, json.dumps(obj, indent=2) + "\n")
    written.append(path)


def _toml_number(x: float) -> str:
    x = float(x)
    return str(int(x)) if x.is_integer() else repr(x)


def trial_toml(trial, *, seed=None, video_files=None) -> str:
    """The ``trial.toml`` text of a synthetic trial (docs/formats.md); ``video_files`` (camera ->
    path) adds the ``[video]`` table of ``mocap digitize``."""
    markers = ", ".join(f'"{m}"' for m in trial.tool.tool_markers)
    origin = f" (seed {seed})" if seed is not None else ""
    return (
        f"# Synthetic trial written by mocap.synth{origin}; its truth is in the session's truth/ folder.\n"
        f"rate_hz = {_toml_number(trial.rate_hz)}\n"
        'calibration = "../calib/calibration.json"\n'
        "\n[tool]                       # markers on the instrument shaft, proximal to distal\n"
        f"markers = [{markers}]\n"
        f"tip_offset_m = {_toml_number(trial.tool.tip_offset_m)}\n"
        "\n[rcm]\n"
        'trocar_m = "estimate"\n'
        "\n[gaps]\n"
        "max_gap_s = 0.2\n"
        "\n[lowpass]\n"
        "cutoff_hz = 5.0\n"
        "order = 4\n"
        + ("" if not video_files else
           "\n[video]                      # rendered by `mocap synth --video`, read by `mocap digitize`\n"
           "files = { " + ", ".join(f'{c} = "{p}"' for c, p in video_files.items()) + " }\n")
    )


def _long_points(visible_ctm, uv_ctm2, cameras, markers, frames, *, with_visible: bool) -> pd.DataFrame:
    """Long rows ordered by frame, then camera (in camera order), then marker."""
    vis = np.asarray(visible_ctm).transpose(1, 0, 2)          # (T, C, M)
    uv = np.asarray(uv_ctm2).transpose(1, 0, 2, 3)            # (T, C, M, 2)
    if with_visible:
        t, c, m = np.indices(vis.shape).reshape(3, -1)
    else:
        t, c, m = np.nonzero(vis)
    cols = {
        "frame": np.asarray(frames)[t],
        "camera": np.asarray(cameras, dtype=object)[c],
        "marker": np.asarray(markers, dtype=object)[m],
        "u_px": uv[t, c, m, 0],
        "v_px": uv[t, c, m, 1],
    }
    if with_visible:
        cols["visible"] = vis[t, c, m].astype(int)
    return pd.DataFrame(cols)


def _markers3d_frame(tool) -> pd.DataFrame:
    T, M = tool.positions_m.shape[:2]
    frame = np.repeat(np.arange(T), M)
    cols = {
        "frame": frame,
        "time_s": tool.time_s[frame],
        "marker": np.tile(np.asarray(tool.marker_names, dtype=object), T),
    }
    for prefix, suffix, arr in (("", "_m", tool.positions_m), ("v", "_m_s", tool.velocities_m_s),
                                ("a", "_m_s2", tool.accelerations_m_s2), ("j", "_m_s3", tool.jerks_m_s3)):
        flat = arr.reshape(T * M, 3)
        for i, axis in enumerate("xyz"):
            cols[f"{prefix}{axis}{suffix}"] = flat[:, i]
    return pd.DataFrame(cols)[MARKERS3D_COLUMNS]


def session_toml(session) -> str:
    """The ``session.toml`` text of a synthetic session: the RCM frame of its truth."""
    rows = ", ".join("[" + ", ".join(_toml_number(v) for v in row) + "]" for row in session.frame_rotation)
    origin = f" (seed {session.seed})" if session.seed is not None else ""
    return (
        f"# Synthetic session written by mocap.synth{origin}: the set-up every trial inherits\n"
        "# (a trial's trial.toml overrides it key by key; docs/formats.md).\n"
        "\n[rcm]\n"
        "# The robot's RCM axes x_C, y_C, z_C (columns) in the calibration frame: z_C down into the\n"
        "# patient, x_C (first joint axis) horizontal along lab x -- the pipeline's default frame.\n"
        "# truth/joints.csv is expressed in it.\n"
        f"frame_rotation = [{rows}]\n"
    )


def _joints_frame(tool, R_lab_rcm) -> pd.DataFrame:
    q, qd, qdd = tool.joints_in(R_lab_rcm)
    tip = tool.tip_m
    cols = {"frame": np.arange(len(q)), "time_s": tool.time_s}
    for i, (name, unit) in enumerate((("phi1", "rad"), ("phi2", "rad"), ("s3", "m"))):
        cols[f"{name}_{unit}"] = q[:, i]
    for i, (name, unit) in enumerate((("phi1", "rad"), ("phi2", "rad"), ("s3", "m"))):
        cols[f"{name}_{unit}_s"] = qd[:, i]
    for i, (name, unit) in enumerate((("phi1", "rad"), ("phi2", "rad"), ("s3", "m"))):
        cols[f"{name}_{unit}_s2"] = qdd[:, i]
    for i, axis in enumerate("xyz"):
        cols[f"tip_{axis}_m"] = tip[:, i]
    return pd.DataFrame(cols)[JOINTS_COLUMNS]


def _occlusions_frame(trial) -> pd.DataFrame:
    rows = [
        {"marker": w.marker, "frame_first": w.frame_first, "frame_last": w.frame_last, "n_frames": w.n_frames,
         "duration_s": w.duration_s, "cameras_seeing": ";".join(w.cameras_seeing)}
        for w in trial.windows
    ]
    return pd.DataFrame(rows, columns=OCCLUSIONS_COLUMNS)


def _write_trial_truth(trial, cameras, folder: Path, written: list, R_lab_rcm) -> None:
    tool = trial.tool
    _write_csv(folder / "markers3d.csv", _markers3d_frame(tool), TRUTH_FORMAT, written)
    _write_csv(folder / "joints.csv", _joints_frame(tool, R_lab_rcm), TRUTH_FORMAT, written)
    _write_json(folder / "trocar.json", {
        "trocar_m": tool.trocar_m.tolist(),
        "frame_rotation": np.asarray(R_lab_rcm).tolist(),
        "frame_rotation_columns": "x_C, y_C, z_C of the RCM frame in the calibration frame (that of joints.csv "
                                  "and session.toml)",
        "motion_frame_rotation": tool.R_lab_rcm.tolist(),
        "tip_offset_m": tool.tip_offset_m,
        "marker_spacing_m": tool.marker_spacing_m,
        "markers": list(tool.tool_markers),
    }, written)
    pts = _long_points(np.asarray(trial.visible), trial.uv_true_px, cameras.names, tool.tool_markers,
                       np.arange(trial.n_frames), with_visible=True)
    _write_csv(folder / "points2d.csv", pts, PIXEL_FORMAT, written)
    _write_csv(folder / "occlusions.csv", _occlusions_frame(trial), TRUTH_FORMAT, written)


def _render_videos(session, root: Path, written: list, *, codec: str, marker_radius_m: float,
                   cube_radius_m: float, progress=None) -> dict:
    """Render the cube (one PNG per camera) and every trial (one video per camera).

    Markers are blurred bright discs whose radius follows their depth, on a noisy
    background, hidden where the trial's occlusions hide them; camera 1 sees a static
    reflection in the trials. Returns ``{trial name: {camera: relative path}}``.
    """
    import cv2

    from mocap.video.render import render_frames
    from mocap.io.video import write_video

    cams = session.cameras
    fx = cams.K[:, 0, 0]
    rng = np.random.default_rng([session.seed, 4242])
    cube_depth = cams.depth_m(session.object_points_m)                      # (C, 8)
    seeds = {}
    for c, cam in enumerate(cams.names):
        uv = session.calib_uv_true_px[c][None]                             # (1, 8, 2)
        frame = next(render_frames(uv, size=cams.image_size_px, radius_px=(fx[c] * cube_radius_m / cube_depth[c]),
                                   rng=rng))
        ok, png = cv2.imencode(".png", frame)
        path = root / "calib" / "video" / f"{cam}.png"
        with atomic_write(path, "wb") as fh:
            fh.write(png.tobytes())
        written.append(path)
        # What a user clicks to break the cube's symmetry: P1, to the nearest pixel.
        seeds[cam] = {session.object_names[0]: np.round(session.calib_uv_true_px[c, 0]).tolist()}
    _write_json(root / "calib" / "video" / "seed.json", seeds, written)
    files = {}
    for trial in session.trials:
        depth = cams.depth_m(trial.tool.positions_m[:, :len(trial.markers)])  # (C, T, M)
        files[trial.name] = {}
        for c, cam in enumerate(cams.names):
            rel = f"video/{cam}.avi"
            reflection = np.array([[80.0, 60.0, 3.0]]) if c == 0 else None
            frames = render_frames(trial.uv_true_px[c], size=cams.image_size_px,
                                   radius_px=fx[c] * marker_radius_m / depth[c], visible=trial.visible[c],
                                   reflection=reflection, rng=rng)
            write_video(root / trial.name / rel, frames, fps=trial.rate_hz, codec=codec)
            written.append(root / trial.name / rel)
            files[trial.name][cam] = rel
            if progress:
                progress()
    return files


def write_session(session, session_dir, *, overwrite: bool = False, video: bool = False,
                  video_codec: str = "FFV1", marker_radius_m: float = 0.006, cube_radius_m: float = 0.015,
                  progress=None, wand=None) -> list[Path]:
    """Write a :class:`mocap.synth.lab.SyntheticSession` to ``session_dir`` (docs/formats.md layout).

    Parameters
    ----------
    session : mocap.synth.lab.SyntheticSession
    session_dir : path-like
        Created if missing. An existing non-empty folder is refused unless ``overwrite``;
        with ``overwrite`` the session's files are replaced and other files are left alone.

    Returns
    -------
    list of Path
        Every file written, in writing order.

    Raises
    ------
    MocapValueError
        ``session_dir`` is a file, or a non-empty folder and ``overwrite`` is false.

    With ``video``, the markers are also rendered (:func:`_render_videos`): ``calib/video/``
    holds one image per camera and ``seed.json`` (P1 as a user would click it), each trial a
    ``video/<camera>.avi`` named in its ``[video]`` table, and ``truth/points2d.csv`` the
    noise-free centres. ``video_codec`` "FFV1" is lossless; "MJPG" is ~30x smaller.

    With ``wand`` (:class:`mocap.synth.wand.SyntheticWand`), ``calib/`` is a wand-only
    calibration folder (``wand_xypts.csv``, ``axis_xypts.csv``, ``calib.toml``, no
    ``object.csv``) and ``truth/wand.json`` its truth.
    """
    root = Path(session_dir)
    if root.exists() and not root.is_dir():
        raise MocapValueError(f"{root}: exists and is not a folder; choose a new session folder")
    if root.is_dir() and any(root.iterdir()) and not overwrite:
        raise MocapValueError(
            f"{root}: folder exists and is not empty; choose a new folder or allow overwriting (mocap synth --overwrite; overwrite=True from Python)"
        )
    root.mkdir(parents=True, exist_ok=True)
    written: list[Path] = []
    cams = session.cameras
    write_text_atomic(root / "session.toml", session_toml(session))
    written.append(root / "session.toml")

    # Calibration.
    if wand is not None:
        from .wand import write_wand_calibration

        written += write_wand_calibration(wand, root / "calib", truth_dir=root / "truth")
    obj = pd.DataFrame({"marker": list(session.object_names)})
    for i, axis in enumerate("xyz"):
        obj[f"{axis}_m"] = session.object_points_m[:, i]
    uv = session.calib_uv_frames_px if session.calib_uv_frames_px is not None else session.calib_uv_px[:, None]
    C, K, N = uv.shape[:3]
    if wand is None:
        _write_csv(root / "calib" / "object.csv", obj, "%.9g", written)
        calib = _long_points(np.ones((C, K, N), dtype=bool), uv, cams.names, session.object_names, np.arange(K),
                             with_visible=False)
        _write_csv(root / "calib" / "points2d.csv", calib, PIXEL_FORMAT, written)

    videos = {}
    if video:
        videos = _render_videos(session, root, written, codec=video_codec, marker_radius_m=marker_radius_m,
                                cube_radius_m=cube_radius_m, progress=progress)

    # Trials.
    for trial in session.trials:
        folder = root / trial.name
        write_text_atomic(folder / "trial.toml", trial_toml(trial, seed=session.seed,
                                                            video_files=videos.get(trial.name)))
        written.append(folder / "trial.toml")
        pts = _long_points(trial.visible, trial.uv_px, cams.names, trial.markers, np.arange(trial.n_frames),
                           with_visible=False)
        _write_csv(folder / "points2d.csv", pts, PIXEL_FORMAT, written)

    # Truth.
    truth = root / "truth"
    _write_json(truth / "cameras.json", cams.to_dict(), written)
    _write_json(truth / "session.json", {
        "format": "mocap.synth.session/1",
        "generator": "mocap.synth.make_session",
        "params": {k: (v.item() if isinstance(v, np.generic) else v) for k, v in session.params.items()},
        "trials": {t.name: ("truth" if i == 0 else f"truth/{t.name}") for i, t in enumerate(session.trials)},
    }, written)
    for i, trial in enumerate(session.trials):
        _write_trial_truth(trial, cams, truth if i == 0 else truth / trial.name, written, session.frame_rotation)
    return written


def truth_visibility(trial_dir, *, cameras, markers, n_frames: int) -> tuple[np.ndarray, Path] | None:
    """Which sightings of a synthetic trial were visible, from the truth :func:`write_session` wrote.

    A trial of a session written here has its truth folder named in the session's
    ``truth/session.json`` (``trials``: trial name -> folder), whose ``points2d.csv`` has a
    ``visible`` column (0 where the marker is occluded from the camera).

    Parameters
    ----------
    trial_dir : path-like
        The trial folder (``session/trial_01``).
    cameras, markers : sequence of str
        Names, in the order of the array returned.
    n_frames : int
        Frames ``0 .. n_frames - 1``.

    Returns
    -------
    (ndarray of bool, shape (C, n_frames, M), Path) or None
        The visibility and the truth file it came from; None for a trial that is not of a
        synthetic session, or whose truth does not cover these cameras, markers and frames.
    """
    trial_dir = Path(trial_dir).resolve()
    root = trial_dir.parent
    try:
        meta = json.loads((root / "truth" / "session.json").read_text(encoding="utf-8"))
        rel = meta["trials"][trial_dir.name]
        path = root / rel / "points2d.csv"
        df = pd.read_csv(path, usecols=["frame", "camera", "marker", "visible"])
    except (OSError, ValueError, KeyError, TypeError):
        return None
    cams, marks = list(cameras), list(markers)
    if not (set(cams) <= set(df["camera"]) and set(marks) <= set(df["marker"])):
        return None
    df = df[df["camera"].isin(cams) & df["marker"].isin(marks)]
    frames = df["frame"].to_numpy()
    if frames.size == 0 or frames.min() != 0 or frames.max() != n_frames - 1:
        return None
    vis = np.zeros((len(cams), n_frames, len(marks)), dtype=bool)
    c = df["camera"].map({n: i for i, n in enumerate(cams)}).to_numpy()
    m = df["marker"].map({n: i for i, n in enumerate(marks)}).to_numpy()
    vis[c, frames, m] = df["visible"].to_numpy() == 1
    return vis, path
