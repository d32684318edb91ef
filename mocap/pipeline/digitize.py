"""Digitise reflective markers from video: videos → blobs → tracks → labels → ``points2d.csv``.

:func:`digitize_trial` is what ``mocap digitize TRIAL_DIR`` runs:

1. ``trial.toml``'s ``[video]`` table names one video (or image folder) per camera; the
   cameras must be in the calibration (``calibration``, default ``../calib/calibration.json``).
   Videos of different lengths or frame rates are refused, naming the files; a rate
   different from ``rate_hz`` is warned about (frame numbers are video frames).
2. Per camera, in one decoding pass: :func:`mocap.video.detect.detect_blobs` on every frame (with
   the optional ``roi`` and ``mask`` image), and with ``reflection_mask = true`` a
   static-reflection mask (pixels bright in 90 % of ~30 frames spread over the video): blobs
   whose centroid lies on it are dropped. It is off by default because a tool that rests
   for most of a trial would be masked too, and the labelling already drops blobs that no
   other camera confirms (a static reflection is one); turn it on when a reflection sits
   where the markers pass. Cameras are processed in parallel threads (OpenCV decodes and
   thresholds without holding the GIL).
3. :func:`mocap.video.tracking.link_tracks` per camera, :func:`mocap.video.tracking.label_across_cameras`
   across cameras (markers = ``[tool] markers``, proximal first; ordering rule: farther from
   ``[rcm] trocar_m`` when it is a point, else higher along +z; optional
   ``[tool] marker_spacing_m`` check and ``[video.seed]`` clicks).
4. Writes ``points2d.csv``, ``out/digitize.json`` (counts a user checks: frames without
   blobs, frames with more blobs than markers, dropped tracks and observations, marker
   spacing, sightings found) and, with ``overlay``, ``out/overlay/<camera>.avi`` (MJPG, or
   PNG folders with ``overlay = "png"``) showing every blob and the labelled markers. An
   existing ``points2d.csv`` is refused unless ``overwrite``; the outputs are staged and
   published together, so an interrupted run leaves the previous ones whole.

``[video]`` keys (all optional except ``files``; keyword arguments of :func:`digitize_trial`
override them)::

    [video]
    files = { cam1 = "video/cam1.avi", cam2 = "video/cam2.avi" }
    threshold = "auto"            # "otsu", "adaptive" or a grey level
    min_area_px = 3
    max_area_px = 5000
    min_roundness = 0.5
    max_jump_px = 15.0            # tracking gate
    max_residual_px = 3.0         # labelling gate (two-view reprojection RMS)
    reflection_mask = false       # true: mask pixels bright in 90 % of sampled frames
    overlay = true                # or "png" or false
    roi = { cam1 = [x, y, width, height] }
    mask = { cam1 = "mask_cam1.png" }     # non-zero pixels are ignored
    [video.seed]                  # optional clicks on one frame
    frame = 0
    cam1 = { T1 = [612.0, 388.5] }

:func:`digitize_calibration` digitises the calibration object (8 bright markers on the cube
corners by default) from a short video or one image per camera: frames are averaged, blobs
detected, and labelled by :func:`mocap.video.tracking.label_control_points` from an initial
calibration, from seeded points, or by trying every labelling (a seed of one point breaks
the cube's symmetry); the labelled markers are then found again in every frame, and it
writes one row per frame and point to ``calib/points2d.csv`` for ``mocap calibrate``.
"""

from __future__ import annotations

import contextlib
import os
import threading
import time
import warnings
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import numpy as np

from mocap.core.errors import InputFileError, MocapValueError, MocapWarning
from mocap.core.types import Observations2D
from mocap.video.detect import detect_blobs, static_reflection_mask_from_counts
from mocap.video.tracking import label_across_cameras, label_control_points, link_tracks

#: Defaults of the ``[video]`` options.
VIDEO_DEFAULTS = {
    "threshold": "auto",
    "min_area_px": 3,
    "max_area_px": 5000,
    "min_roundness": 0.5,
    "max_jump_px": 15.0,
    "max_residual_px": 3.0,
    "reflection_mask": False,
    "overlay": True,
}
_DETECT_KEYS = ("threshold", "min_area_px", "max_area_px", "min_roundness")
#: Frames sampled per camera for the static-reflection mask.
MASK_SAMPLE_FRAMES = 30
#: Share of the sampled frames in which a pixel must be bright to be masked.
REFLECTION_MIN_FRACTION = 0.9


class _Cancelled(Exception):
    """Another camera's thread failed: stop this one (its partial output is discarded)."""


# ------------------------------------------------------------------------ config

