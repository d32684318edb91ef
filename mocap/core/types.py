"""The types that pass between stages and files.

* :class:`Observations2D`: pixel observations ``(C, T, M, 2)`` of M markers by C cameras;
* :class:`Markers3D`: triangulated or imported 3D markers ``(T, M, 3)`` with residuals;
* :class:`Kinematics`: conditioned trajectories (filled, filtered, v, a, jerk) with status;
* :class:`JointTrajectory`: RCM joints ``phi1, phi2, s3`` with the tip and shaft direction;
* :class:`ResultTable`: a per-frame table of a trial's ``out/`` (``torques.csv`` ...), and
  :class:`Joints`, the one of ``joints.csv`` with its joints as arrays;
* :class:`SarSamples`: the poses and forces of a SAR samples / trajectory file.

Status arrays hold the codes of :mod:`mocap.core.vocabulary` (``MEASURED``, ``FILLED``,
``MISSING``).

Every type prints short (class, shapes, names, not the data; the unit is in each field's
name), and the tabular ones have ``.to_dataframe()``, the table of their file's columns
(docs/api.md, "Readers and their types").
"""

from __future__ import annotations

import dataclasses
import os
import warnings
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np

from mocap.core.errors import MocapValueError
from mocap.core.vocabulary import (
    JOINT_COLUMNS,
    MARKERS3D_COLUMNS,
    MARKERS3D_SD_COLUMNS,
    MISSING,
    POSITION_COLUMNS,
    SD_POSITION_COLUMNS,
    STATUS_CODES,
    STATUS_NAMES,
    XYZ,
)


# ----------------------------------------------------------------------------- short reprs
def names_text(names, limit: int = 6) -> str:
    """``3: 'cam1', 'cam2', 'cam3'``: how many names, and the first ``limit`` of them.

    >>> names_text(("cam1", "cam2"))
    "2: 'cam1', 'cam2'"
    >>> names_text([f"m{i}" for i in range(10)], limit=3)
    "10: 'm0', 'm1', 'm2', … 'm9'"
    """
    names = [str(n) for n in names]
    shown = ", ".join(repr(n) for n in names[:limit])
    if len(names) > limit:
        shown += f", … {names[-1]!r}"
    return f"{len(names)}: {shown}" if names else "0"


def _field_text(name: str, value) -> str | None:
    """One field of a short repr: an array by its shape, names by count and first names."""
    if value is None:
        return None
    if isinstance(value, os.PathLike):
        return f"{name}={os.fspath(value)!r}"
    if isinstance(value, str) and len(value) > 80:                     # a URDF, a file's text
        return f"{name} <text of {len(value)} characters>"
    if isinstance(value, (tuple, list)) and value and all(dataclasses.is_dataclass(v) for v in value):
        labels = [getattr(v, "name", None) for v in value]
        if all(isinstance(n, str) for n in labels):
            return f"{name} {names_text(labels)}"
        return f"{name} <{len(value)} x {type(value[0]).__name__}>"
    if isinstance(value, np.ndarray):
        if name == "frames" and value.ndim == 1 and value.size and np.issubdtype(value.dtype, np.integer):
            return f"frames {value.size}: {int(value[0])}..{int(value[-1])}"
        return f"{name} {tuple(value.shape)}"
    if isinstance(value, (tuple, list)) and all(isinstance(v, str) for v in value):
        return f"{name} {names_text(value)}"
    if isinstance(value, (bool, int, float, str, np.generic)):
        return f"{name}={value!r}"
    if dataclasses.is_dataclass(value) or isinstance(value, tuple):
        return f"{name}={value!r}"
    if hasattr(value, "columns") and hasattr(value, "shape"):          # a pandas DataFrame
        return f"{name} <table {value.shape[0]} rows x {value.shape[1]} columns>"
    if isinstance(value, dict):
        return f"{name} <dict of {len(value)}>"
    return f"{name} <{type(value).__name__}>"


