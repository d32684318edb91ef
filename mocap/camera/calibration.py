"""Calibrate a set of cameras from a calibration object (default: the 1 m cube).

Per camera, :func:`mocap.camera.dlt.solve_dlt`; then the quality figures a user checks before
trusting the calibration: reprojection RMS and per-point residuals (px), the control
points rebuilt from all cameras (m), and a leave-one-out error (each control point
rebuilt by cameras calibrated without it, m), which is what a new point in the volume
should expect.
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass

import numpy as np

from mocap.camera.cameraset import CameraSet
from mocap.camera.dlt import DLTSolution, decompose_dlt, solve_dlt
from mocap.core.errors import MocapValueError
from mocap.core.types import short_repr


#: Largest control-object extent (m) taken as a lab volume; beyond, the file's unit is
#: doubted (a 1 m cube written in millimetres spans 1732 "m").
MAX_OBJECT_EXTENT_M = 20.0
#: Largest distance (m) of a calibrated camera centre from the control points; beyond, the
#: unit is doubted (a small object in millimetres puts the cameras kilometres away).
MAX_CAMERA_DISTANCE_M = 1000.0


def _unit_hint(size_m: float, limit_m: float) -> str:
    """Which unit the numbers were probably written in."""
    for unit, scale in (("millimetres", 1e-3), ("centimetres", 1e-2)):
        if size_m * scale <= limit_m:
            return f"they look like {unit}"
    return "their unit is not metres"


def check_object_scale(object_points) -> None:
    """Refuse control points that cannot be metres (MocapValueError); see MAX_OBJECT_EXTENT_M."""
    X = np.asarray(object_points, dtype=float)
    extent = float(np.linalg.norm(np.ptp(X, axis=0)))
    if extent > MAX_OBJECT_EXTENT_M:
        raise MocapValueError(f"control points span {extent:.4g} m, more than a lab volume "
                              f"({MAX_OBJECT_EXTENT_M:g} m): {_unit_hint(extent, MAX_OBJECT_EXTENT_M)}; convert "
                              "them to metres, or name the columns x_mm,y_mm,z_mm to have them converted")


def check_camera_distances(object_points, centers_m, camera_names) -> None:
    """Refuse cameras calibrated implausibly far from the control points (a unit mistake)."""
    X = np.asarray(object_points, dtype=float)
    d = np.linalg.norm(np.asarray(centers_m, dtype=float) - X.mean(axis=0), axis=1)
    far = int(np.nanargmax(d)) if np.isfinite(d).any() else None
    if far is not None and d[far] > MAX_CAMERA_DISTANCE_M:
        raise MocapValueError(f"camera {camera_names[far]!r} is calibrated {d[far] / 1e3:.3g} km from the control "
                              f"points (more than {MAX_CAMERA_DISTANCE_M:g} m): the control points are probably "
                              "not in metres (millimetres?); convert them, or name the columns x_mm,y_mm,z_mm")


@dataclass(frozen=True, repr=False)
class CalibrationResult:
    """Calibrated cameras and their quality figures.

    Attributes
    ----------
    cameras : CameraSet
        With per-camera ``info`` (``rms_px``, ``n_points``, ``residuals_px`` ...).
    solutions : tuple of DLTSolution
    marker_names : tuple of str, length M
    reconstruction_error_m : ndarray, shape (M, 3)
        Rebuilt minus known control point (NaN where fewer than two cameras see it).
    reconstruction_rms_m : float
        ``sqrt(mean |error|²)`` over the control points.
    leave_one_out_error_m : ndarray, shape (M, 3)
    leave_one_out_rms_m : float or None
        None when no control point can be left out (a camera would drop below 6).
    """

    __repr__ = short_repr          # class, shapes, names: not the data

    cameras: CameraSet
    solutions: tuple
    marker_names: tuple
    reconstruction_error_m: np.ndarray
    reconstruction_rms_m: float
    leave_one_out_error_m: np.ndarray
    leave_one_out_rms_m: float | None
    method: str
    refined: bool
    unrefined_reconstruction_rms_m: float | None = None

    def to_dict(self, *, object_file: str = "object.csv") -> dict:
        """The ``calibration.json`` body."""
        extra = {
            "object": object_file,
            "method": self.method,
            "refined": self.refined,
            "reconstruction_rms_m": self.reconstruction_rms_m,
            "leave_one_out_rms_m": self.leave_one_out_rms_m,
            "reconstruction_error_m": {
                m: (None if not np.all(np.isfinite(e)) else [float(x) for x in e])
                for m, e in zip(self.marker_names, self.reconstruction_error_m)
            },
        }
        if self.unrefined_reconstruction_rms_m is not None:
            extra["unrefined_reconstruction_rms_m"] = self.unrefined_reconstruction_rms_m
        return self.cameras.to_dict(**extra)


def _rms3(err) -> float:
    err = err[np.all(np.isfinite(err), axis=1)]
    return float(np.sqrt(np.mean(np.sum(err**2, axis=1)))) if len(err) else float("nan")


def calibrate_cameras(
    object_points,
    observations,
    *,
    camera_names,
    marker_names,
    method: str = "hartley",
    refine: bool = False,
    leave_one_out: bool = True,
    check_scale: bool = False,
) -> CalibrationResult:
    """Calibrate every camera from the control points it sees.

    Parameters
    ----------
    object_points : array_like, shape (M, 3)
        Known control points, metres (any unit works when ``check_scale`` is off; the
        camera figures are then in that unit).
    observations : array_like, shape (C, M, 2)
        Their pixels in each camera; NaN where a camera does not see a point.
    camera_names, marker_names : sequence of str
        Lengths C and M.
    method : {"hartley", "lstsq"}
        See :func:`mocap.camera.dlt.solve_dlt`.
    refine : bool
        Nonlinear refinement of each camera (reprojection error); the figures before
        refinement are kept (``refined_from_rms_px``, ``unrefined_reconstruction_rms_m``).
    leave_one_out : bool
        Compute the leave-one-out error (M extra calibrations per camera).
    check_scale : bool
        Insist on metres: control points spanning more than ``MAX_OBJECT_EXTENT_M``, or a
        camera calibrated farther than ``MAX_CAMERA_DISTANCE_M`` from them, raise
        MocapValueError (before the leave-one-out work); see docs/errors.md.

    Returns
    -------
    CalibrationResult
    """
    X = np.asarray(object_points, dtype=float)
    obs = np.asarray(observations, dtype=float)
    C, M = len(camera_names), len(marker_names)
    if X.shape != (M, 3) or obs.shape != (C, M, 2):
        raise MocapValueError(f"expected object points ({M}, 3) and observations ({C}, {M}, 2), "
                              f"got {X.shape} and {obs.shape}")
    if check_scale:
        check_object_scale(X)
    seen = np.isfinite(obs).all(axis=-1)
    solutions, infos = [], []
    for c, name in enumerate(camera_names):
        sol = solve_dlt(X[seen[c]], obs[c, seen[c]], method=method, refine=refine, who=f"camera {name!r}")
        solutions.append(sol)
        infos.append(_camera_info(sol, np.asarray(marker_names)[seen[c]]))
    if check_scale:
        check_camera_distances(X, [i["center_m"] for i in infos], camera_names)
    cams = CameraSet(tuple(camera_names), np.array([s.dlt for s in solutions]), tuple(infos))

    err = cams.triangulate(obs).points_m - X
    unrefined = None
    if refine:
        lin = CameraSet(tuple(camera_names), _linear_dlts(X, obs, seen, method))
        unrefined = _rms3(lin.triangulate(obs).points_m - X)

    loo_err = np.full((M, 3), np.nan)
    if leave_one_out:
        loo_err = _leave_one_out(X, obs, seen, method=method, refine=refine)
    loo_rms = _rms3(loo_err)
    return CalibrationResult(
        cameras=cams,
        solutions=tuple(solutions),
        marker_names=tuple(marker_names),
        reconstruction_error_m=err,
        reconstruction_rms_m=_rms3(err),
        leave_one_out_error_m=loo_err,
        leave_one_out_rms_m=None if not np.isfinite(loo_rms) else loo_rms,
        method=method,
        refined=refine,
        unrefined_reconstruction_rms_m=unrefined,
    )


def _linear_dlts(X, obs, seen, method):
    """The linear solutions again, for the before/after-refinement figure."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return np.array([solve_dlt(X[seen[c]], obs[c, seen[c]], method=method).dlt for c in range(len(seen))])


