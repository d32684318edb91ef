"""Videos and image sequences: validated reading, atomic writing, overlays for checking.

Reading
    :func:`open_video` opens a video file (anything FFmpeg in OpenCV decodes: ``.avi``,
    ``.mkv``, ``.mp4``, ...), a folder of images (``.png``/``.tif``/``.bmp``/``.jpg``/``.pgm``
    files sorted by the numbers in their names; 16-bit PNG/TIFF kept as ``uint16``) or one
    image, and yields grey frames. Problems (missing file, nothing OpenCV can decode, a video
    shorter than its header says) are :class:`~mocap.core.errors.InputFileError` naming the file.
    :func:`check_videos` refuses cameras whose videos differ in frame count or rate, naming
    every file involved.
Writing
    :func:`write_video` writes grey or colour frames under a temporary name in the target
    folder and renames it onto the target when complete (``os.replace``), so a failed run
    leaves no half video. The default codec is **FFV1** (lossless, in ``.avi`` or ``.mkv``):
    a lossy codec (MJPG, MPEG-4) moves the intensity centroid of a small blurred marker by
    several hundredths of a pixel, enough to matter for tests that compare with the
    truth at ≪ 0.1 px. ``codec="GREY"`` (raw 8-bit, lossless, ~2x larger, ~10x faster to
    decode) suits benchmarks; ``codec="MJPG"`` suits overlays (small, fast, for the eye).
    :func:`write_image_sequence` writes numbered PNG files into a folder, built beside the
    target and renamed onto it.
Overlays
    :func:`draw_overlay` draws the raw detections (small grey crosses) and the labelled
    markers (coloured circles with their names) on a frame, for checking a digitisation.
"""

from __future__ import annotations

import contextlib
import os
import re
import shutil
import tempfile
from dataclasses import dataclass
from pathlib import Path
from typing import Iterator

import numpy as np

from ..core.errors import InputFileError, MocapValueError

IMAGE_SUFFIXES = (".png", ".tif", ".tiff", ".bmp", ".jpg", ".jpeg", ".pgm", ".ppm")
#: Codec written for each suffix by default.
DEFAULT_CODECS = {".avi": "FFV1", ".mkv": "FFV1", ".mp4": "mp4v", ".mov": "mp4v"}
#: Relative tolerance when comparing frame rates of several cameras.
FPS_RTOL = 1e-3


def _capture(path):
    """An FFmpeg capture decoding on one thread: :mod:`mocap.pipeline.digitize` runs one camera per
    thread, and FFmpeg's own frame threads cost more than they give on small or raw frames
    (raw 8-bit 1280 x 1024: 0.4 ms a frame on one thread, 2.7 ms with the default threads)."""
    import cv2

    _quiet_opencv(cv2)
    return cv2.VideoCapture(str(path), cv2.CAP_FFMPEG, [cv2.CAP_PROP_N_THREADS, 1])


def _quiet_opencv(cv2):
    """OpenCV logs decoder warnings on stderr; our own one-line errors say what is wrong."""
    try:
        cv2.utils.logging.setLogLevel(cv2.utils.logging.LOG_LEVEL_ERROR)
    except AttributeError:  # pragma: no cover - builds without the logging module
        pass


def _natural_key(p: Path):
    return [int(s) if s.isdigit() else s.lower() for s in re.split(r"(\d+)", p.name)]


def _to_grey(frame: np.ndarray) -> np.ndarray:
    import cv2

    if frame.ndim == 2:
        return frame
    if frame.ndim == 3 and frame.shape[2] == 1:
        return frame[:, :, 0]
    if frame.ndim == 3 and frame.shape[2] == 3:
        return cv2.cvtColor(frame, cv2.COLOR_BGR2GRAY)
    if frame.ndim == 3 and frame.shape[2] == 4:
        return cv2.cvtColor(frame, cv2.COLOR_BGRA2GRAY)
    raise MocapValueError(f"unexpected frame shape {frame.shape}")


