"""Forward static model of the SAR manipulator and force-sensor conventions (§0, §c, §d).

Free body: the manipulator (a straight stick, d = 0), loaded by

* ``F_A`` at the U-joint centre A: the force **on the manipulator by the robot** (frame 0);
* ``F_B`` at the support B: frictionless, so perpendicular to the stick;
* ``F_C = m g_vec = (0, -m g, 0)`` at the centre of mass C = A + |AC| u;
* ``F_D`` at the tip D = A + L u: the force **on the tip by the environment** (the tool
  pushes on the patient with ``-F_D``).

The U-joint transmits no moment. Moments about A, perpendicular to ``u = r_AB/|r_AB|``:
``|AB| F_B + L P F_D + |AC| P F_C = 0`` (``P = I - u uᵀ``), and the force balance
``F_A + F_B + F_C + F_D = 0`` gives F_A.
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass

import numpy as np

from mocap.core.errors import MocapValueError, MocapWarning
from ._util import dot, finite_scalar, gravity_vector, norm, poses, positive_scalar, vectors

#: Stated precision of the OnRobot HEX-6 sensor in its own axes (N), read as 1σ (an assumption: the papers do not say; README, SAR figures).
HEX6_SIGMA_N = (0.2, 0.2, 0.8)

#: Sensor orientations ``R_0S`` (columns = sensor axes in frame 0) of §c:
#: ``"Zhoriz"`` sensor Z along Z0 (vertical axis gets 0.2 N noise);
#: ``"Zvert"`` sensor Z along Y0 (vertical, 0.8 N), sensor X along Z0, sensor Y along X0.
SENSOR_MOUNTINGS = {
    "Zhoriz": np.eye(3),
    "Zvert": np.array([[0.0, 1.0, 0.0], [0.0, 0.0, 1.0], [1.0, 0.0, 0.0]]),
}


def sensor_rotation(mounting: str) -> np.ndarray:
    """``R_0S`` (3, 3) for a named sensor mounting, see :data:`SENSOR_MOUNTINGS`."""
    try:
        return SENSOR_MOUNTINGS[mounting].copy()
    except KeyError:
        raise MocapValueError(
            f"unknown sensor mounting {mounting!r}; expected one of {sorted(SENSOR_MOUNTINGS)}"
        ) from None


def _rotation(R_0S) -> np.ndarray:
    R = sensor_rotation(R_0S) if isinstance(R_0S, str) else np.asarray(R_0S, dtype=float)
    if R.shape != (3, 3) or not np.allclose(R @ R.T, np.eye(3), atol=1e-9):
        raise MocapValueError(f"R_0S must be a 3x3 rotation matrix or a mounting name, got {R_0S!r}")
    return R


def sensor_to_frame0(F_S, *, R_0S="Zhoriz", reports: str = "load_on_sensor") -> np.ndarray:
    """Turn tared sensor readings into ``F_A`` (force on the manipulator, frame 0).

    Parameters
    ----------
    F_S : array_like, shape (..., 3)
        Tared force readings in sensor axes (N).
    R_0S : str or array_like, shape (3, 3), keyword-only
        Sensor axes in frame 0 (columns), or a name from :data:`SENSOR_MOUNTINGS`.
        Constant, because the robot is cartesian.
    reports : {"load_on_sensor", "force_on_tool"}, keyword-only
        What the sensor reports: the load the tool applies to the sensor (usual for 6-axis
        sensors; ``F_A = -R_0S F_S``) or the force on the tool (``F_A = R_0S F_S``).

    Returns
    -------
    ndarray, shape (..., 3)
        ``F_A`` in frame 0 (N).
    """
    R = _rotation(R_0S)
    F = vectors(F_S, "F_S")
    sign = _report_sign(reports)
    return sign * F @ R.T


def frame0_to_sensor(F_A, *, R_0S="Zhoriz", reports: str = "load_on_sensor") -> np.ndarray:
    """Inverse of :func:`sensor_to_frame0`: sensor readings (N, sensor axes) that a given
    ``F_A`` (N, frame 0) produces."""
    R = _rotation(R_0S)
    F = vectors(F_A, "F_A")
    return _report_sign(reports) * F @ R


def _report_sign(reports: str) -> float:
    if reports == "load_on_sensor":
        return -1.0
    if reports == "force_on_tool":
        return 1.0
    raise MocapValueError(f"reports must be 'load_on_sensor' or 'force_on_tool', got {reports!r}")


def add_sensor_noise(F_A, *, rng, R_0S="Zhoriz", sigma_n=HEX6_SIGMA_N) -> np.ndarray:
    """Simulate a reading: ``F_A`` plus white Gaussian noise with SD ``sigma_n`` in sensor axes.

    Parameters
    ----------
    F_A : array_like, shape (..., 3)
        Noise-free force on the manipulator, frame 0 (N).
    rng : numpy.random.Generator, keyword-only
        Source of the noise (pass a seeded generator for reproducible runs).
    R_0S : str or array_like (3, 3), keyword-only
        Sensor mounting, see :func:`sensor_to_frame0`.
    sigma_n : array_like, shape (3,), keyword-only
        Noise SD along the sensor's X, Y, Z axes (N).

    Returns
    -------
    ndarray, same shape as ``F_A``
        Noisy ``F_A`` in frame 0 (N); the covariance in frame 0 is
        ``R_0S diag(sigma_n²) R_0Sᵀ`` (see :func:`sensor_noise_cov`).
    """
    R = _rotation(R_0S)
    F = vectors(F_A, "F_A")
    s = np.broadcast_to(np.asarray(sigma_n, dtype=float), (3,))
    return F + (rng.standard_normal(F.shape) * s) @ R.T


def sensor_noise_cov(*, R_0S="Zhoriz", sigma_n=HEX6_SIGMA_N) -> np.ndarray:
    """Covariance (3, 3) in N² of the sensor noise expressed in frame 0."""
    R = _rotation(R_0S)
    s = np.broadcast_to(np.asarray(sigma_n, dtype=float), (3,))
    return (R * s**2) @ R.T


@dataclass(frozen=True)
class StaticForces:
    """Forces that hold the manipulator in quasi-static equilibrium (frame 0, N).

    Attributes
    ----------
    sensor_force_n : ndarray, shape (n, 3)
        ``F_A``: force on the manipulator by the robot at A.
    support_force_n : ndarray, shape (n, 3)
        ``F_B``: support reaction at B, perpendicular to the stick.
    tip_force_n : ndarray, shape (n, 3)
        ``F_D`` used (zeros when none was given).
    inertial_ratio : ndarray, shape (n,)
        ``|a_C| / g`` = inertial force over weight (NaN when no acceleration was given).
    quasi_static : ndarray of bool, shape (n,)
        ``inertial_ratio <= quasi_static_ratio`` (all True when no acceleration was given).
    """

    sensor_force_n: np.ndarray
    support_force_n: np.ndarray
    tip_force_n: np.ndarray
    inertial_ratio: np.ndarray
    quasi_static: np.ndarray


def static_forces(
    A,
    B,
    *,
    mass_kg: float,
    com_m: float,
    L: float,
    tip_force_n=None,
    accel_com=None,
    g: float = 9.81,
    quasi_static_ratio: float = 0.1,
) -> StaticForces:
    """Sensor force F_A and support reaction F_B that balance weight and tip force (d = 0).

    Parameters
    ----------
    A, B : array_like, shape (n, 3) or (3,)
        U-joint centre and support point in frame 0 (m).
    mass_kg : float, keyword-only
        Manipulator mass (kg).
    com_m : float, keyword-only
        |AC|, distance of the COM from A along the stick (m).
    L : float, keyword-only
        Manipulator length |AD| (m); the tip is ``D = A + L u``.
    tip_force_n : array_like, shape (n, 3) or (3,), optional, keyword-only
        ``F_D``, force on the tip by the environment (N). Default zero.
    accel_com : array_like, shape (n, 3) or (3,), optional, keyword-only
        Acceleration of the COM (m/s²), used only for the quasi-static check: the model
        is static, so frames with ``m |a_C| > quasi_static_ratio · m g`` are flagged (and a
        :class:`MocapWarning` is issued) rather than corrected.
    g : float, keyword-only
        Gravity (m/s²), acting along -Y0.
    quasi_static_ratio : float, keyword-only
        Threshold of ``|a_C| / g``.

    Returns
    -------
    StaticForces

    Raises
    ------
    MocapValueError
        If ``A`` and ``B`` coincide in some pose, or on bad shapes / values.
    """
    if tip_force_n is None:
        tip_force_n = np.zeros(3)
    A, B, FD = poses((A, "A"), (B, "B"), (tip_force_n, "tip_force_n"))
    m = positive_scalar(mass_kg, "mass_kg", allow_zero=True)
    c = finite_scalar(com_m, "com_m")
    L = positive_scalar(L, "L")
    gv = gravity_vector(g)
    r = B - A
    ab = norm(r)
    if np.any(ab == 0):
        raise MocapValueError(
            f"A and B coincide at pose {int(np.argmin(ab))}: the stick direction is undefined"
        )
    u = r / ab[:, None]
    FC = np.broadcast_to(m * gv, A.shape)

    def perp(v):
        return v - dot(v, u)[:, None] * u

    FB = -(L * perp(FD) + c * perp(FC)) / ab[:, None]
    FA = -FB - FD - FC
    n = A.shape[0]
    if accel_com is None:
        ratio = np.full(n, np.nan)
        ok = np.ones(n, dtype=bool)
    else:
        (acc,) = poses((accel_com, "accel_com"))
        if acc.shape[0] not in (1, n):
            raise MocapValueError(f"accel_com must have {n} rows like A, got {acc.shape[0]}")
        acc = np.broadcast_to(acc, (n, 3))
        ratio = norm(acc) / positive_scalar(g, "g")
        ok = ratio <= quasi_static_ratio
        if not np.all(ok):
            i = int(np.argmax(ratio))
            warnings.warn(
                f"{int((~ok).sum())} of {n} frame(s) are not quasi-static: inertial force up to "
                f"{ratio[i]:.3g} x weight (frame {i}; threshold {quasi_static_ratio}); the static model "
                "ignores it, so move more slowly or discard those frames",
                MocapWarning,
                stacklevel=2,
            )
    return StaticForces(
        sensor_force_n=FA, support_force_n=FB, tip_force_n=FD, inertial_ratio=ratio, quasi_static=ok
    )