def short_repr(obj) -> str:
    """The repr of a dataclass of arrays without the data: ``Markers3D(frames 600: 0..599, ...)``.

    Arrays show their shape, name lists their count and first names, None fields are left
    out. Use as ``__repr__ = short_repr`` in a dataclass declared with ``repr=False``.

    >>> Observations2D(("cam1", "cam2"), ("T1",), np.arange(3), np.zeros((2, 3, 1, 2)))
    Observations2D(cameras 2: 'cam1', 'cam2', markers 1: 'T1', frames 3: 0..2, uv (2, 3, 1, 2))
    """
    parts = [_field_text(f.name, getattr(obj, f.name)) for f in dataclasses.fields(obj) if f.repr]
    return f"{type(obj).__name__}({', '.join(p for p in parts if p)})"


@dataclass(frozen=True, repr=False)
class Observations2D:
    """Pixel observations of M markers by C cameras over T frames.

    Attributes
    ----------
    cameras : tuple of str, length C
        In order of first appearance in the source file.
    markers : tuple of str, length M
        In order of first appearance.
    frames : ndarray of int, shape (T,)
        Consecutive sample indices ``first .. last``.
    uv : ndarray, shape (C, T, M, 2)
        Pixels (origin upper-left, v down); NaN where not seen.
    """

    cameras: tuple
    markers: tuple
    frames: np.ndarray
    uv: np.ndarray

    @property
    def seen(self) -> np.ndarray:
        """(C, T, M) bool."""
        return np.isfinite(self.uv).all(axis=-1)

    __repr__ = short_repr

    def camera_subset(self, names) -> "Observations2D":
        """The cameras ``names``, in that order; one-line error naming any that are absent."""
        names = [str(n) for n in names]
        missing = [n for n in names if n not in self.cameras]
        if missing:
            raise MocapValueError(f"camera(s) {', '.join(map(repr, missing))} not in the observations "
                                  f"(they have {', '.join(map(repr, self.cameras))})")
        idx = [self.cameras.index(n) for n in names]
        return Observations2D(tuple(names), self.markers, self.frames, self.uv[idx])

    def to_dataframe(self):
        """The observations as ``points2d.csv``'s long table: one row per seen sample.

        Returns
        -------
        pandas.DataFrame
            ``frame, camera, marker, u_px, v_px`` (formats.md), frame-major, then camera,
            then marker; samples not seen are left out.
        """
        import pandas as pd

        c, t, m = np.nonzero(self.seen)
        order = np.lexsort((m, c, t))
        c, t, m = c[order], t[order], m[order]
        return pd.DataFrame({"frame": self.frames[t], "camera": np.asarray(self.cameras, dtype=object)[c],
                             "marker": np.asarray(self.markers, dtype=object)[m],
                             "u_px": self.uv[c, t, m, 0], "v_px": self.uv[c, t, m, 1]})


def observations_from_long(frame, camera, marker, u, v) -> Observations2D:
    """Build the dense array from long-format columns (one row per observation).

    Parameters
    ----------
    frame : array_like of int, shape (R,)
    camera, marker : array_like of str, shape (R,)
    u, v : array_like of float, shape (R,)
        NaN rows are "not seen".

    Raises
    ------
    MocapValueError
        On a negative frame. Duplicates must be checked by the caller (who knows rows).
    """
    import pandas as pd

    cam_codes, cams = pd.factorize(np.asarray(camera, dtype=object), sort=False)
    mk_codes, mks = pd.factorize(np.asarray(marker, dtype=object), sort=False)
    return observations_from_codes(frame, cam_codes, cams, mk_codes, mks, u, v)


def observations_from_codes(frame, camera_codes, cameras, marker_codes, markers, u, v) -> Observations2D:
    """:func:`observations_from_long` with the names given as integer codes into name lists.

    Parameters
    ----------
    frame : array_like of int, shape (R,)
    camera_codes, marker_codes : array_like of int, shape (R,)
        Indices into ``cameras`` and ``markers``.
    cameras, markers : sequence of str
        The names, in the order the dense array takes them.
    u, v : array_like of float, shape (R,)
    """
    frame = np.asarray(frame, dtype=np.int64)
    cam_codes, cams = np.asarray(camera_codes), list(cameras)
    mk_codes, mks = np.asarray(marker_codes), list(markers)
    if frame.size == 0:
        raise MocapValueError("no observations")
    if frame.min() < 0:
        raise MocapValueError("frame numbers must be non-negative")
    f0 = int(frame.min())
    T = int(frame.max()) - f0 + 1
    uv = np.full((len(cams), T, len(mks), 2), np.nan)
    uv[cam_codes, frame - f0, mk_codes, 0] = u
    uv[cam_codes, frame - f0, mk_codes, 1] = v
    return Observations2D(tuple(map(str, cams)), tuple(map(str, mks)), np.arange(f0, f0 + T), uv)