def _camera_info(sol: DLTSolution, markers) -> dict:
    geo = decompose_dlt(sol.dlt)
    info = {
        "rms_px": sol.rms_px,
        "n_points": int(len(markers)),
        "center_m": [float(x) for x in geo.center_m],
        "residuals_px": {str(m): [float(r[0]), float(r[1])] for m, r in zip(markers, sol.residuals_px)},
        "condition_number": sol.condition_number,
        "intrinsics": {k: v for k, v in geo.to_dict().items() if k != "center_m"},
    }
    if sol.refined_from_rms_px is not None:
        info["unrefined_rms_px"] = sol.refined_from_rms_px
    return info


def _leave_one_out(X, obs, seen, *, method, refine):
    """Each control point rebuilt by cameras calibrated without it, (M, 3) error."""
    C, M = seen.shape
    err = np.full((M, 3), np.nan)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        for j in range(M):
            dlts, uv = [], []
            for c in range(C):
                if not seen[c, j]:
                    continue
                keep = seen[c].copy()
                keep[j] = False
                try:
                    sol = solve_dlt(X[keep], obs[c, keep], method=method, refine=refine)
                except MocapValueError:
                    continue  # this camera cannot spare the point
                dlts.append(sol.dlt)
                uv.append(obs[c, j])
            if len(dlts) >= 2:
                cams = CameraSet(tuple(f"c{i}" for i in range(len(dlts))), np.array(dlts))
                err[j] = cams.triangulate(np.array(uv)[:, None, :]).points_m[0] - X[j]
    return err