@dataclass(frozen=True)
class VideoInfo:
    """What a video or image sequence holds.

    Attributes
    ----------
    path : Path
    kind : {"video", "images", "image"}
    n_frames : int
    fps : float or None
        Frames per second from the container; None for images.
    size : (int, int)
        (width, height), pixels.
    """

    path: Path
    kind: str
    n_frames: int
    fps: float | None
    size: tuple


class VideoReader:
    """Grey frames of one video, image folder or image; use :func:`open_video`.

    Iterating yields ``(H, W)`` uint8 (or uint16 for 16-bit images) frames, first to last.
    A reader can be iterated several times (each pass re-opens the file).
    """

    def __init__(self, path, *, label: str | None = None):
        self.path = Path(path)
        self.label = label
        self._files: list[Path] | None = None
        self._raw_grey = False
        self.info = self._probe()

    # ------------------------------------------------------------------ probing
    def _who(self) -> str:
        return f" (camera {self.label})" if self.label else ""

    def _probe(self) -> VideoInfo:
        import cv2

        p = self.path
        if p.is_dir():
            files = sorted((f for f in p.iterdir()
                            if f.suffix.lower() in IMAGE_SUFFIXES and not f.name.startswith(".")), key=_natural_key)
            if not files:
                raise InputFileError(p, f"no image files ({', '.join(IMAGE_SUFFIXES)}) in this folder{self._who()}")
            self._files = files
            first = self._imread(files[0])
            return VideoInfo(p, "images", len(files), None, (first.shape[1], first.shape[0]))
        if not p.exists():
            raise InputFileError(p, f"video not found{self._who()}; check [video] files in trial.toml")
        if p.suffix.lower() in IMAGE_SUFFIXES:
            self._files = [p]
            first = self._imread(p)
            return VideoInfo(p, "image", 1, None, (first.shape[1], first.shape[0]))
        cap = _capture(p)
        try:
            if not cap.isOpened():
                raise InputFileError(p, f"cannot be opened as a video{self._who()} (not a video file, or a codec "
                                        "OpenCV's FFmpeg cannot decode; FFV1 .avi and PNG folders always work)")
            ok, frame = cap.read()
            if not ok or frame is None:
                raise InputFileError(p, f"no frame could be decoded{self._who()} (empty or damaged video)")
            n = int(round(cap.get(cv2.CAP_PROP_FRAME_COUNT)))
            fps = float(cap.get(cv2.CAP_PROP_FPS))
        finally:
            cap.release()
        grey = _to_grey(frame)
        # Grey streams can be returned without OpenCV's BGR conversion (several times faster);
        # check on the first frame that the unconverted frame really is the grey image.
        raw = _capture(p)
        try:
            raw.set(cv2.CAP_PROP_CONVERT_RGB, 0)
            ok, rf = raw.read()
            self._raw_grey = bool(ok and rf is not None and rf.shape == grey.shape and rf.dtype == grey.dtype
                                  and np.array_equal(rf, grey))
        finally:
            raw.release()
        if n <= 0:
            n = sum(1 for _ in self._iter_video())
        if not fps > 0:
            fps = None
        return VideoInfo(p, "video", n, fps, (grey.shape[1], grey.shape[0]))

    def _imread(self, f: Path) -> np.ndarray:
        import cv2

        img = cv2.imread(str(f), cv2.IMREAD_UNCHANGED)
        if img is None:
            raise InputFileError(f, f"cannot be read as an image{self._who()}")
        if img.dtype not in (np.uint8, np.uint16):
            img = img.astype(np.float32)
        return _to_grey(img)

    # ------------------------------------------------------------------ reading
    @property
    def n_frames(self) -> int:
        return self.info.n_frames

    def _iter_video(self, start: int = 0) -> Iterator[np.ndarray]:
        import cv2

        cap = _capture(self.path)
        try:
            if self._raw_grey:
                cap.set(cv2.CAP_PROP_CONVERT_RGB, 0)
            if start:
                cap.set(cv2.CAP_PROP_POS_FRAMES, start)
            while True:
                ok, frame = cap.read()
                if not ok or frame is None:
                    return
                yield frame if self._raw_grey else _to_grey(frame)
        finally:
            cap.release()

    def __iter__(self) -> Iterator[np.ndarray]:
        return self.frames()

    def frames(self, start: int = 0) -> Iterator[np.ndarray]:
        """Frames ``start .. n_frames - 1``.

        Raises
        ------
        InputFileError
            When the video ends before ``n_frames``, or an image differs in size.
        """
        W, H = self.info.size
        if self._files is not None:
            for f in self._files[start:]:
                img = self._imread(f)
                if img.shape != (H, W):
                    raise InputFileError(f, f"image of {img.shape[1]} x {img.shape[0]} px, but the first image of "
                                            f"{self.path} is {W} x {H} px")
                yield img
            return
        n = start
        for frame in self._iter_video(start):
            if n >= self.info.n_frames:
                return
            yield frame
            n += 1
        if n < self.info.n_frames:
            raise InputFileError(self.path, f"the video ended after {n} frames but its header announces "
                                            f"{self.info.n_frames}{self._who()} (truncated or damaged file)")

    def sample(self, n: int) -> list[np.ndarray]:
        """About ``n`` frames spread evenly over the whole recording (seeking)."""
        import cv2

        N = self.info.n_frames
        idx = np.unique(np.linspace(0, N - 1, min(n, N)).round().astype(int))
        if self._files is not None:
            return [self._imread(self._files[i]) for i in idx]
        out = []
        cap = _capture(self.path)
        try:
            if self._raw_grey:
                cap.set(cv2.CAP_PROP_CONVERT_RGB, 0)
            for i in idx:
                cap.set(cv2.CAP_PROP_POS_FRAMES, int(i))
                ok, frame = cap.read()
                if ok and frame is not None:
                    out.append(frame if self._raw_grey else _to_grey(frame))
        finally:
            cap.release()
        if not out:
            raise InputFileError(self.path, f"no frame could be decoded while sampling{self._who()}")
        return out