@dataclass(frozen=True, repr=False)
class Markers3D:
    """3D marker data of one trial.

    Attributes
    ----------
    frames : ndarray of int, shape (T,)
    time_s : ndarray, shape (T,)
    markers : tuple of str, length M
    points_m : ndarray, shape (T, M, 3)
    residual_px : ndarray, shape (T, M) (NaN when unknown)
    n_cameras : ndarray of int, shape (T, M) (-1 when unknown)
    cameras_used : ndarray of bool, shape (T, M, C), optional
        Which of the calibration's cameras each position was triangulated from (kept in
        memory for C3D camera masks; not a column of markers3d.csv).
    covariance_m2 : ndarray, shape (T, M, 3, 3), optional
        Per-sample covariance of the independent (pixel-noise) error (m²); None when the
        uncertainty is off or unknown. From a file with ``x_sd_m ...`` columns: diagonal.
    calibration_var_m2 : float
        Per-axis variance of the calibration's error when only an isotropic figure is
        known (m²): it then enters absolute positions, not velocities, angles or depth.
    calibration_cov_m2 : ndarray, shape (T, M, 3, 3), optional
        Covariance of the calibration's error at each sample (from the DLT parameter
        covariances); the same δL for every sample, so it does not average out.
    calibration_model : dict, optional
        ``dlt``, ``parameter_covariances`` (C, 11, 11), ``pixel_sd_px`` (C,): what the
        RCM stage needs to carry the calibration's error into the joints with its correlation.
    """

    frames: np.ndarray
    time_s: np.ndarray
    markers: tuple
    points_m: np.ndarray
    residual_px: np.ndarray
    n_cameras: np.ndarray
    cameras_used: np.ndarray | None = None
    covariance_m2: np.ndarray | None = None
    calibration_var_m2: float = 0.0
    calibration_cov_m2: np.ndarray | None = None
    calibration_model: dict | None = None

    __repr__ = short_repr

    def to_dataframe(self):
        """The table of ``markers3d.csv`` (formats.md): one row per frame and marker.

        Returns
        -------
        pandas.DataFrame
            ``frame, time_s, marker, x_m, y_m, z_m, residual_px, n_cameras``, then
            ``x_sd_m, y_sd_m, z_sd_m`` when the positions carry a covariance.
        """
        import pandas as pd

        T, M = self.points_m.shape[:2]
        cols = {"frame": np.repeat(self.frames, M), "time_s": np.repeat(self.time_s, M),
                "marker": np.tile(np.asarray(self.markers, dtype=object), T)}
        for i, name in enumerate(MARKERS3D_COLUMNS[3:6]):
            cols[name] = self.points_m[..., i].ravel()
        cols["residual_px"] = np.asarray(self.residual_px, dtype=float).ravel()
        cols["n_cameras"] = np.asarray(self.n_cameras).ravel()
        sd = self.sd_m
        if sd is not None:
            for i, name in enumerate(MARKERS3D_SD_COLUMNS):
                cols[name] = sd[..., i].ravel()
        return pd.DataFrame(cols)

    def calibration_covariance(self) -> np.ndarray | float:
        """The calibration's per-sample covariance (T, M, 3, 3), or ``var · I`` broadcastable."""
        if self.calibration_cov_m2 is not None:
            return self.calibration_cov_m2
        return self.calibration_var_m2 * np.eye(3)

    @property
    def sd_m(self) -> np.ndarray | None:
        """Per-axis standard deviation (T, M, 3) of each position (m), or None."""
        if self.covariance_m2 is None:
            return None
        d = np.diagonal(self.covariance_m2 + self.calibration_covariance(), axis1=-2, axis2=-1)
        return np.sqrt(np.maximum(d, 0.0))