def _video_config(cfg, toml_path: Path) -> dict:
    video = cfg.raw.get("video")
    if not isinstance(video, dict):
        raise InputFileError(toml_path, "no [video] table: name one video per camera, e.g. "
                                        "[video] files = { cam1 = \"video/cam1.avi\", ... }", field="video")
    files = video.get("files")
    if not isinstance(files, dict) or not files:
        raise InputFileError(toml_path, "expected a table of camera = \"path\" pairs", field="video.files")
    for cam, f in files.items():
        if not isinstance(f, str) or not f:
            raise InputFileError(toml_path, f"expected a path string, got {f!r}", field=f"video.files.{cam}")
    out = dict(VIDEO_DEFAULTS)
    for key in VIDEO_DEFAULTS:
        if key in video:
            out[key] = video[key]
    thr = out["threshold"]
    if isinstance(thr, bool) or not (isinstance(thr, (int, float)) or thr in ("auto", "otsu", "adaptive")):
        raise InputFileError(toml_path, f"expected \"auto\", \"otsu\", \"adaptive\" or a grey level, got {thr!r}",
                             field="video.threshold")
    for key in ("min_area_px", "max_area_px", "min_roundness", "max_jump_px", "max_residual_px"):
        v = out[key]
        if isinstance(v, bool) or not isinstance(v, (int, float)) or v < 0:
            raise InputFileError(toml_path, f"expected a non-negative number, got {v!r}", field=f"video.{key}")
    if out["overlay"] not in (True, False, "png", "avi"):
        raise InputFileError(toml_path, f"expected true, false or \"png\", got {out['overlay']!r}",
                             field="video.overlay")
    out["files"] = dict(files)
    out["roi"] = video.get("roi", {})
    out["mask"] = video.get("mask", {})
    out["seed"] = video.get("seed")
    for key in ("roi", "mask"):
        if not isinstance(out[key], dict):
            raise InputFileError(toml_path, "expected a table camera = value", field=f"video.{key}")
    return out


def _seed_from_toml(seed, toml_path, markers):
    """``[video.seed]`` -> rows (frame, camera, marker, u, v)."""
    if seed is None:
        return None
    if not isinstance(seed, dict):
        raise InputFileError(toml_path, "expected a table with frame and camera = { marker = [u, v] }",
                             field="video.seed")
    frame = seed.get("frame", 0)
    if isinstance(frame, bool) or not isinstance(frame, int) or frame < 0:
        raise InputFileError(toml_path, f"expected a frame number, got {frame!r}", field="video.seed.frame")
    rows = []
    for cam, per in seed.items():
        if cam == "frame":
            continue
        if not isinstance(per, dict):
            raise InputFileError(toml_path, "expected { marker = [u, v] }", field=f"video.seed.{cam}")
        for mk, uv in per.items():
            if (not isinstance(uv, list) or len(uv) != 2
                    or not all(isinstance(x, (int, float)) and not isinstance(x, bool) for x in uv)):
                raise InputFileError(toml_path, f"expected [u, v] pixels, got {uv!r}", field=f"video.seed.{cam}.{mk}")
            if mk not in markers:
                raise InputFileError(toml_path, f"unknown marker {mk!r}; [tool] markers are {list(markers)}",
                                     field=f"video.seed.{cam}.{mk}")
            rows.append((frame, cam, mk, float(uv[0]), float(uv[1])))
    return rows


# --------------------------------------------------------------------- detection

def _camera_options(vcfg, cam, folder, toml_path, size):
    import cv2

    roi = vcfg["roi"].get(cam)
    if roi is not None:
        if (not isinstance(roi, list) or len(roi) != 4
                or not all(isinstance(x, (int, float)) and not isinstance(x, bool) for x in roi)):
            raise InputFileError(toml_path, f"expected [x, y, width, height] pixels, got {roi!r}",
                                 field=f"video.roi.{cam}")
    mask = None
    mpath = vcfg["mask"].get(cam)
    if mpath is not None:
        p = folder / str(mpath)
        img = cv2.imread(str(p), cv2.IMREAD_GRAYSCALE)
        if img is None:
            raise InputFileError(p, f"cannot read the mask image of camera {cam}")
        if (img.shape[1], img.shape[0]) != tuple(size):
            raise InputFileError(p, f"mask of {img.shape[1]} x {img.shape[0]} px, camera {cam}'s video is "
                                    f"{size[0]} x {size[1]} px")
        mask = img > 0
    return roi, mask


