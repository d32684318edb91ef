"""C3D marker trajectories (3D points only), read and written with ezc3d.

Reading (:func:`read_c3d`) follows docs/formats.md: labels are kept as written in the file
(a ``Subject:`` prefix included; only trailing blanks and NULs are stripped), coordinates
are converted from ``POINT:UNITS`` to metres, and frames are numbered from 0 whatever the
file's first frame (kept in :attr:`C3DPoints.first_frame`). Integer and floating-point
C3D files read the same.

A sample (frame, marker) is **missing** when any of these holds, per the C3D conventions:

* its residual is negative (-1 marks an invalid point; ezc3d already turns the coordinates
  of such points into NaN),
* a coordinate or the residual is NaN (files written with NaN gaps, e.g. by kineticstoolkit),
* all three coordinates are exactly 0 (older writers store invalid points as 0, 0, 0 with a
  residual of 0; a real marker exactly at the lab origin is indistinguishable from a gap).

Residuals and camera masks (C3D User Guide, "3D Data - Integer Format", notes 2-5, and
"3D Data - Floating-point Format", c3d.org). The fourth word of each point is a 16-bit
integer (held as a float in floating-point files):

* negative (-1): the point is invalid (missing);
* high byte: the camera mask, one bit for each of up to 7 cameras that contributed to the
  point (bit 8 = camera 1; the top bit would make the word negative);
* low byte: the mean residual of the 3D reconstruction in steps of ``|POINT:SCALE|``
  (file units, so at most ``255 * |POINT:SCALE|``); 0 means "the 3D point has been
  filtered, interpolated, or otherwise modified and is not a measured point".

ezc3d 1.7 reads (and writes) the two bytes the other way round, so :func:`read_c3d` decodes
the words from the file itself (:func:`decode_point_words`) and :func:`write_c3d` stores
them after ezc3d has written the file. On the c3d.org sample files this reading gives every
measured point a mask of two cameras or more and every residual-0 point an empty mask, as a
3D reconstruction must; ezc3d's reading gives single-camera points.

:attr:`C3DPoints.status` maps these to the pipeline's codes (0 measured: residual > 0,
1 filled: residual 0, 2 missing). Exporters differ: pyomeca and kineticstoolkit write a
word of 0 (so ``status == 1`` on read means "not flagged as measured by the file", not proof
of interpolation), BTS writes 247 for every valid sample (a 24.7 mm "residual" with no
cameras: a placeholder, read as measured).

The C3D residual is a length (file units); the pipeline's ``residual_px`` is a reprojection
error in pixels. The two are not convertible, so :func:`read_c3d` leaves
``Markers3D.residual_px`` NaN and exposes the C3D residual as :attr:`C3DPoints.residual`
(file units) and :attr:`C3DPoints.residual_m` (metres). ``Markers3D.n_cameras`` is the
number of bits set in the camera mask, or -1 where the file gives no mask.

Writing (:func:`write_c3d`) produces a floating-point Intel C3D (``POINT:SCALE`` < 0, the
header's scale factor equal to it) in "mm" (default), "cm" or "m", through a temporary file
in the destination folder renamed into place (ezc3d insists on a file name, so
:func:`mocap.io.atomic.atomic_write` cannot be used directly):

* measured samples: the given camera mask (else none) in the high byte, the given residual
  (metres) in whole steps in the low byte, at least one step so that readers see a
  measured point (one step when no residual is given);
* filled samples: the whole word 0 (no residual, no cameras), as the spec asks;
* missing samples: coordinates 0 and the word -1.

C3D → :func:`read_c3d` → :func:`write_c3d_points` → C3D keeps the values (to float32),
labels, rate, first frame, gaps, residuals and camera masks.
"""

from __future__ import annotations

import struct
import warnings
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..core.errors import InputFileError, MocapValueError, MocapWarning
from ..core.timegrid import time_grid
from ..core.vocabulary import FILLED, MEASURED, MISSING
from .markers3d import Markers3D
from .tables import check_input_file