def open_video(path, *, label: str | None = None) -> VideoReader:
    """Open a video file, image folder or image for reading grey frames.

    Parameters
    ----------
    path : path-like
    label : str, optional
        Camera name, used in messages.

    Raises
    ------
    InputFileError
        Missing, undecodable or empty.
    """
    return VideoReader(path, label=label)


def check_videos(readers: dict, *, rate_hz: float | None = None, where=None) -> tuple[int, float | None]:
    """Check that every camera's video has the same frame count and rate.

    Parameters
    ----------
    readers : dict of str -> VideoReader
        Camera name to its reader (order = camera order).
    rate_hz : float, optional
        Rate used for image sequences (which carry none).
    where : path-like, optional
        File named in a message about no readers (the trial.toml).

    Returns
    -------
    n_frames : int
    fps : float or None
        The videos' common rate (None if only image sequences).

    Raises
    ------
    InputFileError
        Naming the file that differs and the first camera's file, with both counts or rates.
    """
    if not readers:
        raise InputFileError(where, "no videos given ([video] files = { cam1 = \"video/cam1.avi\", ... })")
    items = list(readers.items())
    name0, r0 = items[0]
    for name, r in items[1:]:
        if r.info.n_frames != r0.info.n_frames:
            raise InputFileError(r.path, f"camera {name} has {r.info.n_frames} frames but camera {name0} "
                                         f"({r0.path}) has {r0.info.n_frames}: the videos of one trial must be "
                                         "synchronised and equally long (trim them to the common frames)")
    rates = [(n, r) for n, r in items if r.info.fps is not None]
    if rates:
        n1, r1 = rates[0]
        for name, r in rates[1:]:
            if abs(r.info.fps - r1.info.fps) > FPS_RTOL * r1.info.fps:
                raise InputFileError(r.path, f"camera {name} records at {r.info.fps:g} fps but camera {n1} "
                                             f"({r1.path}) at {r1.info.fps:g} fps: the cameras must share one rate")
        return r0.info.n_frames, r1.info.fps
    return r0.info.n_frames, rate_hz