def _detect_camera(reader, *, detect_opts, roi, mask, sample, counter, lock, stop):
    """Blobs of every frame of one camera, in one decoding pass.

    The static-reflection mask comes from the same pass: the bright pixels of the frames in
    ``sample`` (indices spread over the video) are counted, and after the pass blobs whose
    centroid falls on a pixel bright in most of them are dropped (no seeking, which costs a
    decode from the previous key frame on most codecs).
    """
    from mocap.video.detect import bright_pixels

    dets = []
    count, n_sampled = None, 0
    sample = set(int(i) for i in sample)
    thr = detect_opts["threshold"]
    for t, frame in enumerate(reader.frames()):
        if stop.is_set():
            raise _Cancelled()
        b = detect_blobs(frame, roi=roi, mask=mask, **detect_opts)
        dets.append(b.centroids)
        if t in sample:
            binary, _ = bright_pixels(frame, threshold="auto" if thr in ("otsu", "adaptive") else thr)
            count = binary.astype(np.uint16) // 255 if count is None else count + binary // 255
            n_sampled += 1
        with lock:
            counter[0] += 1
    refl = None
    if n_sampled:
        refl = static_reflection_mask_from_counts(count, n_sampled, min_fraction=REFLECTION_MIN_FRACTION)
        if refl.any():
            H, W = refl.shape
            for t, d in enumerate(dets):
                if len(d):
                    iu = np.clip(np.rint(d[:, 0]).astype(int), 0, W - 1)
                    iv = np.clip(np.rint(d[:, 1]).astype(int), 0, H - 1)
                    dets[t] = d[~refl[iv, iu]]
    return dets, refl


def _run_parallel(jobs, total, progress, workers, offset=0):
    """Run ``jobs`` (callables taking (counter, lock, stop)) in threads; report progress from here.

    When one job fails the others are stopped at their next frame, and the first real error
    (not a cancellation) is raised.
    """
    counter = [0]
    lock = threading.Lock()
    stop = threading.Event()
    with ThreadPoolExecutor(max_workers=max(1, workers)) as pool:
        futs = [pool.submit(job, counter, lock, stop) for job in jobs]
        try:
            while True:
                done = [f for f in futs if f.done()]
                if any(f.exception() is not None for f in done):
                    stop.set()
                if progress is not None and not stop.is_set():
                    progress(offset + counter[0], total)
                if len(done) == len(futs):
                    break
                time.sleep(0.05)
        except BaseException:
            stop.set()
            raise
    errors = [f.exception() for f in futs if f.exception() is not None]
    real = [e for e in errors if not isinstance(e, _Cancelled)]
    if real:
        raise real[0]
    if errors:
        raise errors[0]
    return [f.result() for f in futs]


# ------------------------------------------------------------------------ trial