UNIT_SCALE_M = {"mm": 1e-3, "cm": 1e-2, "dm": 1e-1, "m": 1.0, "in": 0.0254, "ft": 0.3048}
"""Metres per unit for the ``POINT:UNITS`` values understood by :func:`read_c3d`."""

WRITE_UNITS = ("mm", "cm", "m")
"""Units :func:`write_c3d` can write."""

N_CAMERA_BITS = 7
"""C3D camera masks have 7 bits (the 8th would make the residual word negative)."""

# Vicon and others store model outputs as POINTs and list them in these POINT parameters;
# they are angles, forces, ... in other units, not marker positions.
_MODEL_OUTPUT_GROUPS = ("ANGLES", "FORCES", "MOMENTS", "POWERS", "SCALARS", "REACTIONS")


@dataclass(frozen=True)
class C3DPoints:
    """3D points of a C3D file, in the pipeline's conventions plus what the file carried.

    Attributes
    ----------
    markers3d : Markers3D
        Frames from 0, ``time_s = frames / rate_hz``, labels as written, positions in metres
        (NaN where missing), ``residual_px`` NaN (see the module notes),
        ``n_cameras`` = bits of the camera mask (-1 where there is no mask),
        ``cameras_used`` = the camera masks (None when the file has none).
    rate_hz : float
        ``POINT:RATE``.
    units : str
        ``POINT:UNITS`` as written (lower case), e.g. ``"mm"``.
    units_scale : float
        Metres per file unit.
    point_scale : float
        ``POINT:SCALE`` as written (negative for floating-point files); its absolute value
        is the residual step in file units.
    residual : ndarray, shape (T, M)
        The C3D residual in file units, as ezc3d reports it (-1 for invalid points).
    camera_masks : ndarray of bool, shape (T, M, 7), or None
        Cameras that contributed to each sample; cleared on missing samples (an invalid
        word of -1 sets every bit); None when no valid sample has a bit set.
    status : ndarray of int8, shape (T, M)
        0 measured (residual > 0), 1 processed (residual 0), 2 missing.
    first_frame : int
        The file's first frame, 0-based as ezc3d reports it (the C3D header's value - 1).
    skipped : tuple of str
        POINT labels left out because ``POINT:ANGLES/FORCES/...`` list them as model outputs.
    """

    markers3d: Markers3D
    rate_hz: float
    units: str
    units_scale: float
    point_scale: float
    residual: np.ndarray
    camera_masks: np.ndarray | None
    status: np.ndarray
    first_frame: int = 0
    skipped: tuple = ()

    @property
    def residual_m(self) -> np.ndarray:
        """The C3D residual in metres, NaN where the sample is missing."""
        return np.where(self.status == MISSING, np.nan, self.residual * self.units_scale)