# ----------------------------------------------------------------------- writing

@contextlib.contextmanager
def _temp_beside(path: Path, *, directory: bool = False):
    path.parent.mkdir(parents=True, exist_ok=True)
    from .atomic import ordinary_permissions

    if directory:
        tmp = Path(tempfile.mkdtemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent))
    else:
        fd, name = tempfile.mkstemp(prefix=f".{path.stem}.", suffix=f".tmp{path.suffix}", dir=path.parent)
        os.close(fd)
        tmp = Path(name)
    ordinary_permissions(tmp, directory=directory)
    try:
        yield tmp
    except BaseException:
        if directory:
            shutil.rmtree(tmp, ignore_errors=True)
        else:
            with contextlib.suppress(FileNotFoundError):
                os.unlink(tmp)
        raise


def write_video(path, frames, *, fps: float, codec: str | None = None, progress=None) -> int:
    """Write frames to a video file atomically.

    Parameters
    ----------
    path : path-like
        ``.avi`` / ``.mkv`` (default codec FFV1, lossless), ``.mp4`` (MPEG-4, lossy). A path
        without a suffix, or ``codec="png"``, writes an image sequence instead
        (:func:`write_image_sequence`).
    frames : iterable of ndarray
        ``(H, W)`` uint8 grey or ``(H, W, 3)`` uint8 BGR, all the same size.
    fps : float
        Frame rate stored in the container.
    codec : str, optional
        Four-character code (``"FFV1"``, ``"GREY"``, ``"MJPG"``, ``"mp4v"`` ...) or ``"png"``.
    progress : callable, optional
        Called with the number of frames written so far.

    Returns
    -------
    int
        Frames written.

    Raises
    ------
    MocapValueError
        No frame, frames of changing size, or a codec this OpenCV cannot write.
    """
    import cv2

    path = Path(path)
    if (codec is not None and codec.lower() == "png") or path.suffix == "":
        return write_image_sequence(path, frames, progress=progress)
    if not fps > 0:
        raise MocapValueError(f"fps must be > 0, got {fps}")
    codec = codec or DEFAULT_CODECS.get(path.suffix.lower(), "FFV1")
    if len(codec) != 4:
        raise MocapValueError(f"codec must be a four-character code like 'FFV1' or 'png', got {codec!r}")
    n = 0
    writer = None
    with _temp_beside(path) as tmp:
        try:
            for frame in frames:
                frame = np.asarray(frame)
                if frame.dtype != np.uint8:
                    raise MocapValueError(f"video frames must be uint8, got {frame.dtype} (write 16-bit frames as PNG)")
                if writer is None:
                    H, W = frame.shape[:2]
                    color = frame.ndim == 3
                    writer = cv2.VideoWriter(str(tmp), cv2.VideoWriter_fourcc(*codec), float(fps), (W, H),
                                             isColor=color)
                    if not writer.isOpened():
                        raise MocapValueError(f"{path}: OpenCV cannot write codec {codec!r} in a {path.suffix} file "
                                              "here; use FFV1 in .avi or a PNG folder")
                if frame.shape[:2] != (H, W) or (frame.ndim == 3) != color:
                    raise MocapValueError(f"{path}: frame {n} has shape {frame.shape}, the first had "
                                          f"{(H, W) + ((3,) if color else ())}")
                writer.write(frame)
                n += 1
                if progress is not None:
                    progress(n)
        finally:
            if writer is not None:
                writer.release()
        if n == 0:
            raise MocapValueError(f"{path}: no frames to write")
        os.replace(tmp, path)
    return n