def digitize_trial(
    trial_dir,
    *,
    progress=None,
    overlay=None,
    output=None,
    threshold=None,
    min_area_px=None,
    max_area_px=None,
    min_roundness=None,
    max_jump_px=None,
    max_residual_px=None,
    reflection_mask=None,
    seed_labels=None,
    marker_spacing_m=None,
    workers: int | None = None,
    return_report: bool = False,
    overwrite: bool = False,
):
    """Digitise a trial's videos into ``points2d.csv``.

    Parameters
    ----------
    trial_dir : path-like
        Folder with ``trial.toml`` (its ``[video]`` table, see the module notes).
    progress : callable, optional
        ``progress(frames_done, frames_total)``, called from the calling thread several times
        a second; frames are camera frames (a four-camera, 1000-frame trial has 4000, twice
        that with the overlay pass).
    overlay : bool or "png", optional
        Write ``out/overlay/<camera>.avi`` (MJPG) or PNG folders. Default from
        ``[video] overlay`` (true).
    output : path-like, optional
        Where to write the 2D points (default ``trial_dir/points2d.csv``); False = do not
        write any file.
    threshold, min_area_px, max_area_px, min_roundness
        Detection options (:func:`mocap.video.detect.detect_blobs`), overriding ``[video]``.
    max_jump_px : float, optional
        Tracking gate (:func:`mocap.video.tracking.link_tracks`).
    max_residual_px : float, optional
        Labelling gate (:func:`mocap.video.tracking.label_across_cameras`).
    reflection_mask : bool, optional
        Mask static reflections (default false; see the module notes).
    seed_labels : optional
        Clicks, as :func:`mocap.video.tracking.label_across_cameras` takes them (rows
        ``(frame, camera, marker, u, v)`` or a dict for frame 0); default ``[video.seed]``.
    marker_spacing_m : float, optional
        Known T1-T2 distance for the check; default ``[tool] marker_spacing_m`` if present.
    workers : int, optional
        Threads (default: one per camera, at most the CPU count).
    return_report : bool
        Also return the report dict (what ``out/digitize.json`` holds).
    overwrite : bool
        Replace an existing ``points2d.csv`` (an input of the trial's pipeline). Without
        it an existing file is refused before any video is decoded.

    Returns
    -------
    Observations2D or (Observations2D, dict)
        Cameras in calibration order (those with a video), markers from ``[tool] markers``,
        frames ``0 .. n_frames - 1`` (video frames).

    Raises
    ------
    InputFileError
        Missing or bad ``trial.toml`` entries, missing/undecodable videos, videos that
        differ in length or rate, cameras not in the calibration; ``points2d.csv`` exists
        and ``overwrite`` is false.

    Notes
    -----
    The outputs are published together (:func:`_publish`): the overlays, ``digitize.json``
    and ``points2d.csv`` are written into a staging folder ``out/.staging-<host>-<pid>/``
    (``points2d.csv`` into a temporary file beside it) and renamed into place only when
    all are written, the overlay folder as a whole. An interrupted or failed digitisation
    leaves the previous outputs as they were. Without overlays, the overlays of an earlier
    digitisation are removed: they showed other detections.
    MocapValueError
        No marker could be labelled.
    """
    from mocap.io.atomic import write_json_atomic
    from mocap.io.points2d import write_points2d
    from mocap.io.trial import read_trial
    from mocap.io.video import check_videos, open_video

    folder = Path(trial_dir)
    cfg = read_trial(folder)
    toml_path = folder / "trial.toml"
    if not toml_path.is_file():
        raise InputFileError(toml_path, "not found: digitising needs a trial.toml with a [video] table")
    vcfg = _video_config(cfg, toml_path)
    overrides = dict(threshold=threshold, min_area_px=min_area_px, max_area_px=max_area_px,
                     min_roundness=min_roundness, max_jump_px=max_jump_px, max_residual_px=max_residual_px,
                     reflection_mask=reflection_mask, overlay=overlay)
    vcfg.update({k: v for k, v in overrides.items() if v is not None})
    points_path = folder / "points2d.csv" if output is None else Path(output)
    if output is not False and not overwrite:
        refuse_existing_points(points_path)
    names, cams = _video_cameras(cfg, vcfg, toml_path)
    readers = {c: open_video(folder / vcfg["files"][c], label=c) for c in names}
    n_frames, fps = check_videos(readers, rate_hz=cfg.rate_hz, where=toml_path)
    if fps is not None and abs(fps - cfg.rate_hz) > 1e-3 * cfg.rate_hz:
        warnings.warn(f"{toml_path}: videos are at {fps:g} fps but rate_hz = {cfg.rate_hz:g}; points2d.csv frames "
                      "are video frames, so set rate_hz to the video rate", MocapWarning, stacklevel=2)
    markers = tuple(cfg.tool_markers)
    if marker_spacing_m is None:
        marker_spacing_m = _tool_marker_spacing(cfg, toml_path)
    if seed_labels is None:
        seed_labels = _seed_from_toml(vcfg["seed"], toml_path, markers)
    workers = workers or min(len(names), os.cpu_count() or 1)
    do_overlay = vcfg["overlay"]
    total = n_frames * len(names) * (2 if do_overlay else 1)

    detections, per_cam = _detect_cameras(readers, names, vcfg, folder, toml_path, n_frames, total, progress,
                                          workers)
    tracks = [link_tracks(detections[c], max_jump_px=float(vcfg["max_jump_px"]), min_length=2) for c in names]
    trocar = cfg.trocar if isinstance(cfg.trocar, tuple) else None
    # Labelling triangulates with DLT cameras: a lens-distorted camera's tracks are mapped to its
    # ideal pinhole first, and the labelled observations back to the observed pixels.
    ideal = [cams.lenses[ci].undistort_pixels(t) if cams.lenses[ci] is not None else t for ci, t in enumerate(tracks)]
    lab = label_across_cameras(ideal, cams.dlt, markers=markers, camera_names=names, frames=np.arange(n_frames),
                               marker_spacing_m=marker_spacing_m, seed_labels=seed_labels,
                               max_residual_px=float(vcfg["max_residual_px"]), trocar_m=trocar)
    if cams.has_distortion:
        from dataclasses import replace

        lab = replace(lab, observations=replace(lab.observations, uv=cams.distort(lab.observations.uv)))
    obs = lab.observations
    seen = obs.seen                                                       # (C, T, M)
    if not seen.any():
        hint = "the threshold and the calibration"
        if do_overlay and output is not False:       # show the user what was detected
            with _staging(cfg.out) as staging:
                write_overlays(readers, obs, detections, staging / "overlay", fps=fps or cfg.rate_hz,
                               fmt="png" if do_overlay == "png" else "avi", workers=workers)
                _swap_overlays(staging, cfg.out)
            hint += f", and the detections drawn in {cfg.out / 'overlay'}"
        raise MocapValueError(f"{folder}: no marker could be labelled in any camera; check {hint}")
    for ci, c in enumerate(names):
        if not seen[ci].any():
            warnings.warn(f"camera {c}: no marker labelled (blobs not consistent with the other cameras); check "
                          "its calibration, threshold or region of interest", MocapWarning, stacklevel=2)
    from mocap.synth.session import truth_visibility

    report = _digitize_report(readers, names, detections, per_cam, tracks, lab, vcfg, n_frames, fps,
                              marker_spacing_m, seed_labels,
                              truth_visibility(folder, cameras=names, markers=markers, n_frames=n_frames))

    if output is not False:
        with _staging(cfg.out) as staging:
            if do_overlay:
                write_overlays(readers, obs, detections, staging / "overlay", fps=fps or cfg.rate_hz,
                               fmt="png" if do_overlay == "png" else "avi", progress=progress, total=total,
                               offset=n_frames * len(names), workers=workers)
            write_json_atomic(staging / "digitize.json", report)
            with _beside(points_path) as points_tmp:
                write_points2d(obs, points_tmp)
                _publish(staging, cfg.out, points_tmp, points_path)
    if progress is not None and not (do_overlay and output is not False):
        progress(total, total)
    return (obs, report) if return_report else obs


