"""Names and codes shared by every layer: sample status, joints, coordinate columns.

One home for them, so that a stage, a reader and the report cannot disagree.
"""

from __future__ import annotations

MEASURED = 0
"""Status: the sample was measured (valid in the input)."""
FILLED = 1
"""Status: the sample was missing in the input and has been filled."""
MISSING = 2
"""Status: the sample is missing (NaN) in the output."""
RECONSTRUCTED = 3
"""Status: the sample was not triangulated but placed from the tool's pose, fitted to the
frame's 2D observations and the trocar (the reconstruct stage); never mixed with measured."""
STATUS_NAMES = ("measured", "filled", "missing", "reconstructed")
"""Names of the status codes, indexed by code (as written in the ``status`` columns)."""
STATUS_CODES = {name: code for code, name in enumerate(STATUS_NAMES)}
"""Status name -> code."""
STATUS_RANK = (0, 2, 3, 1)
"""How bad each status code is (indexed by code): measured < reconstructed < filled < missing.

A value computed from several samples takes the worst of their statuses
(:func:`worst_status`); the codes themselves are not in that order since ``reconstructed``
came last."""


def worst_status(status, axis=None):
    """The worst status (by :data:`STATUS_RANK`) along ``axis`` of an array of status codes.

    >>> import numpy as np
    >>> worst_status(np.array([[0, 3], [3, 1], [2, 3]]), axis=1)
    array([3, 1, 2], dtype=int8)
    """
    import numpy as np

    rank = np.asarray(STATUS_RANK, dtype=np.int8)
    by_rank = np.argsort(rank).astype(np.int8)          # rank -> code
    return by_rank[rank[np.asarray(status, dtype=np.intp)].max(axis=axis)]


def combine_status(a, b):
    """Element-wise worst of two status-code arrays (:data:`STATUS_RANK`)."""
    import numpy as np

    return worst_status(np.stack(np.broadcast_arrays(np.asarray(a), np.asarray(b))), axis=0)

XYZ = ("x", "y", "z")
"""Axis letters of the coordinate columns."""

JOINT_NAMES = ("phi1", "phi2", "s3")
"""The RCM robot's joints: two rotations about the trocar and the insertion depth."""
JOINT_UNITS = {"phi1": "rad", "phi2": "rad", "s3": "m"}
"""SI unit of each RCM joint's position."""
JOINT_COLUMNS = tuple(f"{j}_{JOINT_UNITS[j]}" for j in JOINT_NAMES)
"""Position columns of ``joints.csv``: ``phi1_rad, phi2_rad, s3_m``."""

POSITION_COLUMNS = {
    "filled": [f"{a}_filled_m" for a in XYZ],
    "position": [f"{a}_m" for a in XYZ],
    "velocity": [f"v{a}_m_s" for a in XYZ],
    "acceleration": [f"a{a}_m_s2" for a in XYZ],
    "jerk": [f"j{a}_m_s3" for a in XYZ],
}
"""The coordinate columns of ``kinematics.csv`` by quantity."""

MARKERS3D_COLUMNS = ("frame", "time_s", "marker", "x_m", "y_m", "z_m", "residual_px", "n_cameras")
"""Columns of ``markers3d.csv``, in order."""

#: Support reaction at B (the SAR's frictionless support) in torques.csv, base frame (N):
#: with the full loads and with the gravity-only loads.
SUPPORT_COLUMNS = tuple(f"fb_{a}_n" for a in XYZ)
SUPPORT_GRAVITY_COLUMNS = tuple(f"fb_{a}_gravity_n" for a in XYZ)

UNIT_TOKENS = ("m", "rad", "px", "n", "nm", "s")
"""First word of a unit in a column name (``x_m``, ``phi1_rad_s``, ``residual_px``)."""


def sd_column(column: str) -> str:
    """Name of the standard-deviation column beside ``column``: ``_sd`` before the unit.

    ``x_m -> x_sd_m``, ``vx_m_s -> vx_sd_m_s``, ``phi1_rad_s -> phi1_sd_rad_s``,
    ``tip_x_m -> tip_x_sd_m`` (formats.md, "Round 2 additions").
    """
    parts = column.split("_")
    for i in range(1, len(parts)):
        if parts[i] in UNIT_TOKENS:
            return "_".join(parts[:i] + ["sd"] + parts[i:])
    raise ValueError(f"column {column!r} has no unit to insert _sd before")


SD_POSITION_COLUMNS = {key: [sd_column(c) for c in cols] for key, cols in POSITION_COLUMNS.items()
                       if key != "filled"}
"""Standard-deviation columns of ``kinematics.csv`` by quantity (``x_sd_m``, ``vx_sd_m_s`` ...)."""
MARKERS3D_SD_COLUMNS = tuple(sd_column(f"{a}_m") for a in XYZ)
"""Optional standard-deviation columns of ``markers3d.csv``: ``x_sd_m, y_sd_m, z_sd_m``."""
