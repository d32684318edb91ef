"""C3D marker trajectories (3D points only): read by this module, written with ezc3d.

Reading (:func:`read_c3d`) decodes the file itself, in one reading of the header, the
parameter section and the data block (Intel, DEC and MIPS processor types; integer and
floating-point data; analog words skipped as the header counts them), and follows
docs/formats.md: labels are kept as written in the file
(a ``Subject:`` prefix included; only trailing blanks and NULs are stripped), coordinates
are converted from ``POINT:UNITS`` to metres, and frames are numbered from 0 whatever the
file's first frame (kept in :attr:`C3DPoints.first_frame`). Integer and floating-point
C3D files read the same.

A sample (frame, marker) is **missing** when any of these holds, per the C3D conventions:

* its residual is negative (-1 marks an invalid point),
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

ezc3d 1.7 reads (and writes) the two bytes the other way round; :func:`read_c3d` decodes
the words as specified (:func:`decode_point_words`) and :func:`write_c3d` stores them after
ezc3d has written the file. On the c3d.org sample files this reading gives every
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
from ..core.types import short_repr
from ..core.timegrid import time_grid
from ..core.vocabulary import FILLED, MEASURED, MISSING, RECONSTRUCTED
from .markers3d import Markers3D
from .tables import check_input_file

UNIT_SCALE_M = {"mm": 1e-3, "cm": 1e-2, "dm": 1e-1, "m": 1.0, "in": 0.0254, "ft": 0.3048}
"""Metres per unit for the ``POINT:UNITS`` values understood by :func:`read_c3d`."""

UNIT_ALIASES = {"millimeter": "mm", "millimeters": "mm", "millimetre": "mm", "millimetres": "mm",
                "centimeter": "cm", "centimeters": "cm", "meter": "m", "meters": "m", "metre": "m",
                "metres": "m", "mete": "m", "inch": "in", "inches": "in", "feet": "ft", "foot": "ft"}
"""Spelled-out ``POINT:UNITS`` read as the unit they name ("mete": "meters" cut to the
parameter's 4 characters, c3d.org sample15)."""

WRITE_UNITS = ("mm", "cm", "m")
"""Units :func:`write_c3d` can write."""

N_CAMERA_BITS = 7
"""C3D camera masks have 7 bits (the 8th would make the residual word negative)."""

# Vicon and others store model outputs as POINTs and list them in these POINT parameters;
# they are angles, forces, ... in other units, not marker positions.
_MODEL_OUTPUT_GROUPS = ("ANGLES", "FORCES", "MOMENTS", "POWERS", "SCALARS", "REACTIONS")


@dataclass(frozen=True, repr=False)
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
        The C3D residual in file units, decoded from the fourth word (-1 for invalid points).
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

    __repr__ = short_repr          # class, shapes, names: not the data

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
PROCESSORS = {84: "Intel", 85: "DEC", 86: "MIPS"}
"""C3D processor types (byte 4 of the parameter section) read by :func:`read_c3d`."""


def read_c3d(path) -> C3DPoints:
    """Read the 3D points of a C3D file.

    The file is decoded here, from the 512-byte header, the parameter section and the data
    block, in one reading: positions and residual words come from the same frames, laid out
    by the header (points per frame, analog words per frame, data start, integer or
    floating-point storage). Intel, DEC and MIPS (SGI) processor types, integer and
    floating-point data, with or without analog channels, are read.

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
        Missing, empty, corrupt or truncated file; an unknown processor type; a header that
        disagrees with the parameters on the layout of the data block (points per frame,
        integer or floating-point storage); no 3D points or no frames; unknown
        ``POINT:UNITS``; a non-positive rate; fewer labels than points. Always one line
        naming the file.

    Warns
    -----
    MocapWarning
        ``POINT:UNITS`` missing (millimetres assumed); model outputs left out; empty or
        duplicate labels renamed (``point7``; the second ``RANK`` becomes ``RANK_2``).
    """
    path = check_input_file(path)
    lay = _layout(path, strict=True)
    params = _parameters(path, lay)
    if not params:
        raise InputFileError(path, "the parameter section holds no parameters (no POINT:LABELS, POINT:UNITS, "
                                   "...); the 3D points cannot be named")
    if "POINT" not in params:
        raise InputFileError(path, "no POINT parameter group: no 3D points in the file (analog-only C3D?)")
    point = params["POINT"]
    if lay["data_start"] < 2 and _scalar(point.get("DATA_START")):  # header word 9 left 0
        lay = dict(lay, data_start=int(_scalar(point["DATA_START"])) % 65536)
    if int(lay["n_points"]) == 0 and not _scalar(point.get("USED")):
        raise InputFileError(path, "no 3D points in the file (POINT:USED = 0; analog-only C3D?)",
                             field="POINT:USED")
    scale = _point_scale(path, point, lay)
    T = _frame_count(path, params, point, lay)
    lay = _settle_layout(path, params, point, lay, T)
    M = int(lay["n_points"])
    if M == 0:
        raise InputFileError(path, "no 3D points in the file (POINT:USED = 0; analog-only C3D?)",
                             field="POINT:USED")
    _check_size(path, lay, T)

    labels = _point_labels(path, point, M)
    rate = _point_rate(path, point, lay)
    units, units_scale = _point_units(path, point)

    block = _data_block(path, lay, T)  # (T, stride) in file units, or raw integers
    cols = block[:, : 4 * M].reshape(T, M, 4)
    xyz_file = cols[..., :3] * (abs(scale) if not lay["is_float"] else 1.0)
    res, masks = decode_point_words(cols[..., 3], scale)

    xyz = xyz_file * units_scale  # (T, M, 3) metres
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
    first = max(int(lay["first"]) - 1, 0)  # 0-based, as ezc3d reports it
    return C3DPoints(markers3d=m3d, rate_hz=rate, units=units, units_scale=units_scale, point_scale=scale,
                     residual=res, camera_masks=masks if has_mask.any() else None, status=status,
                     first_frame=first, skipped=skipped)


def _layout(path: Path, strict: bool = False):
    """What the 512-byte header and the parameter section's first bytes say about the file.

    Returns a dict (``endian``, ``processor``, ``dec``, ``is_float``, ``n_points``,
    ``analog_words``, ``first``, ``last``, ``data_start``, ``param_start``,
    ``param_blocks``, ``header_scale``, ``header_rate``, ``size``), or None when the file is
    not a C3D (``strict=False``); with ``strict=True`` an InputFileError says why instead.
    """
    def bad(msg):
        if strict:
            raise InputFileError(path, f"not a readable C3D file: {msg}")
        return None

    size = path.stat().st_size
    with open(path, "rb") as fh:
        head = fh.read(512)
        if len(head) < 512:
            return bad(f"{size} bytes, shorter than the 512-byte C3D header (truncated?)")
        if head[1] != 0x50:
            return bad(f"byte 2 of the header is {head[1]}, not 80 (0x50), the C3D key")
        param_start = max(head[0] - 1, 0) * 512
        fh.seek(param_start)
        phead = fh.read(4)
    if len(phead) < 4:
        return bad(f"the header puts the parameter section at block {head[0]}, past the end of the file "
                   "(truncated?)")
    processor = phead[3]
    if processor not in PROCESSORS:
        return bad(f"processor type {phead[3]} in the parameter section (expected 84 Intel, 85 DEC "
                   "or 86 MIPS)")
    endian = ">" if processor == 86 else "<"
    words = struct.unpack(endian + "12H", head[:24])
    dec = processor == 85
    scale_bytes = head[12:16]
    header_scale = float(_floats(scale_bytes, processor)[0])
    header_rate = float(_floats(head[20:24], processor)[0])
    is_float = header_scale < 0
    return dict(endian=endian, processor=processor, dec=dec, is_float=is_float, n_points=words[1],
                analog_words=words[2], first=words[3], last=words[4], data_start=words[8],
                param_start=param_start, param_blocks=phead[2], header_scale=header_scale,
                header_rate=header_rate, size=size)


def _floats(raw: bytes, processor: int) -> np.ndarray:
    """4-byte floats of a C3D file of this processor type, as float64."""
    if processor == 85:
        return dec_to_float(np.frombuffer(raw, dtype=np.uint8))
    return np.frombuffer(raw, dtype=(">f4" if processor == 86 else "<f4")).astype(float)


def _parameters(path: Path, lay: dict) -> dict:
    """The parameter section: {GROUP: {NAME: value}}, names upper case.

    A value is a list of str for character parameters (one string per entry of the first
    dimension), else a flat ndarray (uint8, int16 or float64). The walk follows the records'
    offsets within the section (the header's block count, or up to the data block) and stops
    at a zero offset, a zero-length name, or an offset that leaves the section; a broken
    record ends the walk rather than the reading (c3d.org sample18).
    """
    start = lay["param_start"]
    data_at = (lay["data_start"] - 1) * 512 if lay["data_start"] >= 1 else 0
    length = lay["param_blocks"] * 512
    if data_at > start:
        length = max(length, data_at - start)
    with open(path, "rb") as fh:
        fh.seek(start)
        buf = fh.read(length)
    e = lay["endian"]
    groups_by_id: dict = {}
    pending: list = []  # (group id, name, value)
    pos = 4
    n = len(buf)
    for _ in range(100000):
        if pos + 2 > n:
            break
        nchars = abs(struct.unpack("b", buf[pos:pos + 1])[0])
        gid = struct.unpack("b", buf[pos + 1:pos + 2])[0]
        if nchars == 0 or pos + 2 + nchars + 2 > n:
            break
        name = buf[pos + 2:pos + 2 + nchars].decode("latin-1").strip(" \x00").upper()
        off_at = pos + 2 + nchars
        offset = struct.unpack(e + "h", buf[off_at:off_at + 2])[0]
        body = off_at + 2
        nxt = off_at + offset if offset > 0 else None
        if gid < 0:
            groups_by_id[-gid] = name
        elif gid > 0:
            value = _parameter_value(buf, body, lay, end=min(nxt, n) if nxt is not None else n)
            if value is not None:
                pending.append((gid, name, value))
        if nxt is None or nxt <= pos or nxt > n:
            break
        pos = nxt
    params: dict = {}
    for gid, name, value in pending:
        group = groups_by_id.get(gid)
        if group is not None:
            params.setdefault(group, {}).setdefault(name, value)
    for group in groups_by_id.values():
        params.setdefault(group, {})
    return params


def _parameter_value(buf: bytes, at: int, lay: dict, end: int):
    """The value of the parameter record whose type byte is at ``at`` (None if it does not fit)."""
    if at + 2 > end:
        return None
    ptype = struct.unpack("b", buf[at:at + 1])[0]
    ndim = buf[at + 1]
    if ptype not in (-1, 1, 2, 4) or at + 2 + ndim > end:
        return None
    dims = list(buf[at + 2:at + 2 + ndim])
    count = int(np.prod(dims)) if dims else 1
    start = at + 2 + ndim
    nbytes = count * abs(ptype)
    if start + nbytes > end:
        return None
    raw = buf[start:start + nbytes]
    if ptype == -1:
        if len(dims) <= 1:
            return [_decode_text(raw)]
        w = dims[0]
        return [_decode_text(raw[i:i + w]) for i in range(0, len(raw), w)] if w else []
    if ptype == 1:
        return np.frombuffer(raw, dtype=np.uint8).copy()
    if ptype == 2:
        return np.frombuffer(raw, dtype=lay["endian"] + "i2").astype(np.int64)
    return _floats(raw, lay["processor"])


def _decode_text(raw: bytes) -> str:
    """A character parameter's entry: UTF-8 (what ezc3d, and so :func:`write_c3d`, writes)
    when it decodes as UTF-8, else Latin-1 (older files; every byte is a character)."""
    try:
        return raw.decode("utf-8")
    except UnicodeDecodeError:
        return raw.decode("latin-1")


def _param(group, name, default=None):
    """A parameter's value, or ``default``."""
    return group.get(name, default)


def _texts(value) -> list:
    """A character parameter's strings ([] for a missing or numeric parameter)."""
    return list(value) if isinstance(value, list) else []


def _scalar(value):
    """The first number of a numeric parameter value, or None."""
    if value is None or isinstance(value, list):
        return None
    v = np.asarray(value).ravel()
    return float(v[0]) if v.size else None


def _settle_layout(path: Path, params, point, lay: dict, T: int) -> dict:
    """Points and analog words per frame: the header's, unless the parameters disagree and
    only the parameters' layout fills the data block.

    The header (words 2 and 3) and the parameters (``POINT:USED``; ``ANALOG:USED`` x
    ``ANALOG:RATE / POINT:RATE``) both describe a frame. Exporters get one or the other
    wrong: BTS writes ``ANALOG:USED = 0`` with analog words in every frame (the header is
    right), MotionMonitor counts analog channels, not words, in the header (the parameters
    are right). The header decides when its layout ends within the last 512-byte block of
    the file; else the one other combination that does (warned about); else the header,
    which then fails the size check in one line.
    """
    hn, ha = int(lay["n_points"]), int(lay["analog_words"])
    used = _scalar(point.get("USED"))
    pn = int(used) % 65536 if used is not None else hn  # an int16 holding counts above 32767
    pa = ha
    analog = params.get("ANALOG", {})
    a_used, a_rate = _scalar(analog.get("USED")), _scalar(analog.get("RATE"))
    p_rate = _scalar(point.get("RATE")) or lay["header_rate"]
    if a_used is not None and a_rate and p_rate and a_rate > 0 and p_rate > 0:
        ratio = a_rate / p_rate
        if abs(ratio - round(ratio)) < 1e-6 and round(ratio) >= 1:
            pa = (int(a_used) % 65536) * int(round(ratio))
        elif int(a_used) == 0:
            pa = 0
    elif a_used is not None and int(a_used) == 0:
        pa = 0
    if (pn, pa) == (hn, ha):
        return lay
    word = 4 if lay["is_float"] else 2
    room = lay["size"] - (lay["data_start"] - 1) * 512

    def fits(n, a):
        return 0 <= room - T * (4 * n + a) * word < 512

    said = f"{hn} points and {ha} analog words per frame in the header, {pn} and {pa} in the parameters"
    if fits(hn, ha):
        warnings.warn(f"{path}: {said} (POINT:USED, ANALOG:USED x ANALOG:RATE / POINT:RATE); the header's "
                      "layout fills the data block: decoded by the header", MocapWarning, stacklevel=3)
        return lay
    others = [c for c in dict.fromkeys([(pn, pa), (pn, ha), (hn, pa)]) if c != (hn, ha) and fits(*c)]
    if len(others) == 1:
        n, a = others[0]
        warnings.warn(f"{path}: {said}; only {n} points and {a} analog words per frame fill the data block: "
                      "decoded so", MocapWarning, stacklevel=3)
        return dict(lay, n_points=n, analog_words=a)
    return lay


def _two_word_count(value) -> int | None:
    """A frame number stored as two 16-bit words, low word first (TRIAL:ACTUAL_*_FIELD)."""
    if value is None or isinstance(value, list):
        return None
    words = np.asarray(value).ravel()
    if words.size != 2:
        return None
    low, high = (int(w) % 65536 for w in words)
    return low + 65536 * high


def _frame_count(path: Path, params, point, lay) -> int:
    """Frames announced: the header's first..last, or, where the header cannot state more
    than 65535 frames, ``TRIAL:ACTUAL_START_FIELD``..``ACTUAL_END_FIELD`` (two 16-bit words
    each, as Vicon and the ``c3d`` package write them), ``POINT:LONG_FRAMES`` (a float) or
    ``POINT:FRAMES``, the first of these that says more."""
    first, last = int(lay["first"]), int(lay["last"])
    n = last - first + 1 if last >= first >= 1 else 0
    trial = params.get("TRIAL", {})
    start, end = _two_word_count(trial.get("ACTUAL_START_FIELD")), _two_word_count(trial.get("ACTUAL_END_FIELD"))
    if end is not None and end > 65535 and end >= last:
        n = end - (start if start is not None and 1 <= start <= end else 1) + 1
        return _checked_frame_count(path, lay, n)
    long_frames = _scalar(point.get("LONG_FRAMES"))
    if long_frames is not None and long_frames > max(n, 65535) and float(long_frames).is_integer():
        return _checked_frame_count(path, lay, int(long_frames))
    pf = _scalar(point.get("FRAMES"))
    if pf is not None:
        pf = int(pf) % 65536 if isinstance(point.get("FRAMES"), np.ndarray) and point["FRAMES"].dtype.kind == "i" \
            else int(pf)
        if pf > n and (last == 65535 or n == 0 or pf > 65535):
            n = pf
    return _checked_frame_count(path, lay, n)


def _checked_frame_count(path: Path, lay, n: int) -> int:
    if n <= 0:
        raise InputFileError(path, "the file has 3D points but no frames", field="POINT:FRAMES")
    if lay["data_start"] < 2 or (lay["data_start"] - 1) * 512 <= lay["param_start"]:
        raise InputFileError(path, f"not a readable C3D file: the header puts the data block at block "
                                   f"{lay['data_start']}, before the parameter section ends")
    return n


def _check_size(path: Path, lay: dict, n: int) -> None:
    """A one-line error if the data block is shorter than ``n`` frames of this layout."""
    word = 4 if lay["is_float"] else 2
    stride = 4 * int(lay["n_points"]) + int(lay["analog_words"])
    need = (lay["data_start"] - 1) * 512 + n * stride * word
    if lay["size"] < need:
        have = max(lay["size"] - (lay["data_start"] - 1) * 512, 0) // (stride * word)
        raise InputFileError(path, f"truncated or corrupt C3D: the header announces {n} frames "
                                   f"({need} bytes) but the file has {lay['size']} bytes "
                                   f"({have} complete frames)")
    if lay["size"] - need >= 512:      # more than the last block's padding: frames not announced
        have = (lay["size"] - (lay["data_start"] - 1) * 512) // (stride * word)
        warnings.warn(f"{path}: the data block has room for {have} frames (its last block's padding "
                      f"included) but the header and POINT:FRAMES announce {n}: the first {n} are read (a "
                      "frame count beyond 65535 that the file could not state?)", MocapWarning, stacklevel=3)


def _data_block(path: Path, lay: dict, T: int) -> np.ndarray:
    """The data block as (T, 4 x points + analog words) float64 values (integers as read)."""
    stride = 4 * int(lay["n_points"]) + int(lay["analog_words"])
    e = lay["endian"]
    if lay["is_float"]:
        dtype, per = ("u1", 4) if lay["dec"] else (e + "f4", 1)
    else:
        dtype, per = e + "i2", 1
    with open(path, "rb") as fh:
        fh.seek((lay["data_start"] - 1) * 512)
        block = np.fromfile(fh, dtype=dtype, count=T * stride * per)
    block = dec_to_float(block) if (lay["is_float"] and lay["dec"]) else block.astype(float)
    return block.reshape(T, stride)


def _point_scale(path: Path, point, lay) -> float:
    """``POINT:SCALE`` (the header's scale factor if the parameter is absent); its sign must
    agree with the header's, which decides integer or floating-point storage."""
    scale = _scalar(point.get("SCALE"))
    if scale is None or not np.isfinite(scale):
        scale = lay["header_scale"]
    if scale == 0:
        scale = lay["header_scale"] if lay["header_scale"] != 0 else 1.0
    if (scale < 0) != lay["is_float"]:
        hs = lay["header_scale"]
        raise InputFileError(path, f"the header's scale factor ({hs:g}) says {'floating-point' if hs < 0 else 'integer'}"
                                   f" data but POINT:SCALE ({scale:g}) says "
                                   f"{'floating-point' if scale < 0 else 'integer'}; refusing to guess",
                             field="POINT:SCALE")
    return float(scale)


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


def _point_labels(path: Path, point, M: int) -> list:
    labels = _texts(_param(point, "LABELS"))
    i = 2
    while f"LABELS{i}" in point:  # C3D stores more than 255 labels in LABELS2, LABELS3, ...
        labels.extend(_texts(_param(point, f"LABELS{i}")))
        i += 1
    labels = [str(s).rstrip(" \t\r\n\x00") for s in labels]
    if len(labels) < M:
        raise InputFileError(path, f"{M} 3D points but only {len(labels)} labels", field="POINT:LABELS")
    labels = labels[:M]  # files may carry spare labels beyond POINT:USED
    taken = set(labels)
    seen: dict = {}
    renamed = []
    for i, lab in enumerate(labels):
        if lab and lab not in seen:
            seen[lab] = i
            continue
        base = lab or f"point{i + 1}"  # an empty label: named after its (1-based) position
        new, k = base, 1 if not lab else 2
        while new in taken or new in seen:
            new, k = f"{base}_{k}", k + 1
        renamed.append(f"point {i + 1} '{lab}' -> '{new}'")
        labels[i] = new
        seen[new] = i
        taken.add(new)
    if renamed:
        warnings.warn(f"{path}: {len(renamed)} empty or duplicate POINT:LABELS renamed to keep marker names "
                      f"unique: {', '.join(renamed[:4])}{' ...' if len(renamed) > 4 else ''}",
                      MocapWarning, stacklevel=3)
    return labels


def _point_rate(path: Path, point, lay) -> float:
    rate = _scalar(_param(point, "RATE", None)) or 0.0
    if not rate > 0:  # BTS writes no POINT:RATE (c3d.org sample28): the header's frame rate
        rate = float(lay["header_rate"])
    if not (np.isfinite(rate) and rate > 0):
        raise InputFileError(path, f"point rate must be a positive number of Hz, got {rate}", field="POINT:RATE")
    return rate


def _point_units(path: Path, point):
    units = _texts(_param(point, "UNITS", None))
    units = units[0] if units else ""
    units = units.strip(" \x00").lower()
    if not units:
        warnings.warn(f"{path}: POINT:UNITS is empty; millimetres assumed", MocapWarning, stacklevel=3)
        units = "mm"
    units = UNIT_ALIASES.get(units, units)
    if units not in UNIT_SCALE_M:
        raise InputFileError(path, f"unknown units '{units}'; expected one of {', '.join(UNIT_SCALE_M)}",
                             field="POINT:UNITS")
    return units, UNIT_SCALE_M[units]


def _model_output_mask(point, labels) -> np.ndarray:
    outputs = set()
    for g in _MODEL_OUTPUT_GROUPS:
        outputs.update(str(s).rstrip(" \x00") for s in _texts(_param(point, g, None)))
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
        if not np.isin(st, (MEASURED, FILLED, MISSING, RECONSTRUCTED)).all():
            raise MocapValueError("status codes must be 0 (measured), 1 (filled), 2 (missing) or 3 (reconstructed)")
        bad = (st != MISSING) & ~finite
        if bad.any():
            t, m = np.argwhere(bad)[0]
            raise MocapValueError(f"{int(bad.sum())} sample(s) marked measured/filled/reconstructed have NaN coordinates "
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
    if T > 65535:
        _add_long_frame_count(c, int(first_frame), T)
    data = np.ones((4, M, T))
    data[:3] = xyz.transpose(2, 1, 0)
    c["data"]["points"] = data
    # ezc3d writes the residual word with its bytes swapped and a header scale of -1: it
    # gets "valid" / "invalid" only, and the words and the header scale are set afterwards.
    c["data"]["meta_points"] = {"residuals": np.where(missing, -1.0, 0.0).T[None].copy(),
                                "camera_masks": np.zeros((N_CAMERA_BITS, M, T), dtype=bool)}
    _write_via_temp(c, path, -scale, words)


def _add_long_frame_count(c, first_frame: int, T: int) -> None:
    """State a count beyond 65535 frames where readers look for it (c3d.org, "Maintaining C3D
    frame count compatibility"): ``TRIAL:ACTUAL_START_FIELD`` / ``ACTUAL_END_FIELD`` (1-based
    frame numbers, two 16-bit words each, low first) and ``POINT:LONG_FRAMES`` (a float). The
    header's 16-bit range and ``POINT:FRAMES`` cannot hold it."""
    def words(n):
        low = n % 65536
        return np.array([low - 65536 if low > 32767 else low, n // 65536])  # stored as int16

    for name, frame in (("ACTUAL_START_FIELD", first_frame + 1), ("ACTUAL_END_FIELD", first_frame + T)):
        c.add_parameter("TRIAL", name, [0, 0])
        param = c["parameters"]["TRIAL"][name]
        param["type"], param["value"] = 2, words(frame)  # ezc3d stores integer lists as floats
    c.add_parameter("POINT", "LONG_FRAMES", [float(T)])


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