def write_image_sequence(folder, frames, *, pattern: str = "{:06d}.png", progress=None) -> int:
    """Write frames as numbered images into ``folder``, built beside it and renamed onto it.

    An existing ``folder`` is replaced (removed just before the rename).

    Parameters
    ----------
    folder : path-like
    frames : iterable of ndarray
        uint8 or uint16, grey or BGR.
    pattern : str
        File name of frame ``i`` (0-based): ``pattern.format(i)``.

    Returns
    -------
    int
        Frames written.
    """
    import cv2

    folder = Path(folder)
    n = 0
    with _temp_beside(folder, directory=True) as tmp:
        for frame in frames:
            f = tmp / pattern.format(n)
            if not cv2.imwrite(str(f), np.asarray(frame)):
                raise MocapValueError(f"{folder}: could not write {f.name}")
            n += 1
            if progress is not None:
                progress(n)
        if n == 0:
            raise MocapValueError(f"{folder}: no frames to write")
        if folder.exists():
            shutil.rmtree(folder)
        os.replace(tmp, folder)
    return n


# ----------------------------------------------------------------------- overlays

#: BGR colours of the labelled markers, in marker order (cycled).
MARKER_COLOURS = ((0, 200, 255), (255, 120, 0), (0, 220, 0), (255, 0, 255), (0, 0, 255), (255, 255, 0))


def draw_overlay(frame, *, points=None, names=(), detections=None, radius_px: int = 8, text: str | None = None,
                 scale: float | None = None) -> np.ndarray:
    """A BGR copy of a frame with detections and labelled markers drawn on it.

    Parameters
    ----------
    frame : ndarray, shape (H, W) or (H, W, 3)
        uint8 (uint16 is scaled down).
    points : array_like, shape (M, 2), optional
        Labelled marker positions, pixels; NaN rows are skipped.
    names : sequence of str, length M
        Drawn beside the points.
    detections : array_like, shape (K, 2), optional
        Every blob found, drawn as small crosses.
    radius_px : int
        Circle radius.
    text : str, optional
        A caption in the upper-left corner (e.g. camera and frame).
    scale : float, optional
        Font scale; default from the image height.

    Returns
    -------
    ndarray of uint8, shape (H, W, 3)
    """
    import cv2

    img = np.asarray(frame)
    if img.dtype == np.uint16:
        img = (img >> 8).astype(np.uint8)
    elif img.dtype != np.uint8:
        img = np.clip(img, 0, 255).astype(np.uint8)
    img = cv2.cvtColor(img, cv2.COLOR_GRAY2BGR) if img.ndim == 2 else img.copy()
    H = img.shape[0]
    scale = scale if scale is not None else max(0.35, H / 1024.0 * 0.8)
    thick = max(1, int(round(H / 512)))
    shift = 4                                                   # sub-pixel drawing, 1/16 px
    if detections is not None:
        for u, v in np.asarray(detections, dtype=float).reshape(-1, 2):
            if np.isfinite(u) and np.isfinite(v):
                cv2.drawMarker(img, (int(round(u)), int(round(v))), (160, 160, 160), cv2.MARKER_CROSS,
                               max(5, radius_px), 1)
    if points is not None:
        for m, (u, v) in enumerate(np.asarray(points, dtype=float).reshape(-1, 2)):
            if not (np.isfinite(u) and np.isfinite(v)):
                continue
            col = MARKER_COLOURS[m % len(MARKER_COLOURS)]
            centre = (int(round(u * 2 ** shift)), int(round(v * 2 ** shift)))
            cv2.circle(img, centre, int(radius_px * 2 ** shift), col, thick, cv2.LINE_AA, shift)
            if m < len(names):
                cv2.putText(img, str(names[m]), (int(u + radius_px + 2), int(v - radius_px)),
                            cv2.FONT_HERSHEY_SIMPLEX, scale, col, thick, cv2.LINE_AA)
    if text:
        cv2.putText(img, text, (8, int(20 * scale / 0.8) + 4), cv2.FONT_HERSHEY_SIMPLEX, scale, (255, 255, 255),
                    thick, cv2.LINE_AA)
    return img