# --------------------------------------------------------------------------------------
# reading
# --------------------------------------------------------------------------------------
def read_c3d(path) -> C3DPoints:
    """Read the 3D points of a C3D file.

    Parameters
    ----------
    path : path-like

    Returns
    -------
    C3DPoints
        ``.markers3d`` is the pipeline's :class:`~mocap.io.markers3d.Markers3D`.

    Raises
    ------
    InputFileError
        Missing, empty, corrupt or truncated file; no 3D points or no frames; unknown
        ``POINT:UNITS``; a non-positive rate; empty or duplicate labels.

    Warns
    -----
    MocapWarning
        ``POINT:UNITS`` missing (millimetres assumed); model outputs left out.
    """
    path = check_input_file(path)
    expected = _header_frames(path)
    c = _open_ezc3d(path)
    params = c["parameters"]
    if "POINT" not in params:
        raise InputFileError(path, "no POINT parameter group: not a C3D file with 3D points")
    point = params["POINT"]
    pts = np.asarray(c["data"]["points"], dtype=float)
    if pts.ndim != 3 or pts.shape[1] == 0:
        raise InputFileError(path, "no 3D points in the file (POINT:USED = 0; analog-only C3D?)",
                             field="POINT:USED")
    M, T = pts.shape[1], pts.shape[2]
    if T == 0:
        raise InputFileError(path, "the file has 3D points but no frames", field="POINT:FRAMES")
    if expected is not None and expected[2] < expected[1]:
        raise InputFileError(path, f"truncated or corrupt C3D: the header announces {expected[0]} frames "
                                   f"({expected[1]} bytes) but the file has {expected[2]} bytes "
                                   f"({T} complete frames)")

    labels = _point_labels(path, point, M)
    rate = _point_rate(path, point, c)
    units, units_scale = _point_units(path, point)
    scale = float(np.asarray(_param(point, "SCALE", [-1.0])).ravel()[0])

    res, masks = _point_words(path, T, M, scale, c)

    xyz = pts[:3].transpose(2, 1, 0) * units_scale  # (T, M, 3) metres
    missing = (~np.isfinite(xyz).all(axis=2)) | ~np.isfinite(res) | (res < 0) | (xyz == 0).all(axis=2)
    xyz[missing] = np.nan
    status = np.where(missing, MISSING, np.where(res > 0, MEASURED, FILLED)).astype(np.int8)
    masks = masks & ~missing[..., None]
    has_mask = masks.any(axis=2)
    ncam = np.where(has_mask, masks.sum(axis=2), -1).astype(np.int64)

    keep = _model_output_mask(point, labels)
    skipped = tuple(lab for lab, k in zip(labels, keep) if not k)
    if skipped:
        warnings.warn(f"{path}: {len(skipped)} POINT(s) listed as model outputs (angles, forces, ...) "
                      f"left out: {', '.join(skipped[:5])}{' ...' if len(skipped) > 5 else ''}",
                      MocapWarning, stacklevel=2)
        if not keep.any():
            raise InputFileError(path, "every 3D point is a model output (angles, forces, ...); no markers",
                                 field="POINT:LABELS")
        labels = [lab for lab, k in zip(labels, keep) if k]
        xyz, res, masks, status, ncam, has_mask = (a[:, keep] for a in (xyz, res, masks, status, ncam, has_mask))

    frames = np.arange(T, dtype=np.int64)
    m3d = Markers3D(frames=frames, time_s=frames / rate, markers=tuple(labels), points_m=xyz,
                    residual_px=np.full(status.shape, np.nan), n_cameras=ncam,
                    cameras_used=masks if has_mask.any() else None)  # carried to the C3D we write
    first = int(c["header"]["points"].get("first_frame", 0))
    return C3DPoints(markers3d=m3d, rate_hz=rate, units=units, units_scale=units_scale, point_scale=scale,
                     residual=res, camera_masks=masks if has_mask.any() else None, status=status,
                     first_frame=first, skipped=skipped)


def _open_ezc3d(path: Path):
    try:
        import ezc3d
    except ImportError as exc:  # pragma: no cover - ezc3d is a dependency
        raise MocapValueError("reading C3D files needs the 'ezc3d' package (pip install ezc3d)") from exc
    try:
        return ezc3d.c3d(str(path))
    except Exception as exc:  # ezc3d raises RuntimeError, OSError, IndexError, ... on bad files
        msg = " ".join(str(exc).split()) or type(exc).__name__
        raise InputFileError(path, f"not a readable C3D file (corrupt or truncated?): {msg}") from None


def _layout(path: Path):
    """What the 512-byte header and the parameter section's first bytes say about the data
    block, or None when the file is too short or not a C3D (ezc3d will say why)."""
    with open(path, "rb") as fh:
        head = fh.read(512)
        if len(head) < 512:
            return None
        fh.seek(max(head[0] - 1, 0) * 512)
        phead = fh.read(4)
    if len(phead) < 4 or head[1] != 0x50:
        return None
    processor = phead[3]  # 84 Intel, 85 DEC (little-endian words, DEC floats), 86 MIPS (big-endian)
    endian = ">" if processor == 86 else "<"
    words = struct.unpack(endian + "12H", head[:24])
    scale_bytes = head[12:16]
    if processor == 85:  # DEC float: the sign is the top bit of the first 16-bit word
        is_float = bool(scale_bytes[1] & 0x80)
    else:
        is_float = struct.unpack(endian + "f", scale_bytes)[0] < 0
    return dict(endian=endian, dec=processor == 85, is_float=is_float, n_points=words[1],
                analog_words=words[2], first=words[3], last=words[4], data_start=words[8],
                size=path.stat().st_size)