def refuse_existing_points(path) -> None:
    """Digitising never replaces a ``points2d.csv`` (the trial's input) unless asked to."""
    path = Path(path)
    if path.exists():
        raise InputFileError(path, "exists and digitising would replace it (it is the input of the trial's "
                                   "pipeline); pass --overwrite to replace it (overwrite=True from Python)")


@contextlib.contextmanager
def _staging(out: Path):
    """A fresh staging folder ``out/.staging-<host>-<pid>`` (named as the runner's, so that
    ``mocap run`` removes one that a killed digitisation left), removed on exit."""
    import shutil
    import socket

    from mocap.pipeline.runner import STAGING_PREFIX

    folder = Path(out) / f"{STAGING_PREFIX}{socket.gethostname()}-{os.getpid()}"
    shutil.rmtree(folder, ignore_errors=True)
    folder.mkdir(parents=True)
    try:
        yield folder
    finally:
        shutil.rmtree(folder, ignore_errors=True)


@contextlib.contextmanager
def _beside(path: Path):
    """A temporary file name beside ``path`` (same folder, so a rename publishes it), removed on exit
    if it was not renamed."""
    tmp = path.parent / f".{path.name}.digitize-{os.getpid()}.tmp"
    try:
        yield tmp
    finally:
        tmp.unlink(missing_ok=True)


def _swap_overlays(staging: Path, out: Path) -> None:
    """Replace ``out/overlay`` by ``staging/overlay`` as a whole (no overlay staged: remove it).

    Two renames: the previous folder into the staging folder, the new one into its place; an
    interruption between them puts the previous folder back.
    """
    new, dst, previous = staging / "overlay", out / "overlay", staging / ".overlay-previous"
    if dst.exists():
        os.replace(dst, previous)
    try:
        if new.exists():
            os.replace(new, dst)
    except BaseException:
        if previous.exists() and not dst.exists():
            os.replace(previous, dst)
        raise


def _publish(staging: Path, out: Path, points_tmp: Path, points_path: Path) -> None:
    """Rename a digitisation's staged outputs into place: the overlays (as a whole),
    ``digitize.json``, then ``points2d.csv``, the input of the pipeline, last."""
    _swap_overlays(staging, out)
    os.replace(staging / "digitize.json", out / "digitize.json")
    points_path.parent.mkdir(parents=True, exist_ok=True)
    os.replace(points_tmp, points_path)


def _video_cameras(cfg, vcfg, toml_path):
    """Names (calibration order) and :class:`CameraSet` of the cameras that have a video."""
    from mocap.camera.cameraset import CameraSet

    cams_all = CameraSet.for_trial(cfg)    # video pixels are upper-left: a lower-left DLTdv file is converted
    missing = [c for c in vcfg["files"] if c not in cams_all.names]
    if missing:
        raise InputFileError(toml_path, f"camera {missing[0]!r} is not in the calibration {cfg.calibration} "
                                        f"(it has {', '.join(cams_all.names)})", field=f"video.files.{missing[0]}")
    names = [c for c in cams_all.names if c in vcfg["files"]]
    if len(names) < 2:
        raise InputFileError(toml_path, "at least two cameras' videos are needed to label and triangulate markers",
                             field="video.files")
    return names, cams_all.subset(names)


def _tool_marker_spacing(cfg, toml_path) -> float | None:
    """``[tool] marker_spacing_m`` of trial.toml (metres), None when absent."""
    tool = cfg.raw.get("tool", {}) if isinstance(cfg.raw.get("tool", {}), dict) else {}
    sp = tool.get("marker_spacing_m")
    if sp is None:
        return None
    if isinstance(sp, bool) or not isinstance(sp, (int, float)) or not sp > 0:
        raise InputFileError(toml_path, f"expected a positive distance in metres, got {sp!r}",
                             field="tool.marker_spacing_m")
    return float(sp)


