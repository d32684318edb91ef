"""``kinematics.csv`` and ``joints.csv``: the conditioned trajectories and the RCM joints.

kinematics.csv (formats.md): one row per frame and marker, ``frame,time_s,marker,status``,
gap-filled unfiltered position ``x_filled_m ...``, filtered position ``x_m ...``, velocity
``vx_m_s ...``, acceleration ``ax_m_s2 ...`` and jerk ``jx_m_s3 ...``. Beyond formats.md,
``v_status``, ``a_status`` and ``j_status`` give the status of each derivative (a
derivative whose stencil touches a filled sample is ``filled``, one that touches a
missing sample is ``missing``).
"""

from __future__ import annotations

import numpy as np

from ..core.types import Kinematics  # noqa: F401  (re-exported: the type this module reads and writes)
from ..core.vocabulary import MISSING, POSITION_COLUMNS, STATUS_CODES, STATUS_NAMES
from .tables import read_csv_checked, write_table


def _status_text(codes):
    return np.asarray(STATUS_NAMES, dtype=object)[np.asarray(codes).ravel()]


def write_kinematics(path, k: Kinematics) -> None:
    """Write ``kinematics.csv`` atomically (frame-major, one row per frame and marker)."""
    import pandas as pd

    T, M = k.status.shape
    cols = {
        "frame": np.repeat(k.frames, M),
        "time_s": np.repeat(k.time_s, M),
        "marker": np.tile(np.asarray(k.markers, dtype=object), T),
        "status": _status_text(k.status),
    }
    for key, arr in (("filled", k.filled_m), ("position", k.position_m), ("velocity", k.velocity_m_s),
                     ("acceleration", k.acceleration_m_s2), ("jerk", k.jerk_m_s3)):
        for i, name in enumerate(POSITION_COLUMNS[key]):
            cols[name] = arr[..., i].ravel()
    cols["v_status"] = _status_text(k.v_status)
    cols["a_status"] = _status_text(k.a_status)
    cols["j_status"] = _status_text(k.j_status)
    write_table(path, pd.DataFrame(cols))


def read_kinematics(path) -> Kinematics:
    """Read ``kinematics.csv`` back into arrays."""
    import pandas as pd

    numeric = [c for cols in POSITION_COLUMNS.values() for c in cols] + ["time_s"]
    df = read_csv_checked(path, required=["frame", "time_s", "marker", "status"] + numeric, numeric=numeric,
                          integer=["frame"], text=["marker", "status"])
    codes, markers = pd.factorize(df["marker"].to_numpy(), sort=False)
    frame = df["frame"].to_numpy()
    f0 = int(frame.min())
    T, M = int(frame.max()) - f0 + 1, len(markers)
    idx = (frame - f0, codes)

    def grid(names):
        out = np.full((T, M, 3), np.nan)
        out[idx] = df[names].to_numpy(float)
        return out

    def status(col):
        out = np.full((T, M), MISSING, dtype=np.int8)
        if col in df.columns:
            out[idx] = df[col].map(STATUS_CODES).fillna(MISSING).to_numpy(np.int8)
        return out

    time = np.full(T, np.nan)
    time[frame - f0] = df["time_s"].to_numpy(float)
    return Kinematics(np.arange(f0, f0 + T), time, tuple(map(str, markers)), grid(POSITION_COLUMNS["filled"]),
                      grid(POSITION_COLUMNS["position"]), grid(POSITION_COLUMNS["velocity"]),
                      grid(POSITION_COLUMNS["acceleration"]), grid(POSITION_COLUMNS["jerk"]), status("status"),
                      status("v_status"), status("a_status"), status("j_status"))
