"""``kinematics.csv`` and ``joints.csv``: the conditioned trajectories and the RCM joints.

kinematics.csv (docs/formats.md): one row per frame and marker, ``frame,time_s,marker,status``,
gap-filled unfiltered position ``x_filled_m ...``, filtered position ``x_m ...``, velocity
``vx_m_s ...``, acceleration ``ax_m_s2 ...`` and jerk ``jx_m_s3 ...``. Beyond docs/formats.md,
``v_status``, ``a_status`` and ``j_status`` give the status of each derivative (a
derivative whose stencil touches a filled sample is ``filled``, one that touches a
missing sample is ``missing``).
"""

from __future__ import annotations

import numpy as np

from ..core.types import Kinematics  # noqa: F401  (re-exported: the type this module reads and writes)
from ..core.vocabulary import MISSING, POSITION_COLUMNS, SD_POSITION_COLUMNS, STATUS_CODES, STATUS_NAMES

#: Kinematics attribute holding each quantity's standard deviations.
_SD_FIELDS = {"position": "position_sd_m", "velocity": "velocity_sd_m_s",
              "acceleration": "acceleration_sd_m_s2", "jerk": "jerk_sd_m_s3"}
from .tables import read_csv_checked, tiled_names, write_table


def _status_text(codes):
    """Status names of the codes, as a categorical (the CSV writer takes its codes as they are)."""
    import pandas as pd

    codes = np.asarray(codes).ravel()
    if codes.size and (codes.min() < 0 or codes.max() >= len(STATUS_NAMES)):
        return np.asarray(STATUS_NAMES, dtype=object)[codes]
    return pd.Categorical.from_codes(codes, STATUS_NAMES)


def write_kinematics(path, k: Kinematics) -> None:
    """Write ``kinematics.csv`` atomically (frame-major, one row per frame and marker).

    Parameters
    ----------
    path : path-like
    k : Kinematics
        Arrays (T, M, 3) in SI units and status (T, M) codes, written as status names.
    """
    import pandas as pd

    T, M = k.status.shape
    cols = {
        "frame": np.repeat(k.frames, M),
        "time_s": np.repeat(k.time_s, M),
        "marker": tiled_names(k.markers, T),
        "status": _status_text(k.status),
    }
    for key, arr in (("filled", k.filled_m), ("position", k.position_m), ("velocity", k.velocity_m_s),
                     ("acceleration", k.acceleration_m_s2), ("jerk", k.jerk_m_s3)):
        for i, name in enumerate(POSITION_COLUMNS[key]):
            cols[name] = arr[..., i].ravel()
    for key, attr in _SD_FIELDS.items():     # optional _sd columns (docs/uncertainty.md)
        sd = getattr(k, attr)
        if sd is not None:
            for i, name in enumerate(SD_POSITION_COLUMNS[key]):
                cols[name] = sd[..., i].ravel()
    cols["v_status"] = _status_text(k.v_status)
    cols["a_status"] = _status_text(k.a_status)
    cols["j_status"] = _status_text(k.j_status)
    write_table(path, pd.DataFrame(cols))


def read_kinematics(path) -> Kinematics:
    """Read ``kinematics.csv`` back into arrays.

    Parameters
    ----------
    path : path-like
        A ``kinematics.csv`` (formats.md).

    Returns
    -------
    Kinematics
        Positions (T, M, 3) m, velocity m/s, acceleration m/s², jerk m/s³ and their status (T, M).
    """
    import pandas as pd

    numeric = [c for cols in POSITION_COLUMNS.values() for c in cols] + ["time_s"]
    sd_cols = [c for cols in SD_POSITION_COLUMNS.values() for c in cols]
    df = read_csv_checked(path, required=["frame", "time_s", "marker", "status"] + numeric,
                          numeric=numeric + sd_cols, integer=["frame"], text=["marker", "status"])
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
    sds = {attr: (grid(SD_POSITION_COLUMNS[key]) if all(c in df.columns for c in SD_POSITION_COLUMNS[key]) else None)
           for key, attr in _SD_FIELDS.items()}
    return Kinematics(np.arange(f0, f0 + T), time, tuple(map(str, markers)), grid(POSITION_COLUMNS["filled"]),
                      grid(POSITION_COLUMNS["position"]), grid(POSITION_COLUMNS["velocity"]),
                      grid(POSITION_COLUMNS["acceleration"]), grid(POSITION_COLUMNS["jerk"]), status("status"),
                      status("v_status"), status("a_status"), status("j_status"), **sds)