def _detect_cameras(readers, names, vcfg, folder, toml_path, n_frames, total, progress, workers):
    """Blobs of every frame of every camera (threads), and per camera its ROI, mask and masked pixels."""
    detect_opts = {k: vcfg[k] for k in _DETECT_KEYS}
    per_cam = {}
    for c in names:
        roi, mask = _camera_options(vcfg, c, folder, toml_path, readers[c].info.size)
        per_cam[c] = {"roi": roi, "mask": mask}
    sample = (np.unique(np.linspace(0, n_frames - 1, min(MASK_SAMPLE_FRAMES, n_frames)).round().astype(int))
              if vcfg["reflection_mask"] and n_frames >= 3 else [])

    def job(c):
        return lambda counter, lock, stop: _detect_camera(
            readers[c], detect_opts=detect_opts, roi=per_cam[c]["roi"], mask=per_cam[c]["mask"], sample=sample,
            counter=counter, lock=lock, stop=stop)

    results = _run_parallel([job(c) for c in names], total, progress, workers)
    detections = {c: r[0] for c, r in zip(names, results)}
    for c, r in zip(names, results):
        per_cam[c]["n_masked"] = int(r[1].sum()) if r[1] is not None else 0
    return detections, per_cam


def sightings_summary(seen, truth=None) -> dict:
    """How many marker sightings were found, and over which denominator.

    Parameters
    ----------
    seen : ndarray of bool, shape (C, T, M)
        The labelled observations.
    truth : (ndarray of bool, shape (C, T, M), Path), optional
        Which sightings were visible and the file that says so (a synthetic trial's truth,
        :func:`mocap.synth.session.truth_visibility`).

    Returns
    -------
    dict
        ``found`` and ``slots`` (cameras x frames x markers, the occluded sightings
        included: a video alone cannot tell an occluded marker from a missed one), and with
        the truth ``visible`` (its visible sightings), ``found_visible`` (those found),
        ``found_share`` = found_visible / visible, ``found_not_visible`` (found where the
        truth says occluded) and ``visibility_from``; without it ``found_share`` = found / slots.
        ``denominator`` says which (``"visible"`` or ``"slots"``).
    """
    seen = np.asarray(seen, dtype=bool)
    out = {"found": int(seen.sum()), "slots": int(seen.size)}
    if truth is None:
        out.update(found_share=out["found"] / max(out["slots"], 1), denominator="slots", visibility_from=None)
        return out
    vis, path = truth
    n_vis = int(vis.sum())
    out.update(visible=n_vis, found_visible=int((seen & vis).sum()), found_not_visible=int((seen & ~vis).sum()),
               denominator="visible", visibility_from=str(path))
    out["found_share"] = out["found_visible"] / n_vis if n_vis else None
    return out


def _digitize_report(readers, names, detections, per_cam, tracks, lab, vcfg, n_frames, fps, marker_spacing_m,
                     seed_labels, truth=None) -> dict:
    """What ``out/digitize.json`` holds: per camera detections and tracks, the labelling and
    the sightings found (:func:`sightings_summary`)."""
    markers = lab.observations.markers
    seen = lab.observations.seen
    cams_report = {}
    for ci, c in enumerate(names):
        k = np.array([len(d) for d in detections[c]])
        cams_report[c] = {
            "file": str(readers[c].path),
            "n_frames": int(readers[c].info.n_frames),
            "fps": readers[c].info.fps,
            "size_px": list(readers[c].info.size),
            "masked_reflection_px": per_cam[c]["n_masked"],
            "frames_without_blobs": int(np.sum(k == 0)),
            "frames_with_more_blobs_than_markers": int(np.sum(k > len(markers))),
            "blobs_per_frame_mean": float(k.mean()) if k.size else 0.0,
            "tracks": int(tracks[ci].shape[1]),
            "tracks_dropped": int(np.sum(lab.track_labels[ci] < 0)),
            "seen_share": {m: float(seen[ci, :, j].mean()) for j, m in enumerate(markers)},
        }
    return {
        "format": "mocap.digitize/1",
        "n_frames": int(n_frames),
        "fps": fps,
        "markers": list(markers),
        "options": {k: vcfg[k] for k in VIDEO_DEFAULTS},
        "cameras": cams_report,
        "labelling": {
            "groups": lab.n_groups,
            "dropped_tracks": lab.n_dropped_tracks,
            "dropped_observations": lab.n_dropped_observations,
            "marker_spacing_m": lab.spacing_m,
            "expected_spacing_m": marker_spacing_m,
            "seeded": bool(seed_labels),
        },
        "sightings": sightings_summary(seen, truth),
    }