@dataclass(frozen=True, repr=False)
class Kinematics:
    """Conditioned marker trajectories of one trial.

    Attributes
    ----------
    frames : ndarray of int, shape (T,)
    time_s : ndarray, shape (T,)
    markers : tuple of str, length M
    filled_m, position_m : ndarray, shape (T, M, 3)
        Gap-filled raw and filtered positions (m).
    velocity_m_s, acceleration_m_s2, jerk_m_s3 : ndarray, shape (T, M, 3)
    status, v_status, a_status, j_status : ndarray of int8, shape (T, M)
        ``mocap.core.vocabulary.MEASURED / FILLED / MISSING``.
    position_sd_m, velocity_sd_m_s, acceleration_sd_m_s2, jerk_sd_m_s3 : ndarray, shape (T, M, 3), optional
        Per-axis standard deviations (docs/uncertainty.md); None when not computed.
    """

    frames: np.ndarray
    time_s: np.ndarray
    markers: tuple
    filled_m: np.ndarray
    position_m: np.ndarray
    velocity_m_s: np.ndarray
    acceleration_m_s2: np.ndarray
    jerk_m_s3: np.ndarray
    status: np.ndarray
    v_status: np.ndarray
    a_status: np.ndarray
    j_status: np.ndarray
    position_sd_m: np.ndarray | None = None
    velocity_sd_m_s: np.ndarray | None = None
    acceleration_sd_m_s2: np.ndarray | None = None
    jerk_sd_m_s3: np.ndarray | None = None

    __repr__ = short_repr

    def marker(self, name) -> int:
        """Index of the marker ``name`` in :attr:`markers`."""
        return self.markers.index(name)

    def to_dataframe(self):
        """The table of ``kinematics.csv`` (formats.md): one row per frame and marker.

        Returns
        -------
        pandas.DataFrame
            ``frame, time_s, marker, status`` (status names), ``x_filled_m ...``, ``x_m ...``,
            ``vx_m_s ...``, ``ax_m_s2 ...``, ``jx_m_s3 ...``, the ``_sd`` columns computed,
            then ``v_status, a_status, j_status``: the columns and order ``write_kinematics``
            writes.
        """
        import pandas as pd

        T, M = np.shape(self.status)
        names = np.asarray(STATUS_NAMES, dtype=object)
        cols = {"frame": np.repeat(self.frames, M), "time_s": np.repeat(self.time_s, M),
                "marker": np.tile(np.asarray(self.markers, dtype=object), T),
                "status": names[np.asarray(self.status).ravel()]}
        for key, arr in (("filled", self.filled_m), ("position", self.position_m), ("velocity", self.velocity_m_s),
                         ("acceleration", self.acceleration_m_s2), ("jerk", self.jerk_m_s3)):
            for i, name in enumerate(POSITION_COLUMNS[key]):
                cols[name] = arr[..., i].ravel()
        for key, sd in (("position", self.position_sd_m), ("velocity", self.velocity_sd_m_s),
                        ("acceleration", self.acceleration_sd_m_s2), ("jerk", self.jerk_sd_m_s3)):
            if sd is not None:
                for i, name in enumerate(SD_POSITION_COLUMNS[key]):
                    cols[name] = sd[..., i].ravel()
        for name in ("v_status", "a_status", "j_status"):
            cols[name] = names[np.asarray(getattr(self, name)).ravel()]
        return pd.DataFrame(cols)


@dataclass(frozen=True, eq=False, repr=False)
class JointTrajectory:
    """RCM joint trajectory (§f.2).

    Attributes
    ----------
    phi1_rad, phi2_rad : ndarray, shape (T,)
        Joint angles (rad); phi1 unwrapped over time unless asked otherwise.
    s3_m : ndarray, shape (T,)
        Signed insertion (m), > 0 with the tip inside (past the trocar).
    tip_m : ndarray, shape (T, 3)
        Tip position (m, lab frame).
    miss_m : ndarray, shape (T,)
        Distance (m) of the trocar from the measured shaft line (trocar-slip / quality
        check); NaN when not observable (IK from a tip point).
    direction : ndarray, shape (T, 3)
        Unit shaft direction proximal -> distal (lab frame).
    near_singular : ndarray of bool, shape (T,)
        ``|phi2| > max_phi2_rad`` or ``s3 <= min_s3_m`` (§f.3); False for missing frames.
    """

    phi1_rad: np.ndarray
    phi2_rad: np.ndarray
    s3_m: np.ndarray
    tip_m: np.ndarray
    miss_m: np.ndarray
    direction: np.ndarray
    near_singular: np.ndarray

    __repr__ = short_repr

    def as_dict(self) -> dict:
        """Fields as a plain dict of arrays."""
        return {k: getattr(self, k) for k in self.__dataclass_fields__}