def _header_frames(path: Path):
    """(frames announced by the header, bytes they need, file size), or None if unknown.

    ezc3d quietly returns the complete frames of a truncated file and rewrites its frame
    count, so the announced count is read from the 512-byte header here.
    """
    lay = _layout(path)
    if lay is None:
        return None
    first, last = lay["first"], lay["last"]
    if not (first >= 1 and last >= first and last < 65535 and lay["data_start"] >= 2):
        return None  # long files store their length elsewhere; let ezc3d handle them
    word = 4 if lay["is_float"] else 2
    n_frames = last - first + 1
    need = (lay["data_start"] - 1) * 512 + n_frames * (4 * lay["n_points"] + lay["analog_words"]) * word
    return n_frames, need, lay["size"]


def decode_point_words(words, scale: float):
    """Residuals and camera masks from the fourth word of each 3D point (c3d.org).

    Parameters
    ----------
    words : array_like, shape (...)
        The fourth value of each point as stored: a 16-bit integer in integer files, a
        float holding that integer in floating-point files.
    scale : float
        ``POINT:SCALE``; ``|scale|`` is the residual step in file units.

    Returns
    -------
    residual : ndarray, shape (...)
        Low byte x ``|scale|`` (file units); -1 where the word is negative or not finite
        (an invalid point).
    camera_masks : ndarray of bool, shape (..., 7)
        Bits 8-14 of the word: bit ``8 + i`` set when camera ``i + 1`` saw the point.
    """
    w = np.asarray(words, dtype=float)
    invalid = ~np.isfinite(w) | (w < 0)
    word = np.where(invalid, 0.0, np.trunc(np.nan_to_num(w))).astype(np.int64)
    residual = np.where(invalid, -1.0, (word & 0xFF) * abs(float(scale)))
    masks = ((word[..., None] >> (8 + np.arange(N_CAMERA_BITS))) & 1).astype(bool)
    return residual, masks


def encode_point_words(status, steps, camera_masks) -> np.ndarray:
    """The fourth word of each point (c3d.org): the inverse of :func:`decode_point_words`.

    Measured samples: camera mask in the high byte, residual steps (1-255) in the low byte;
    filled samples: 0 (the whole word: not a measured point, no cameras); missing: -1.

    Parameters
    ----------
    status : array_like of int, shape (T, M)
    steps : array_like of int, shape (T, M)
        Residual in steps of ``|POINT:SCALE|``, used on measured samples (clipped to 1-255).
    camera_masks : array_like of bool, shape (T, M, 7)

    Returns
    -------
    ndarray of int64, shape (T, M)
    """
    st = np.asarray(status)
    bits = np.asarray(camera_masks, dtype=np.int64)[..., :N_CAMERA_BITS]
    mask_int = (bits << np.arange(bits.shape[-1])).sum(axis=-1)
    low = np.clip(np.asarray(steps, dtype=np.int64), 1, 255)
    return np.where(st == MEASURED, (mask_int << 8) | low, np.where(st == MISSING, -1, 0)).astype(np.int64)


def dec_to_float(raw) -> np.ndarray:
    """DEC F-floating values (4 bytes each, as in DEC-processor C3D files) to float64.

    A DEC float is two little-endian 16-bit words, the first holding the sign, the exponent
    (bias 128) and the high fraction bits of ``0.1f x 2**e``: swapping the two words gives
    the IEEE single-precision bit pattern of four times the value.
    """
    b = np.ascontiguousarray(np.asarray(raw, dtype=np.uint8).reshape(-1, 4)[:, [2, 3, 0, 1]])
    return b.view("<f4").ravel().astype(float) / 4.0