def write_overlays(readers, obs: Observations2D, detections, folder, *, fps, fmt="avi", progress=None, total=None,
                   offset=0, workers=1):
    """Write one overlay per camera: every blob (grey crosses) and the labelled markers.

    Parameters
    ----------
    readers : dict of str -> VideoReader
    obs : Observations2D
        Labelled markers (cameras named as in ``readers``).
    detections : dict of str -> list of (K_t, 2) arrays, optional
    folder : path-like
        ``<folder>/<camera>.avi`` (MJPG) or ``<folder>/<camera>/`` PNG files.
    """
    from mocap.io.video import draw_overlay, write_image_sequence, write_video

    folder = Path(folder)
    names = list(readers)

    def job(c):
        ci = obs.cameras.index(c)

        def run(counter, lock, stop):
            def frames():
                for t, frame in enumerate(readers[c].frames()):
                    if stop.is_set():
                        raise _Cancelled()
                    dets = detections[c][t] if detections is not None else None
                    yield draw_overlay(frame, points=obs.uv[ci, t], names=obs.markers, detections=dets,
                                       text=f"{c}  frame {obs.frames[t]}")
                    with lock:
                        counter[0] += 1
            if fmt == "png":
                write_image_sequence(folder / c, frames())
            else:
                write_video(folder / f"{c}.avi", frames(), fps=fps, codec="MJPG")
        return run

    total = total if total is not None else offset + sum(r.n_frames for r in readers.values())
    _run_parallel([job(c) for c in names], total, progress, workers, offset=offset)


# ------------------------------------------------------------------ calibration

def _average_frames(reader, n_average):
    frames = reader.sample(n_average) if reader.n_frames > 1 else list(reader.frames())
    acc = np.zeros(frames[0].shape, np.float64)
    for f in frames:
        acc += f
    return (acc / len(frames)).astype(np.float32), frames[0].dtype


def _follow_control_points(reader, ref_uv, *, detect, gate_px=None):
    """The labelled control points ``ref_uv`` (M, 2) found again in every frame of ``reader``.

    The object is static: in each frame, each labelled point takes the nearest blob centroid
    within ``gate_px`` (default half the smallest distance between two labelled points,
    at most 10 px, at least 1.5 px), or NaN when none is that close.

    Returns
    -------
    ndarray, shape (T, M, 2)
    """
    ref = np.asarray(ref_uv, dtype=float)
    known = np.isfinite(ref).all(axis=1)
    if gate_px is None:
        pts = ref[known]
        d = np.linalg.norm(pts[:, None] - pts[None], axis=-1) + np.diag(np.full(len(pts), np.inf))
        gate_px = float(np.clip(0.5 * d.min(), 1.5, 10.0)) if len(pts) > 1 else 10.0
    out = []
    for frame in reader.frames():
        cents = np.asarray(detect(frame).centroids, dtype=float).reshape(-1, 2)
        uv = np.full(ref.shape, np.nan)
        if len(cents) and known.any():
            d = np.linalg.norm(ref[known][:, None] - cents[None], axis=-1)          # (M_known, B)
            j = np.argmin(d, axis=1)
            near = d[np.arange(len(j)), j] <= gate_px
            rows = np.flatnonzero(known)[near]
            uv[rows] = cents[j[near]]
        out.append(uv)
    return np.array(out).reshape(-1, *ref.shape)


