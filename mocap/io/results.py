"""Readers of the tables the pipeline writes into a trial's ``out/`` (formats.md).

``joints.csv`` (RCM inverse kinematics), ``sar_joints.csv`` and ``sar_forces.csv`` (the SAR
stage), ``torques.csv`` and ``motors.csv`` (dynamics), ``*_tipforce.csv`` (``mocap sar
tipforce``) and the batch table of ``mocap run --table``. ``markers3d.csv`` and
``kinematics.csv`` have their own modules (:mod:`~mocap.io.markers3d`,
:mod:`~mocap.io.kinematics`).

Every named reader returns a typed table, :class:`~mocap.core.types.Joints` for
``joints.csv`` and :class:`~mocap.core.types.ResultTable` for the others, whose
``.to_dataframe()`` is the table with one row per frame: ``frame`` as integers, every
column whose name ends in an SI unit (``_m``, ``_rad``, ``_s``, ``_n``, ``_nm``, ``_v``,
``_a`` ...) as floats (empty cells NaN), other columns (``status``, ``saturated`` flags) as
pandas reads them; ``table["col"]`` and ``table.columns`` work on the typed table as on
that DataFrame. Until round 3 the readers returned the DataFrame itself; it stays
available as ``.to_dataframe()`` and from :func:`read_result_table` (docs/api.md). Problems
raise :class:`~mocap.core.errors.InputFileError` naming the file, row and column.
"""

from __future__ import annotations

from mocap.core.types import Joints, ResultTable
from mocap.core.vocabulary import JOINT_COLUMNS, XYZ

from .tables import check_input_file, csv_header, read_csv_checked

#: Column-name endings that mark a number in an SI unit (formats.md: the unit is in the name).
UNIT_SUFFIXES = ("_m", "_rad", "_s", "_s2", "_s3", "_n", "_nm", "_v", "_a", "_w", "_hz", "_px", "_kg")

#: joints.csv columns read as numbers: time, the joints with their rates, the tip, the RCM miss.
JOINTS_NUMERIC = (["time_s"] + [c + s for c in JOINT_COLUMNS for s in ("", "_s", "_s2")]
                  + [f"tip_{a}_m" for a in XYZ] + ["rcm_miss_m"])


def _header(path) -> list:
    """The table's column names, in its own CSV dialect (:func:`~mocap.io.tables.csv_header`)."""
    return csv_header(path)


def read_result_table(path, *, required=("time_s",)):
    """Read any per-frame table of ``out/``: unit columns as floats, ``frame`` as integers.

    Parameters
    ----------
    path : path-like
    required : sequence of str
        Columns that must be present.

    Returns
    -------
    pandas.DataFrame
        One row per frame, the file's columns in its order. The untyped reader of any
        table (the named readers below wrap its result in a typed table).

    Raises
    ------
    InputFileError
        Missing or empty file, a missing required column, a non-number in a unit column.
    """
    path = check_input_file(path)
    numeric = [c for c in _header(path) if c.endswith(UNIT_SUFFIXES) and c != "frame"]
    return read_csv_checked(path, required=list(required), numeric=numeric, integer=["frame"])


def read_joints(path):
    """Read ``joints.csv``: RCM joint trajectories (formats.md).

    Parameters
    ----------
    path : path-like

    Returns
    -------
    Joints
        ``.phi1_rad`` ..., ``.q`` (T, 3), ``.dq``, ``.ddq``, ``.tip_m`` (T, 3),
        ``.rcm_miss_m``, ``.status`` (codes) as arrays; ``.to_dataframe()`` (what this
        reader returned until round 3): ``time_s``; ``phi1_rad, phi2_rad, s3_m`` and their
        ``_s`` / ``_s2`` rates (rad/s, m/s, rad/s², m/s²); ``tip_x_m`` ...; ``rcm_miss_m``;
        ``status`` and ``derivative_status`` (names of
        :data:`mocap.core.vocabulary.STATUS_NAMES`) when present.
    """
    return Joints(read_csv_checked(path, required=["time_s", *JOINT_COLUMNS], numeric=JOINTS_NUMERIC,
                                   optional=["status", "derivative_status"]), str(path))


def read_sar_joints(path):
    """Read ``sar_joints.csv``: the SAR's joints q1..q5 (m, rad) and points A, D per frame.

    Returns
    -------
    ResultTable
        Its ``.to_dataframe()``: see :func:`read_result_table`.
    """
    return ResultTable(read_result_table(path), str(path))


def read_sar_forces(path):
    """Read ``sar_forces.csv``: forces at A, B and the tip D per frame (``fa_x_n`` ..., N, frame 0).

    Returns
    -------
    ResultTable
        Its ``.to_dataframe()``: see :func:`read_result_table`.
    """
    return ResultTable(read_result_table(path), str(path))


def read_torques(path):
    """Read ``torques.csv``: joint torques (``tau_<joint>_nm``, N·m) or forces (``f_<joint>_n``, N).

    Returns
    -------
    ResultTable
        ``frame, time_s`` and the full and gravity-only loads per joint.
    """
    return ResultTable(read_result_table(path), str(path))


def read_motors(path):
    """Read ``motors.csv``: per actuated joint the drive's voltage (V), current (A), torque (N·m),
    speed (rad/s), tracking error and saturation flag.

    Returns
    -------
    ResultTable
        Its ``.to_dataframe()``: see :func:`read_result_table`.
    """
    return ResultTable(read_result_table(path), str(path))


def read_tip_forces(path):
    """Read a ``*_tipforce.csv`` of ``mocap sar tipforce``: the tip force per sample.

    Returns
    -------
    ResultTable
        ``frame`` / ``time_s`` when the input had them; ``fdx_n, fdy_n, fdz_n`` (force on the
        tip, N, frame 0), ``fbx_n ...`` (support reaction, N), ``valid`` (1 = solved),
        ``reason`` and ``noise_gain``.
    """
    return ResultTable(read_result_table(path, required=[f"fd{a}_n" for a in XYZ]), str(path))


def read_batch_table(path):
    """Read the batch table of ``mocap run ... --table FILE``: one row per trial.

    Returns
    -------
    ResultTable
        ``trial``, ``status`` (ok, failed, up-to-date), ``reason``, then the key figures and
        the numeric skill metrics of each trial.
    """
    path = check_input_file(path)
    numeric = [c for c in _header(path) if c.endswith(UNIT_SUFFIXES)]
    return ResultTable(read_csv_checked(path, required=["trial", "status"], numeric=numeric, text=["trial", "status"]),
                       str(path))