# ----------------------------------------------------------------------------- tables of out/
class _DataFrameAccess:
    """What scripts did with the DataFrames the readers of ``out/`` returned until round 3.

    ``table["phi1_rad"]`` (a pandas Series, as before), ``table[["a", "b"]]``,
    ``table.columns``, ``len(table)`` and ``"col" in table`` are part of the typed object and
    stay. Any other DataFrame attribute (``.loc``, ``.iloc``, ``.plot``, ``.to_numpy`` ...,
    a column as an attribute) still works, through :meth:`to_dataframe`, with a
    ``DeprecationWarning`` that says to call ``.to_dataframe()`` first.
    """

    def _frame(self):
        raise NotImplementedError

    def to_dataframe(self):
        """The file's table as a pandas DataFrame (a copy: changing it leaves this object as it is).

        Returns
        -------
        pandas.DataFrame
            Exactly what the reader returned before it returned this type.
        """
        return self._frame().copy()

    def __getitem__(self, key):
        return self._frame()[key]

    def __contains__(self, key) -> bool:
        return key in self._frame().columns

    def __len__(self) -> int:
        return len(self._frame())

    def __iter__(self):
        return iter(self._frame().columns)       # as a DataFrame: its column names

    @property
    def columns(self):
        """The file's column names, in its order (a pandas Index, as the DataFrame's)."""
        return self._frame().columns

    def __getattr__(self, name):
        if name.startswith("_") or name in ("table", "path"):   # copy, pickle, numpy and IPython
            raise AttributeError(name)                           # probes; fields not yet set
        frame = self._frame()
        if name not in frame.columns and not hasattr(type(frame), name):
            raise AttributeError(f"{type(self).__name__!r} object has no attribute {name!r}")
        warnings.warn(f"{type(self).__name__}.{name}: readers of out/ tables return a {type(self).__name__} "
                      f"now, not a DataFrame; use .to_dataframe().{name} (docs/api.md)", DeprecationWarning,
                      stacklevel=2)
        return getattr(frame, name)


@dataclass(frozen=True, eq=False, repr=False)
class ResultTable(_DataFrameAccess):
    """A table of a trial's ``out/`` folder (``torques.csv``, ``motors.csv`` ..., one row per
    frame) or of a batch (``mocap run --table``, one row per trial).

    Attributes
    ----------
    table : pandas.DataFrame
        The file's columns in its order: ``frame`` as integers, the columns whose name ends
        in a unit as floats (NaN where empty), the others as pandas reads them.
    path : str or None
        The file it was read from.

    Notes
    -----
    ``frames`` (int, (T,)) and ``time_s`` ((T,), s) are None when the file has no such
    column; :meth:`array` gives any columns as a float array.
    """

    table: object
    path: str | None = None

    def _frame(self):
        return self.table

    def __repr__(self) -> str:
        name = f"{str(self.path).replace(chr(92), '/').rsplit('/', 1)[-1]!r}, " if self.path else ""
        return (f"{type(self).__name__}({name}{len(self.table)} rows, columns "
                f"{names_text(list(self.table.columns), limit=8)})")

    @property
    def frames(self) -> np.ndarray | None:
        """``frame`` column (int, shape (T,)), or None."""
        return self.table["frame"].to_numpy() if "frame" in self.table.columns else None

    @property
    def time_s(self) -> np.ndarray | None:
        """``time_s`` column (s, shape (T,)), or None."""
        return self.table["time_s"].to_numpy(float) if "time_s" in self.table.columns else None

    def array(self, *names) -> np.ndarray:
        """Columns as floats: shape (T,) for one name, (T, k) for k names.

        Raises
        ------
        MocapValueError
            Naming the columns the table does not have.
        """
        missing = [n for n in names if n not in self.table.columns]
        if missing:
            where = f" of {self.path}" if self.path else ""
            raise MocapValueError(f"no column(s) {', '.join(map(repr, missing))} in the table{where} "
                                  f"(it has {names_text(list(self.table.columns), limit=8)})")
        out = self.table[list(names)].to_numpy(float)
        return out[:, 0] if len(names) == 1 else out