def _point_words(path: Path, T: int, M: int, scale: float, c):
    """Residuals (T, M), file units, and camera masks (T, M, 7) decoded from the file itself.

    ezc3d 1.7 swaps the two bytes of the word (it reads the camera mask from the low byte),
    so the words are read here from the data block. Files this cannot lay out (none seen
    so far) fall back to ezc3d's values, put back into a word (its mask holds 7 of the
    residual's 8 bits: residuals of 128 steps or more lose 128).
    """
    lay = _layout(path)
    stride = None if lay is None else 4 * lay["n_points"] + lay["analog_words"]
    start = None if lay is None else (lay["data_start"] - 1) * 512
    nbytes = 4 if lay is not None and lay["is_float"] else 2
    if lay is None or lay["n_points"] != M or start <= 0 or start + T * stride * nbytes > lay["size"]:
        warnings.warn(f"{path}: the C3D data block could not be laid out from the header; residuals and "
                      "camera masks are ezc3d's reading", MocapWarning, stacklevel=3)
        meta = c["data"]["meta_points"]
        high = np.asarray(meta["residuals"], dtype=float)  # ezc3d: high byte x |scale|, -1 invalid
        high = high[0].T if high.size else np.zeros((T, M))
        low = np.asarray(meta["camera_masks"], dtype=np.int64)  # ezc3d: bits 0-6 of the low byte
        low = low.transpose(2, 1, 0) if low.size else np.zeros((T, M, N_CAMERA_BITS), np.int64)
        step = abs(scale) if scale else 1.0
        mask_int = (low << np.arange(low.shape[-1])).sum(axis=-1)
        words = (np.round(np.nan_to_num(high) / step).astype(np.int64) << 8) | mask_int
        return decode_point_words(np.where(np.isfinite(high) & (high >= 0), words, -1), scale)
    e = lay["endian"]
    dtype = (e + "i2") if not lay["is_float"] else ("u1" if lay["dec"] else e + "f4")
    count = T * stride * (4 if lay["dec"] else 1)
    with open(path, "rb") as fh:
        fh.seek(start)
        block = np.fromfile(fh, dtype=dtype, count=count)
    if lay["dec"]:
        block = dec_to_float(block)
    words = block.reshape(T, stride)[:, 3:4 * M:4]
    return decode_point_words(words, scale)


def _param(group, name, default=None):
    if name in group and "value" in group[name]:
        return group[name]["value"]
    return default


def _point_labels(path: Path, point, M: int) -> list:
    labels = list(_param(point, "LABELS", []) or [])
    i = 2
    while f"LABELS{i}" in point:  # C3D stores more than 255 labels in LABELS2, LABELS3, ...
        labels.extend(_param(point, f"LABELS{i}", []) or [])
        i += 1
    labels = [str(s).rstrip(" \t\r\n\x00") for s in labels]
    if len(labels) < M:
        raise InputFileError(path, f"{M} 3D points but only {len(labels)} labels", field="POINT:LABELS")
    labels = labels[:M]  # files may carry spare labels beyond POINT:USED
    seen = {}
    for i, lab in enumerate(labels, start=1):
        if not lab:
            raise InputFileError(path, f"point {i} has an empty label; every marker needs a name",
                                 field="POINT:LABELS")
        if lab in seen:
            raise InputFileError(path, f"duplicate label '{lab}' at points {seen[lab]} and {i} (1-based); "
                                       "marker labels must be unique", field="POINT:LABELS")
        seen[lab] = i
    return labels


def _point_rate(path: Path, point, c) -> float:
    rate = _param(point, "RATE", None)
    rate = float(np.asarray(rate).ravel()[0]) if rate is not None and np.size(rate) else 0.0
    if not rate > 0:
        rate = float(c["header"]["points"].get("frame_rate", 0.0) or 0.0)
    if not (np.isfinite(rate) and rate > 0):
        raise InputFileError(path, f"point rate must be a positive number of Hz, got {rate}", field="POINT:RATE")
    return rate


