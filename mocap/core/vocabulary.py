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
STATUS_NAMES = ("measured", "filled", "missing")
"""Names of the status codes, indexed by code (as written in the ``status`` columns)."""
STATUS_CODES = {name: code for code, name in enumerate(STATUS_NAMES)}
"""Status name -> code."""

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
