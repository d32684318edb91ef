"""A calibrated set of DLT cameras: the object every later stage receives.

Modelled on aniposelib's ``CameraGroup``: it owns projection, triangulation and
residuals, and converts to and from a plain dict (the body of ``calibration.json``;
:mod:`mocap.io.calibration` does the file; :meth:`CameraSet.load` and
:meth:`CameraSet.save` call it).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from mocap.camera.dlt import camera_center, decompose_dlt, flip_image_origin, project, projection_from_dlt
from mocap.core.errors import InputFileError, MocapValueError
from mocap.camera.triangulate import Triangulation, triangulate_dlt

CALIBRATION_FORMAT = "mocap.calibration/1"


@dataclass(frozen=True)
class CameraSet:
    """Named DLT cameras.

    Attributes
    ----------
    names : tuple of str, length C
    dlt : ndarray, shape (C, 11)
    info : tuple of dict, length C
        Per-camera quality figures from calibration (``rms_px``, ``n_points``,
        ``residuals_px`` ...), carried through ``to_dict`` / ``from_dict``.
    """

    names: tuple
    dlt: np.ndarray
    info: tuple = field(default=())

    def __post_init__(self):
        dlt = np.asarray(self.dlt, dtype=float)
        if dlt.ndim != 2 or dlt.shape[1] != 11:
            raise MocapValueError(f"a camera set needs (C, 11) DLT parameters, got shape {dlt.shape}")
        if len(self.names) != len(dlt):
            raise MocapValueError(f"{len(self.names)} camera names for {len(dlt)} DLT parameter sets")
        if len(set(self.names)) != len(self.names):
            raise MocapValueError(f"duplicate camera names in {list(self.names)}")
        if not np.all(np.isfinite(dlt)):
            raise MocapValueError("DLT parameters must be finite numbers")
        M = projection_from_dlt(dlt)[:, :, :3]
        scale = np.abs(M).reshape(len(dlt), -1).max(axis=1) ** 3
        bad = [n for n, d, s in zip(self.names, np.abs(np.linalg.det(M)), scale) if not d > 1e-12 * s]
        if bad:
            raise MocapValueError(f"camera {bad[0]!r}: its DLT parameters describe no camera (the 3 x 3 part "
                                  "of the projection is singular); recalibrate it")
        object.__setattr__(self, "names", tuple(str(n) for n in self.names))
        object.__setattr__(self, "dlt", dlt)
        info = tuple(self.info) if self.info else tuple({} for _ in self.names)
        object.__setattr__(self, "info", info)

    def __len__(self) -> int:
        return len(self.names)

    # ---------------------------------------------------------------- geometry
    def project(self, points) -> np.ndarray:
        """Pixels of 3D points in every camera.

        Parameters
        ----------
        points : array_like, shape (..., 3)
            Metres, calibration frame.

        Returns
        -------
        ndarray, shape (C, ..., 2)
        """
        return project(self.dlt, points)

    def triangulate(self, uv, **options) -> Triangulation:
        """Triangulate observations ``uv`` of shape (C, ..., 2); see :func:`mocap.triangulate.triangulate_dlt`."""
        return triangulate_dlt(self.dlt, uv, **options)

    def residuals(self, points, uv) -> np.ndarray:
        """Reprojection residuals (observed - projected), shape (C, ..., 2), pixels."""
        return np.asarray(uv, dtype=float) - self.project(points)

    def centers(self) -> np.ndarray:
        """Optical centres, shape (C, 3), metres."""
        return camera_center(self.dlt)

    def geometry(self):
        """Decomposition ``K R [I | -C]`` of each camera (list of :class:`CameraGeometry`)."""
        return [decompose_dlt(L) for L in self.dlt]

    def subset(self, names) -> "CameraSet":
        """The cameras ``names`` in that order; error naming any that are absent."""
        names = list(names)
        missing = [n for n in names if n not in self.names]
        if missing:
            raise MocapValueError(
                f"camera(s) {', '.join(map(repr, missing))} not in the calibration "
                f"(it has {', '.join(map(repr, self.names))})"
            )
        idx = [self.names.index(n) for n in names]
        return CameraSet(tuple(names), self.dlt[idx], tuple(self.info[i] for i in idx))

    # ---------------------------------------------------------------- dict form
    def to_dict(self, **extra) -> dict:
        """The ``calibration.json`` body (format ``mocap.calibration/1``)."""
        cams = []
        for name, L, info in zip(self.names, self.dlt, self.info):
            cam = {"name": name, "dlt": [float(x) for x in L]}
            cam.update({k: v for k, v in info.items() if k not in ("name", "dlt")})
            cam.setdefault("center_m", [float(x) for x in camera_center(L)])
            cams.append(cam)
        out = {"format": CALIBRATION_FORMAT}
        out.update({k: v for k, v in extra.items() if k != "cameras"})
        out["cameras"] = cams
        return out

    # ---------------------------------------------------------------- files
    @classmethod
    def load(cls, path, *, camera_names=None, image_height_px: float | None = None) -> "CameraSet":
        """Cameras from ``calibration.json`` or a DLTdv/Argus 11 x C coefficient CSV.

        Parameters
        ----------
        path : path-like
        camera_names : sequence of str, optional
            DLTdv files only: names of the C columns (default ``cam1`` ...).
        image_height_px : float, optional
            DLTdv files only: the coefficients use a lower-left pixel origin; convert them.

        Raises
        ------
        InputFileError
            Naming the file and the bad field.
        """
        from mocap.io.calibration import read_calibration_data

        data = read_calibration_data(path, camera_names=camera_names)
        try:
            cams = cls.from_dict(data)
        except MocapValueError as exc:
            raise InputFileError(path, str(exc).removeprefix("calibration: ")) from None
        if image_height_px is not None and data.get("format") == "dltdv":
            cams = CameraSet(cams.names, flip_image_origin(cams.dlt, image_height_px), cams.info)
        return cams

    def save(self, path, **extra) -> None:
        """Write ``calibration.json`` atomically (``extra``: top-level quality figures)."""
        from mocap.io.calibration import write_calibration_json

        write_calibration_json(path, self.to_dict(**extra))

    def dltdv_coefficients(self, *, image_height_px: float | None = None) -> np.ndarray:
        """DLT parameters (C, 11), converted to a lower-left pixel origin when ``image_height_px`` is given."""
        return self.dlt if image_height_px is None else flip_image_origin(self.dlt, image_height_px)

    @classmethod
    def from_dict(cls, data: dict) -> "CameraSet":
        """Inverse of :meth:`to_dict`; raises MocapValueError naming the bad field."""
        if not isinstance(data, dict):
            raise MocapValueError("calibration: expected a JSON object")
        fmt = data.get("format", CALIBRATION_FORMAT)
        if fmt not in (CALIBRATION_FORMAT, "dltdv"):
            raise MocapValueError(f"calibration: field 'format' is {fmt!r}, expected {CALIBRATION_FORMAT!r}")
        cams = data.get("cameras")
        if not isinstance(cams, list) or not cams:
            raise MocapValueError("calibration: field 'cameras' must be a non-empty list")
        names, dlts, infos = [], [], []
        for i, cam in enumerate(cams):
            if not isinstance(cam, dict) or "name" not in cam or "dlt" not in cam:
                raise MocapValueError(f"calibration: field 'cameras[{i}]' needs 'name' and 'dlt'")
            dlt = cam["dlt"]
            if not isinstance(dlt, list) or len(dlt) != 11:
                raise MocapValueError(f"calibration: field 'cameras[{i}].dlt' must be a list of 11 numbers")
            try:
                dlts.append([float(x) for x in dlt])
            except (TypeError, ValueError):
                raise MocapValueError(f"calibration: field 'cameras[{i}].dlt' must be a list of 11 numbers") from None
            names.append(str(cam["name"]))
            infos.append({k: v for k, v in cam.items() if k not in ("name", "dlt")})
        return cls(tuple(names), np.array(dlts), tuple(infos))