def _point_units(path: Path, point):
    units = _param(point, "UNITS", None)
    units = str(units[0] if isinstance(units, (list, tuple, np.ndarray)) and len(units) else (units or ""))
    units = units.strip(" \x00").lower()
    if not units:
        warnings.warn(f"{path}: POINT:UNITS is empty; millimetres assumed", MocapWarning, stacklevel=3)
        units = "mm"
    if units not in UNIT_SCALE_M:
        raise InputFileError(path, f"unknown units '{units}'; expected one of {', '.join(UNIT_SCALE_M)}",
                             field="POINT:UNITS")
    return units, UNIT_SCALE_M[units]


def _model_output_mask(point, labels) -> np.ndarray:
    outputs = set()
    for g in _MODEL_OUTPUT_GROUPS:
        v = _param(point, g, None)
        if v is not None:
            outputs.update(str(s).rstrip(" \x00") for s in v)
    return np.array([lab not in outputs for lab in labels], dtype=bool)


# --------------------------------------------------------------------------------------
# writing
# --------------------------------------------------------------------------------------
def write_c3d(path, markers3d: Markers3D, *, rate_hz, status=None, camera_masks=None, residual_m=None,
              units: str = "mm", point_scale: float | None = None, first_frame: int | None = None) -> None:
    """Write marker trajectories as a floating-point C3D file, atomically.

    Parameters
    ----------
    path : path-like
        Destination (".c3d" is not added: the name is used as given).
    markers3d : Markers3D
        Positions in metres (NaN = missing); labels must be unique and non-empty.
    rate_hz : float, keyword-only
        ``POINT:RATE``. ``markers3d.time_s`` must be evenly spaced at this rate (C3D has no
        time column).
    status : array_like of int, shape (T, M), optional
        0 measured, 1 filled, 2 missing (mocap.conditioning codes). Default: missing where a
        coordinate is NaN, measured elsewhere. Measured or filled samples need finite
        coordinates.
    camera_masks : array_like of bool, shape (T, M, k) with k <= 7, optional
        Cameras used for each sample (``[..., i]`` = camera i + 1). Written for measured
        samples; filled and missing samples have no cameras (C3D). Default: empty masks.
    residual_m : array_like, shape (T, M), optional
        Residual of measured samples in metres (NaN = unknown). See the module notes.
    units : {"mm", "cm", "m"}
        ``POINT:UNITS`` of the file.
    point_scale : float, optional
        ``|POINT:SCALE|`` in file units, i.e. the residual step. Default: the C3D
        recommendation max|coordinate| / 32000, raised if needed so that the largest
        residual fits in 8 bits. Pass ``abs(C3DPoints.point_scale)`` to keep residuals
        exactly on a round trip.
    first_frame : int, optional
        First frame written in the header (0-based, as ezc3d reports it). Default
        ``markers3d.frames[0]``.

    Raises
    ------
    MocapValueError
        Bad shapes, units, rate, status codes, labels, or an irregular time vector.
    """
    import ezc3d

    path = Path(path)
    pts_m = np.asarray(markers3d.points_m, dtype=float)
    if pts_m.ndim != 3 or pts_m.shape[2] != 3:
        raise MocapValueError(f"points_m must have shape (T, M, 3), got {pts_m.shape}")
    T, M = pts_m.shape[:2]
    if T == 0 or M == 0:
        raise MocapValueError(f"nothing to write: {T} frames, {M} markers")
    labels = [str(s) for s in markers3d.markers]
    if len(labels) != M:
        raise MocapValueError(f"{len(labels)} marker names for {M} markers")
    _check_labels(labels)
    if units not in WRITE_UNITS:
        raise MocapValueError(f"units must be one of {WRITE_UNITS}, got {units!r}")
    rate = float(rate_hz)
    if not (np.isfinite(rate) and rate > 0):
        raise MocapValueError(f"rate_hz must be a positive number, got {rate_hz!r}")
    _check_time(markers3d.time_s, rate, T)
    to_unit = 1.0 / UNIT_SCALE_M[units]
    finite = np.isfinite(pts_m).all(axis=2)

    if status is None:
        st = np.where(finite, MEASURED, MISSING).astype(np.int8)
    else:
        st = np.asarray(status)
        if st.shape != (T, M):
            raise MocapValueError(f"status must have shape {(T, M)}, got {st.shape}")
        if not np.isin(st, (MEASURED, FILLED, MISSING)).all():
            raise MocapValueError("status codes must be 0 (measured), 1 (filled) or 2 (missing)")
        bad = (st != MISSING) & ~finite
        if bad.any():
            t, m = np.argwhere(bad)[0]
            raise MocapValueError(f"{int(bad.sum())} sample(s) marked measured/filled have NaN coordinates "
                                  f"(first: frame index {t}, marker '{labels[m]}')")
    missing = st == MISSING
    measured = st == MEASURED

    xyz = np.where(missing[..., None], 0.0, pts_m * to_unit)
    if residual_m is None:
        res_unit = np.full((T, M), np.nan)
    else:
        res_unit = np.asarray(residual_m, dtype=float)
        if res_unit.shape != (T, M):
            raise MocapValueError(f"residual_m must have shape {(T, M)}, got {res_unit.shape}")
        if (res_unit[measured] < 0).any():
            raise MocapValueError("residual_m must be >= 0 on measured samples (NaN = unknown)")
        res_unit = res_unit * to_unit
    res_meas = np.where(measured, res_unit, np.nan)

    if point_scale is None:
        max_coord = float(np.max(np.abs(xyz[~missing]), initial=0.0))
        max_res = float(np.nanmax(res_meas, initial=0.0)) if np.isfinite(res_meas).any() else 0.0
        scale = max(max_coord / 32000.0, max_res / 255.0, 1e-6 * to_unit)
    else:
        scale = float(point_scale)
        if not (np.isfinite(scale) and scale > 0):
            raise MocapValueError(f"point_scale must be a positive number (file units), got {point_scale!r}")
    # residual as a whole number of steps, >= 1 on measured samples (0 would read as "filled")
    steps = np.where(np.isfinite(res_meas), np.round(np.nan_to_num(res_meas) / scale), 1.0)

    cm = np.zeros((T, M, N_CAMERA_BITS), dtype=bool)
    if camera_masks is not None:
        given = np.asarray(camera_masks, dtype=bool)
        if given.ndim != 3 or given.shape[:2] != (T, M) or given.shape[2] > N_CAMERA_BITS:
            raise MocapValueError(f"camera_masks must have shape ({T}, {M}, k) with k <= {N_CAMERA_BITS} "
                                  f"(C3D masks hold 7 cameras), got {given.shape}")
        cm[..., : given.shape[2]] = given
    words = encode_point_words(st, steps, cm)

    if first_frame is None:
        frames = np.asarray(markers3d.frames)
        first_frame = int(frames[0]) if frames.size else 0
    if first_frame < 0:
        raise MocapValueError(f"first_frame must be >= 0, got {first_frame}")

    c = ezc3d.c3d()
    c["parameters"]["POINT"]["RATE"]["value"] = [rate]
    c["parameters"]["POINT"]["UNITS"]["value"] = [units]
    c["parameters"]["POINT"]["LABELS"]["value"] = labels
    c["parameters"]["POINT"]["SCALE"]["value"] = [-scale]
    c["header"]["points"]["first_frame"] = int(first_frame)
    data = np.ones((4, M, T))
    data[:3] = xyz.transpose(2, 1, 0)
    c["data"]["points"] = data
    # ezc3d writes the residual word with its bytes swapped and a header scale of -1: it
    # gets "valid" / "invalid" only, and the words and the header scale are set afterwards.
    c["data"]["meta_points"] = {"residuals": np.where(missing, -1.0, 0.0).T[None].copy(),
                                "camera_masks": np.zeros((N_CAMERA_BITS, M, T), dtype=bool)}
    _write_via_temp(c, path, -scale, words)