@dataclass(frozen=True, eq=False, repr=False)
class Joints(ResultTable):
    """``joints.csv`` read back: the RCM joints of a trial with their rates and the tip.

    The table's columns are as in formats.md; the properties give them as arrays in SI
    units (None when the file has no such column).

    Attributes
    ----------
    phi1_rad, phi2_rad, s3_m : ndarray, shape (T,)
    q, dq, ddq : ndarray, shape (T, 3)
        ``phi1, phi2, s3`` (rad, rad, m), their rates (rad/s, m/s) and accelerations
        (rad/s², m/s²).
    tip_m : ndarray, shape (T, 3)
    rcm_miss_m : ndarray, shape (T,)
    status, derivative_status : ndarray of int8, shape (T,)
        Codes of :mod:`mocap.core.vocabulary` (the file holds their names).
    near_singular : ndarray of bool, shape (T,)
    """

    def _columns(self, names):
        return self.table[list(names)].to_numpy(float) if all(n in self.table.columns for n in names) else None

    def _column(self, name):
        x = self._columns([name])
        return None if x is None else x[:, 0]

    @property
    def phi1_rad(self):
        return self._column("phi1_rad")

    @property
    def phi2_rad(self):
        return self._column("phi2_rad")

    @property
    def s3_m(self):
        return self._column("s3_m")

    @property
    def q(self):
        return self._columns(JOINT_COLUMNS)

    @property
    def dq(self):
        return self._columns([c + "_s" for c in JOINT_COLUMNS])

    @property
    def ddq(self):
        return self._columns([c + "_s2" for c in JOINT_COLUMNS])

    @property
    def tip_m(self):
        return self._columns([f"tip_{a}_m" for a in XYZ])

    @property
    def rcm_miss_m(self):
        return self._column("rcm_miss_m")

    def _status(self, column):
        if column not in self.table.columns:
            return None
        names = self.table[column].astype(str).str.strip().str.lower()
        return names.map(STATUS_CODES).fillna(MISSING).to_numpy(np.int8)

    @property
    def status(self):
        return self._status("status")

    @property
    def derivative_status(self):
        return self._status("derivative_status")

    @property
    def near_singular(self):
        if "near_singular" not in self.table.columns:
            return None
        return self.table["near_singular"].fillna(0).astype(float).to_numpy() != 0


class SarSamples(NamedTuple):
    """Poses and forces of a SAR samples or trajectory file (frame 0, docs/equations.md §0).

    A tuple, so ``A, B, F_A, extra = read_sar_samples(path)`` works as it always did.

    Attributes
    ----------
    A_m, B_m : ndarray, shape (n, 3)
        The U-joint centre A and the support B (m).
    F_A_n : ndarray, shape (n, 3)
        The force on the manipulator at A (N).
    extra : pandas.DataFrame
        The ``frame`` / ``time_s`` columns when present (else no column).
    """

    A_m: np.ndarray
    B_m: np.ndarray
    F_A_n: np.ndarray
    extra: object

    def __repr__(self) -> str:
        cols = list(getattr(self.extra, "columns", []))
        return (f"SarSamples({len(self.A_m)} poses, A_m {tuple(np.shape(self.A_m))}, B_m {tuple(np.shape(self.B_m))}, "
                f"F_A_n {tuple(np.shape(self.F_A_n))}, extra columns {names_text(cols)})")

    def to_dataframe(self):
        """The file's table: ``frame`` / ``time_s`` when present, then ``ax_m ... fz_n``.

        Returns
        -------
        pandas.DataFrame
        """
        import pandas as pd

        df = pd.DataFrame(self.extra).reset_index(drop=True) if self.extra is not None else pd.DataFrame()
        for prefix, unit, values in (("a", "m", self.A_m), ("b", "m", self.B_m), ("f", "n", self.F_A_n)):
            for i, a in enumerate(XYZ):
                df[f"{prefix}{a}_{unit}"] = np.asarray(values)[:, i]
        return df