def digitize_calibration(
    calib_dir,
    *,
    files=None,
    object_path=None,
    seed=None,
    initial_calibration=None,
    threshold="auto",
    min_area_px: int = 3,
    max_area_px: int = 20000,
    min_roundness: float = 0.5,
    up=(0.0, 0.0, 1.0),
    n_average: int = 25,
    output=None,
    overlay: bool = True,
    progress=None,
    overwrite: bool = False,
    every_frame: bool = True,
) -> Observations2D:
    """Digitise the calibration object's markers, one video or image per camera.

    The markers are labelled once, on the average of ``n_average`` frames (low noise), and
    then, with ``every_frame``, found again in every frame of the video (the nearest blob to
    each labelled point), so ``points2d.csv`` holds one row per frame: ``mocap calibrate``
    averages them, and the wand refinement weights each mean by √(frames seen).

    Parameters
    ----------
    calib_dir : path-like
        The session's ``calib/`` folder.
    files : dict of str -> path, optional
        Camera name to a video, image folder or image (relative to ``calib_dir``). Default:
        every video or image in ``calib_dir/video/`` (camera = file stem), in name order.
    object_path : path-like, optional
        Control points (default ``calib_dir/object.csv``, else the shipped 1 m cube).
    seed : dict, optional
        ``{camera: {point: (u, v)}}`` approximate clicks; one point per camera (not on the
        vertical axis through the object's centre, e.g. ``P1``) resolves the cube's symmetry;
        six or more give a DLT to match the rest.
    initial_calibration : CameraSet or path-like, optional
        A previous calibration: its projections label the blobs (no seed needed).
    threshold, min_area_px, max_area_px, min_roundness
        Detection options (:func:`mocap.video.detect.detect_blobs`) on the averaged frame.
    up : array_like, shape (3,)
        The object's vertical axis (the cube's +z).
    n_average : int
        Frames averaged (spread over the video) for the labelling; the object must not move.
    output : path-like or False, optional
        Default ``calib_dir/points2d.csv``; False = no files.
    overlay : bool
        Write ``calib_dir/overlay/<camera>.png`` with the labelled points.
    progress : callable, optional
        ``progress(cameras_done, cameras_total)``.
    overwrite : bool
        Replace an existing ``points2d.csv`` (the input of ``mocap calibrate``); without it
        an existing file is refused before any image is read.
    every_frame : bool
        Detect the labelled markers in every frame (default); False: one row, the averaged
        frame's points (frame 0), as before.

    Returns
    -------
    Observations2D
        Frames 0 … T−1 (T the longest video; one frame for images or without
        ``every_frame``), cameras in ``files`` order, markers in object order; NaN for points
        not found.

    Raises
    ------
    InputFileError
        No files, unreadable files, unknown cameras in the seed or the initial calibration;
        ``points2d.csv`` exists and ``overwrite`` is false.
    MocapValueError
        A camera whose blobs cannot be labelled (message says what to add: a seed, an ROI).
    """
    import cv2

    from mocap.camera.cameraset import CameraSet
    from mocap.io.calibration import default_object_path, read_object
    from mocap.io.points2d import write_points2d
    from mocap.io.video import IMAGE_SUFFIXES, draw_overlay, open_video

    calib_dir = Path(calib_dir)
    if output is not False and not overwrite:
        refuse_existing_points(calib_dir / "points2d.csv" if output is None else Path(output))
    if object_path is None:
        object_path = calib_dir / "object.csv"
        if not object_path.is_file():
            object_path = default_object_path()
    names_pts, X = read_object(object_path)
    if files is None:
        vdir = calib_dir / "video"
        if not vdir.is_dir():
            raise InputFileError(vdir, "no calibration videos: put one video or image per camera here "
                                       "(file name = camera name; from Python, digitize_calibration(files=...) may name them instead)")
        entries = sorted(p for p in vdir.iterdir() if not p.name.startswith(".")
                         and (p.is_dir() or p.suffix.lower() in IMAGE_SUFFIXES
                              or p.suffix.lower() in (".avi", ".mkv", ".mp4", ".mov")))
        files = {p.stem if p.is_file() else p.name: p.relative_to(calib_dir) for p in entries}
        if not files:
            raise InputFileError(vdir, "no videos or images found")
    files = {str(c): (calib_dir / p) for c, p in files.items()}
    init = None
    if initial_calibration is not None:
        init = (initial_calibration if isinstance(initial_calibration, CameraSet)
                else CameraSet.load(initial_calibration))
        unknown = [c for c in files if c not in init.names]
        if unknown:
            where = None if isinstance(initial_calibration, CameraSet) else initial_calibration
            raise InputFileError(where, f"camera {unknown[0]!r} is not in the initial calibration "
                                        f"(it has {', '.join(init.names)})")
    seed = seed or {}
    for c in seed:
        if c not in files:
            raise MocapValueError(f"seed for camera {c!r}, which has no calibration video (cameras: {list(files)})")
    cams = list(files)
    per_camera = []
    overlays = {}

    def detect(frame):
        return detect_blobs(frame, threshold=threshold, min_area_px=min_area_px, max_area_px=max_area_px,
                            min_roundness=min_roundness)

    for ci, c in enumerate(cams):
        reader = open_video(files[c], label=c)
        img, dtype = _average_frames(reader, n_average)
        blobs = detect(img)
        try:
            ref = label_control_points(
                blobs.centroids, X, names=names_pts, seed=seed.get(c), up=up,
                initial_dlt=init.dlt[init.names.index(c)] if init is not None else None)
        except MocapValueError as exc:
            raise MocapValueError(f"calibration camera {c} ({files[c]}): {exc}") from None
        if every_frame and reader.n_frames > 1:
            per_camera.append(_follow_control_points(reader, ref, detect=detect))
        else:
            per_camera.append(np.asarray(ref, dtype=float)[None])
        if overlay:
            shown = np.clip(img, 0, 255).astype(np.uint8) if dtype == np.uint8 else img
            overlays[c] = draw_overlay(shown, points=ref, names=names_pts, detections=blobs.centroids,
                                       text=f"{c}  calibration")
        if progress is not None:
            progress(ci + 1, len(cams))
    T = max(len(a) for a in per_camera)
    uv = np.full((len(cams), T, len(X), 2), np.nan)
    for ci, a in enumerate(per_camera):
        uv[ci, :len(a)] = a
    obs = Observations2D(tuple(cams), tuple(names_pts), np.arange(T), uv)
    if output is not False:
        write_points2d(obs, calib_dir / "points2d.csv" if output is None else Path(output))
        if overlay:
            from mocap.io.atomic import atomic_write

            for c, im in overlays.items():
                ok, buf = cv2.imencode(".png", im)
                if ok:
                    with atomic_write(calib_dir / "overlay" / f"{c}.png", "wb", newline=None, encoding=None) as fh:
                        fh.write(buf.tobytes())
    return obs