def write_c3d_points(path, points: C3DPoints) -> None:
    """Write what :func:`read_c3d` returned back to a C3D file (same units, scale, residuals,
    camera masks, status and first frame)."""
    if points.units in WRITE_UNITS:
        units, step = points.units, abs(points.point_scale)
    else:  # e.g. inches: written in millimetres, same residual step
        units, step = "mm", abs(points.point_scale) * points.units_scale / UNIT_SCALE_M["mm"]
    write_c3d(path, points.markers3d, rate_hz=points.rate_hz, status=points.status,
              camera_masks=points.camera_masks,
              residual_m=np.where(points.status == MEASURED, points.residual_m, np.nan),
              units=units, point_scale=step if step > 0 else None, first_frame=points.first_frame)


def _check_labels(labels) -> None:
    seen = {}
    for i, lab in enumerate(labels, start=1):
        if not lab.strip():
            raise MocapValueError(f"marker {i} has an empty name")
        if lab != lab.rstrip(" \x00"):
            raise MocapValueError(f"marker name {lab!r} ends with blanks, which C3D readers strip")
        if lab in seen:
            raise MocapValueError(f"duplicate marker name '{lab}' at positions {seen[lab]} and {i} (1-based)")
        seen[lab] = i


def _check_time(time_s, rate: float, T: int) -> None:
    t = np.asarray(time_s, dtype=float)
    if t.shape != (T,):
        raise MocapValueError(f"time_s must have shape ({T},), got {t.shape}")
    # one grid at the rate (mocap.core.timegrid: each stamp within its written rounding plus
    # 0.5 % of a step; a 120 Hz column written to 1 ms, with steps of 8 and 9 ms, is on it)
    if T > 1 and not time_grid(t, rate_hz=rate).ok:
        raise MocapValueError(f"time_s is not evenly spaced at {rate:g} Hz; C3D stores only a rate "
                              "(resample, or pass the rate of the data)")


