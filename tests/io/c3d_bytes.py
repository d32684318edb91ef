"""Build C3D files byte by byte, per the C3D file format (c3d.org), for the reader's tests.

Independent of mocap's reader and of ezc3d's writer: header, parameter section and data
block are packed here from the spec, for the Intel (84), DEC (85) and MIPS (86) processor
types, integer (scale > 0) or floating-point (scale < 0) storage, with analog words.
"""

from __future__ import annotations

import struct

import numpy as np

INTEL, DEC, MIPS = 84, 85, 86


def _f4(values, processor) -> bytes:
    v = np.asarray(values, dtype=np.float64).ravel()
    if processor == MIPS:
        return v.astype(">f4").tobytes()
    if processor == DEC:  # DEC F-float: the IEEE pattern of value / 4 ... with the two words swapped
        b = np.frombuffer((v * 4.0).astype("<f4").tobytes(), np.uint8).reshape(-1, 4)[:, [2, 3, 0, 1]]
        return b.tobytes()
    return v.astype("<f4").tobytes()


def _i2(values, processor) -> bytes:
    return np.asarray(values).astype(">i2" if processor == MIPS else "<i2").tobytes()


def _param(gid, name, kind, value, processor) -> bytes:
    """One parameter record without its offset word resolved (returned with a placeholder)."""
    nm = name.encode()
    if kind == "c":
        texts = [value] if isinstance(value, str) else list(value)
        w = max((len(t) for t in texts), default=0)
        body = b"".join(t.ljust(w).encode() for t in texts)
        dims = [w] if isinstance(value, str) else [w, len(texts)]
        head = struct.pack("bB", -1, len(dims)) + bytes(dims)
    elif kind == "i":
        vals = np.atleast_1d(value)
        body = _i2(vals, processor)
        dims = [] if np.ndim(value) == 0 else [len(vals)]
        head = struct.pack("bB", 2, len(dims)) + bytes(dims)
    else:
        vals = np.atleast_1d(value)
        body = _f4(vals, processor)
        dims = [] if np.ndim(value) == 0 else [len(vals)]
        head = struct.pack("bB", 4, len(dims)) + bytes(dims)
    rest = head + body + b"\x00"  # no description
    return struct.pack("bb", len(nm), gid) + nm, rest


def build_c3d(path, *, processor=INTEL, scale=-0.1, xyz=None, words=None, analog=None, labels=None,
              rate=100.0, units="mm", analog_used=None, header_analog_words=None, extra_point=None,
              header_points=None, point_used=None, first_frame=1, analog_rate=None):
    """Write a C3D file.

    xyz : (T, M, 3) coordinates in file units (integers are rounded to steps of |scale| when
    scale > 0); words : (T, M) the fourth word of each point (as an integer); analog : (T, A)
    analog words per frame (stored raw, integer or float as the points). analog_used sets
    ANALOG:USED (default: A); header_analog_words the header's word 3 (default: A);
    analog_rate ANALOG:RATE (default: the point rate); header_points the header's word 2 and
    point_used POINT:USED (default: M).
    """
    xyz = np.asarray(xyz, float)
    T, M = xyz.shape[:2]
    words = np.zeros((T, M)) if words is None else np.asarray(words, float)
    analog = np.zeros((T, 0)) if analog is None else np.asarray(analog, float)
    A = analog.shape[1]
    labels = labels or [f"M{i}" for i in range(M)]
    is_float = scale < 0
    point_params = [("USED", "i", point_used if point_used is not None else M), ("SCALE", "f", scale),
                    ("RATE", "f", rate), ("FRAMES", "i", T), ("UNITS", "c", units), ("LABELS", "c", labels),
                    ("DATA_START", "i", 0)]  # patched below
    point_params += list(extra_point or [])
    aused = A if analog_used is None else analog_used
    analog_params = [("USED", "i", aused)]
    if analog_rate is not False:  # False: no ANALOG:RATE, as BTS writes
        analog_params.append(("RATE", "f", rate if analog_rate is None else analog_rate))
    if aused:
        analog_params += [("LABELS", "c", [f"A{i}" for i in range(aused)]), ("SCALE", "f", [1.0] * aused),
                          ("OFFSET", "i", [0] * aused), ("GEN_SCALE", "f", 1.0), ("UNITS", "c", ["V"] * aused)]
    records = []
    for gid, gname, plist in ((1, "POINT", point_params), (2, "ANALOG", analog_params)):
        nm = gname.encode()
        records.append((struct.pack("bb", len(nm), -gid) + nm, b"\x00"))
        for name, kind, value in plist:
            records.append(_param(gid, name, kind, value, processor))

    def section(data_start):
        out = bytearray(b"\x01\x50\x00" + bytes([processor]))
        for i, (lead, rest) in enumerate(records):
            last = i == len(records) - 1
            off = 0 if last else 2 + len(rest)
            if lead.endswith(b"DATA_START") or lead[2:] == b"DATA_START":
                rest = rest[:3] + _i2([data_start], processor) + rest[5:]
            out += lead + _i2([off], processor) + rest
        nblocks = -(-len(out) // 512)
        out[2] = nblocks
        return bytes(out.ljust(nblocks * 512, b"\x00")), nblocks

    sec, nblocks = section(0)
    data_start = 2 + nblocks
    sec, _ = section(data_start)
    hdr_pts = M if header_points is None else header_points
    hdr_aw = A if header_analog_words is None else header_analog_words
    header = bytearray(512)
    header[0], header[1] = 2, 0x50
    header[2:12] = _i2([hdr_pts, hdr_aw, first_frame, first_frame + T - 1, 10], processor)
    header[12:16] = _f4([scale], processor)
    header[16:20] = _i2([data_start, 1 if A else 0], processor)
    header[20:24] = _f4([rate], processor)
    frames = np.concatenate([np.concatenate([xyz, words[..., None]], axis=2).reshape(T, 4 * M), analog], axis=1)
    if is_float:
        data = _f4(frames, processor)
    else:
        cols = frames.copy()
        pts = cols[:, : 4 * M].reshape(T, M, 4)
        pts[..., :3] = np.round(pts[..., :3] / abs(scale))
        data = _i2(np.round(cols).astype(np.int64), processor)
    body = bytes(header) + sec + data
    with open(path, "wb") as fh:
        fh.write(body.ljust(-(-len(body) // 512) * 512, b"\x00"))
    return path