def _write_via_temp(c, path: Path, point_scale: float, words: np.ndarray) -> None:
    from .atomic import atomic_path

    # ezc3d appends ".c3d" to names that lack it, so the temporary name ends with it.
    with atomic_path(path, suffix=".tmp.c3d") as tmp:
        c.write(str(tmp))
        _set_scale_and_words(tmp, point_scale, words)


def _set_scale_and_words(path: Path, point_scale: float, words: np.ndarray) -> None:
    """Make the header's scale factor equal POINT:SCALE and store the points' fourth words
    (c3d.org) in a floating-point Intel C3D file that ezc3d has just written."""
    lay = _layout(path)
    T, M = words.shape
    if lay is None or lay["endian"] != "<" or lay["dec"] or not lay["is_float"] or lay["n_points"] != M:
        raise MocapValueError(f"ezc3d wrote an unexpected C3D layout to {path} (expected an Intel "
                              f"floating-point file with {M} points)")
    stride = 4 * M + lay["analog_words"]
    offset = (lay["data_start"] - 1) * 512
    if offset + T * stride * 4 > lay["size"]:
        raise MocapValueError(f"ezc3d wrote a data block shorter than {T} frames to {path}")
    block = np.memmap(path, dtype="<f4", mode="r+", offset=offset, shape=(T, stride))
    block[:, 3:4 * M:4] = words.astype(np.float32)  # whole numbers below 2**24: exact in float32
    block.flush()
    del block
    with open(path, "r+b") as fh:
        fh.seek(12)  # header words 7-8: the scale factor, the same float32 as POINT:SCALE
        fh.write(struct.pack("<f", point_scale))
        # ezc3d may add a whole empty block after the data, which readers flag as unread data
        end = -(-(offset + T * stride * 4) // 512) * 512
        fh.seek(end)
        if lay["size"] > end and not fh.read().strip(b"\x00"):
            fh.truncate(end)
