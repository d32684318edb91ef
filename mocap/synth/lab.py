"""Deterministic synthetic lab sessions with known truth (the input of ``make demo`` and of the tests).

A session (docs/formats.md) is four calibrated cameras looking at a 1 m calibration cube and at an
endoscopic tool that pivots through a trocar:

* **Lab frame** = calibration frame of the cube ``[0, 1]^3``, z up, metres.
* **Cameras** ``cam1..cam4``: 1280 x 1024 px, upper-left origin, v down, about 4-4.5 m from the
  centre of a 2 x 2 x 1.5 m capture volume, 1.5-2.5 m high, roughly 90 deg apart, focal
  1400-1700 px, zero skew, optional radial distortion ``k1, k2`` (OpenCV model) that the
  11-parameter DLT cannot represent. True DLT from ``P = K [R | t]``.
* **Calibration**: the 8 cube corners digitised in every camera (frame 0, or ``calib_frames`` frames of
  the static cube, each with its own noise) with Gaussian pixel noise.
* **Trials**: shaft markers ``T1`` (proximal) and ``T2`` (distal), 0.15 m apart, the tip
  ``tip_offset_m`` beyond ``T2``; the shaft pivots about a fixed trocar ``C`` with the RCM joints of
  docs/equations.md §f.1 (``u = (sin φ2, -sin φ1 cos φ2, cos φ1 cos φ2)`` in the RCM frame,
  ``tip = C + s3 u``). Surgeon-like motion: point-to-point movements with a minimum-snap
  (7th-order smoothstep) profile, pauses, peak tip speed about 0.6 m/s, plus an 8-12 Hz
  physiological tremor on the joints (so the shaft always passes exactly through ``C``).
  Truth derivatives (velocity, acceleration, jerk) are exact: Taylor-jet arithmetic on the
  analytic joint functions, no finite differences.
* **Observations**: projected markers plus Gaussian pixel noise; random occlusion intervals per
  camera and marker (about ``gap_rate`` of the samples), and deliberate windows where fewer than
  two cameras see a marker (short ones that gap filling must bridge, at least one long one that
  must stay missing). Outside those windows every marker is seen by at least two cameras, and at
  frame 0 every camera sees every marker (so "order of first appearance" is cam1, cam2, ...;
  with ``edge_windows`` the last marker is hidden at frame 0, the first one still seen).

Everything is pure: functions return arrays and frozen dataclasses; :mod:`mocap.synth.session`
writes them. All random numbers come from ``numpy.random.default_rng(seed)`` through spawned
streams (cameras, calibration noise, then per trial: tool, pixel noise, random occlusions,
windows), so e.g. changing ``duration_s`` does not change the cameras, and trial 1 is the same
whatever ``n_trials``. Same arguments give bit-identical arrays.
"""

from __future__ import annotations

from dataclasses import dataclass
from importlib import resources

import numpy as np

from mocap.camera.dlt import dlt_from_projection
from mocap.core.errors import MocapValueError

#: Image size of the synthetic cameras, (width, height) in pixels.
IMAGE_SIZE_PX = (1280, 1024)
#: Centre of the 2 x 2 x 1.5 m capture volume (x, y in [-0.5, 1.5], z in [0, 1.5]).
VOLUME_CENTER_M = (0.5, 0.5, 0.75)
#: Nominal trocar position, varied by a few centimetres per trial.
TROCAR_NOMINAL_M = (0.5, 0.5, 0.8)
#: Names of the shaft markers, proximal to distal, and of the tip pseudo-marker.
TOOL_MARKERS = ("T1", "T2")
TIP = "tip"
#: The RCM frame of every synthetic session (columns x_C, y_C, z_C in the lab frame, z up):
#: z_C down, x_C along lab x -- the pipeline's default frame (a test checks they agree).
SESSION_FRAME = ((1.0, 0.0, 0.0), (0.0, -1.0, 0.0), (0.0, 0.0, -1.0))


# ------------------------------------------------------------------ small helpers

def _readonly(a) -> np.ndarray:
    a = np.array(a, copy=True)
    a.setflags(write=False)
    return a


def load_cube() -> tuple[tuple[str, ...], np.ndarray]:
    """The shipped calibration cube: names ``P1..P8`` and corners, shape (8, 3), metres."""
    text = resources.files("mocap").joinpath("data/cube_1m.csv").read_text(encoding="utf-8")
    lines = [ln.strip() for ln in text.splitlines() if ln.strip()]
    header = [h.strip() for h in lines[0].split(",")]
    if header != ["marker", "x_m", "y_m", "z_m"]:  # pragma: no cover - shipped file
        raise MocapValueError(f"mocap/data/cube_1m.csv: unexpected header {header}")
    names, pts = [], []
    for ln in lines[1:]:
        name, *xyz = [f.strip() for f in ln.split(",")]
        names.append(name)
        pts.append([float(v) for v in xyz])
    return tuple(names), np.array(pts, dtype=float)


def _rot_axis(axis, angle) -> np.ndarray:
    """Rotation matrix about a unit axis (Rodrigues)."""
    a = np.asarray(axis, dtype=float)
    a = a / np.linalg.norm(a)
    K = np.array([[0, -a[2], a[1]], [a[2], 0, -a[0]], [-a[1], a[0], 0]])
    return np.eye(3) + np.sin(angle) * K + (1 - np.cos(angle)) * K @ K


# --------------------------------------------------------------------- cameras

def project_with_distortion(K, R, t, points, k1: float = 0.0, k2: float = 0.0) -> np.ndarray:
    """Pinhole projection with OpenCV radial distortion.

    ``x = (R X + t)_xy / (R X + t)_z``, ``x_d = x (1 + k1 r² + k2 r⁴)`` with ``r² = |x|²``
    (normalised camera coordinates), then ``(u, v, 1) = K (x_d, 1)``. With ``k1 = k2 = 0`` this
    is exactly the DLT of ``P = K [R | t]``.

    Parameters
    ----------
    K : array_like, shape (3, 3)
    R : array_like, shape (3, 3)
        Rotation lab -> camera (camera looks along +z, x right, y down).
    t : array_like, shape (3,)
        Metres; ``-R C``.
    points : array_like, shape (..., 3)
        Metres, lab frame.
    k1, k2 : float
        Radial distortion coefficients.

    Returns
    -------
    uv : ndarray, shape (..., 2)
        Pixels, upper-left origin.
    """
    K = np.asarray(K, dtype=float)
    Xc = np.asarray(points, dtype=float) @ np.asarray(R, dtype=float).T + np.asarray(t, dtype=float)
    x = Xc[..., :2] / Xc[..., 2:3]
    if k1 != 0.0 or k2 != 0.0:
        r2 = np.sum(x * x, axis=-1, keepdims=True)
        x = x * (1.0 + k1 * r2 + k2 * r2 * r2)
    u = K[0, 0] * x[..., 0] + K[0, 1] * x[..., 1] + K[0, 2]
    v = K[1, 1] * x[..., 1] + K[1, 2]
    return np.stack([u, v], axis=-1)


@dataclass(frozen=True, eq=False)
class SyntheticCameras:
    """The true cameras of a synthetic session.

    Attributes
    ----------
    names : tuple of str
        ``cam1..camN``.
    K : ndarray, shape (C, 3, 3)
        Intrinsics (fx, 0, cx / 0, fy, cy / 0, 0, 1), pixels.
    R : ndarray, shape (C, 3, 3)
        Rotation lab -> camera.
    t_m : ndarray, shape (C, 3)
        Translation, ``-R center``.
    center_m : ndarray, shape (C, 3)
        Optical centres in the lab frame.
    dlt : ndarray, shape (C, 11)
        True DLT parameters of the linear part ``P = K [R | t]``, gauge ``P[2, 3] = 1``.
    image_size_px : (int, int)
        (width, height).
    k1, k2 : float
        Radial distortion (same for every camera); the DLT ignores it.
    """

    names: tuple[str, ...]
    K: np.ndarray
    R: np.ndarray
    t_m: np.ndarray
    center_m: np.ndarray
    dlt: np.ndarray
    image_size_px: tuple[int, int]
    k1: float = 0.0
    k2: float = 0.0

    @property
    def n_cameras(self) -> int:
        return len(self.names)

    @property
    def projection(self) -> np.ndarray:
        """``K [R | t]``, shape (C, 3, 4) (not gauge-normalised)."""
        return self.K @ np.concatenate([self.R, self.t_m[:, :, None]], axis=2)

    def project(self, points) -> np.ndarray:
        """True projection (distortion included) of points (..., 3) -> (C, ..., 2) pixels."""
        return np.stack([
            project_with_distortion(self.K[c], self.R[c], self.t_m[c], points, self.k1, self.k2)
            for c in range(self.n_cameras)
        ])

    def camera_set(self):
        """The true cameras as a :class:`~mocap.camera.cameraset.CameraSet` of Brown cameras
        (their ``k1, k2``; no tangential or ``k3`` term), to compare a calibration with."""
        from mocap.camera.cameraset import CameraSet
        from mocap.camera.distortion import BrownCamera

        return CameraSet.from_models(self.names, [BrownCamera(self.K[i], [self.k1, self.k2, 0, 0, 0], self.R[i],
                                                              self.t_m[i]) for i in range(self.n_cameras)])

    def depth_m(self, points) -> np.ndarray:
        """Depth along each camera's optical axis, (..., 3) -> (C, ...)."""
        X = np.asarray(points, dtype=float)
        return np.stack([X @ self.R[c, 2] + self.t_m[c, 2] for c in range(self.n_cameras)])

    def to_dict(self) -> dict:
        """JSON-ready description (``truth/cameras.json``)."""
        w, h = self.image_size_px
        return {
            "format": "mocap.synth.cameras/1",
            "image_size_px": [int(w), int(h)],
            "distortion_model": "opencv radial: x_d = x (1 + k1 r^2 + k2 r^4), normalised coordinates",
            "cameras": [
                {
                    "name": name,
                    "dlt": self.dlt[c].tolist(),
                    "K": self.K[c].tolist(),
                    "R": self.R[c].tolist(),
                    "t_m": self.t_m[c].tolist(),
                    "center_m": self.center_m[c].tolist(),
                    "image_size_px": [int(w), int(h)],
                    "distortion": {"k1": float(self.k1), "k2": float(self.k2)},
                }
                for c, name in enumerate(self.names)
            ],
        }


def check_in_image(cameras: SyntheticCameras, points, *, what: str, names=None, margin_px: float = 10.0) -> None:
    """Raise unless every point is in front of every camera and projects inside its image.

    Parameters
    ----------
    cameras : SyntheticCameras
    points : array_like, shape (..., 3)
    what : str
        Named in the message (e.g. ``"cube corners"``).
    names : sequence of str, optional
        Names of the points along the last-but-one axis, for the message.
    margin_px : float
        Required distance from the image border.
    """
    X = np.asarray(points, dtype=float)
    w, h = cameras.image_size_px
    depth = cameras.depth_m(X)
    uv = cameras.project(X)
    for c, cam in enumerate(cameras.names):
        bad = (depth[c] <= 0.1) | ~np.isfinite(uv[c]).all(axis=-1)
        bad |= (uv[c][..., 0] < margin_px) | (uv[c][..., 0] > w - 1 - margin_px)
        bad |= (uv[c][..., 1] < margin_px) | (uv[c][..., 1] > h - 1 - margin_px)
        if np.any(bad):
            idx = np.argwhere(bad)[0]
            label = f" {names[idx[-1]]}" if names is not None and len(idx) else ""
            u, v = uv[c][tuple(idx)]
            raise MocapValueError(
                f"synthetic {what}{label} at {X[tuple(idx)].round(3).tolist()} m is outside camera {cam!r} "
                f"(u={u:.1f}, v={v:.1f} px, depth {depth[c][tuple(idx)]:.2f} m, image {w}x{h} px, margin "
                f"{margin_px:g} px): choose smaller motions, a longer camera distance or a shorter focal length"
            )


def make_cameras(
    rng: np.random.Generator,
    *,
    n_cameras: int = 4,
    image_size_px: tuple[int, int] = IMAGE_SIZE_PX,
    volume_center_m=VOLUME_CENTER_M,
    distance_m: tuple[float, float] = (4.0, 4.5),
    height_m: tuple[float, float] = (1.5, 2.5),
    focal_px: tuple[float, float] = (1400.0, 1700.0),
    azimuth_jitter_deg: float = 10.0,
    distortion_k1: float = 0.0,
    distortion_k2: float = 0.0,
    check_points=None,
) -> SyntheticCameras:
    """Place ``n_cameras`` cameras around the capture volume, looking at its centre.

    Camera c sits at azimuth ``30° + c·360°/n`` (± ``azimuth_jitter_deg``) around
    ``volume_center_m``, at a 3D distance drawn from ``distance_m`` and a height (lab z)
    drawn from ``height_m``; it looks at the volume centre (± 5 cm) with a small roll
    (± 2°). Focal length from ``focal_px`` (fy within 0.3 % of fx), principal point within
    15 px of the image centre, zero skew.

    Parameters
    ----------
    rng : numpy.random.Generator
    check_points : array_like, shape (N, 3), optional
        Points that must project inside every image (default: the 1 m cube's corners).

    Returns
    -------
    SyntheticCameras

    Raises
    ------
    MocapValueError
        When a check point falls outside an image, behind a camera, or the world origin
        is near a camera's principal plane, or the distortion folds the image.
    """
    if n_cameras < 2:
        raise MocapValueError(f"n_cameras must be at least 2, got {n_cameras}")
    w, h = (int(image_size_px[0]), int(image_size_px[1]))
    target0 = np.asarray(volume_center_m, dtype=float)
    Ks, Rs, ts, cs = [], [], [], []
    for c in range(n_cameras):
        az = np.deg2rad(30.0 + 360.0 * c / n_cameras + rng.uniform(-azimuth_jitter_deg, azimuth_jitter_deg))
        dist = rng.uniform(*distance_m)
        z_cam = rng.uniform(*height_m)
        dz = z_cam - target0[2]
        if abs(dz) >= dist:
            raise MocapValueError(f"camera height {z_cam:.2f} m cannot be reached at distance {dist:.2f} m")
        rh = np.sqrt(dist**2 - dz**2)
        centre = np.array([target0[0] + rh * np.cos(az), target0[1] + rh * np.sin(az), z_cam])
        target = target0 + rng.uniform(-0.05, 0.05, 3)
        roll = np.deg2rad(rng.uniform(-2.0, 2.0))
        f = rng.uniform(*focal_px)
        fy = f * (1.0 + rng.uniform(-0.003, 0.003))
        cx = (w - 1) / 2.0 + rng.uniform(-15.0, 15.0)
        cy = (h - 1) / 2.0 + rng.uniform(-15.0, 15.0)

        zc = target - centre
        zc /= np.linalg.norm(zc)
        xc = np.cross(zc, [0.0, 0.0, 1.0])
        xc /= np.linalg.norm(xc)
        yc = np.cross(zc, xc)  # points down in the image (v down)
        R = np.stack([xc, yc, zc])
        R = _rot_axis([0, 0, 1], roll) @ R  # roll about the optical axis (camera frame)
        K = np.array([[f, 0.0, cx], [0.0, fy, cy], [0.0, 0.0, 1.0]])
        Ks.append(K)
        Rs.append(R)
        ts.append(-R @ centre)
        cs.append(centre)
    K, R, t, centre = map(np.array, (Ks, Rs, ts, cs))
    P = K @ np.concatenate([R, t[:, :, None]], axis=2)
    dlt = dlt_from_projection(P)
    cams = SyntheticCameras(
        names=tuple(f"cam{c + 1}" for c in range(n_cameras)),
        K=_readonly(K), R=_readonly(R), t_m=_readonly(t), center_m=_readonly(centre), dlt=_readonly(dlt),
        image_size_px=(w, h), k1=float(distortion_k1), k2=float(distortion_k2),
    )

    names = None
    if check_points is None:
        names, check_points = load_cube()
    pts = np.asarray(check_points, dtype=float)
    # The world origin must be well in front of every camera: the L12 = 1 gauge breaks down
    # near the principal plane (docs/equations.md §a.1).
    depth_origin = cams.depth_m(np.zeros(3))
    depth_pts = np.median(cams.depth_m(pts), axis=-1)
    for c, cam in enumerate(cams.names):
        if depth_origin[c] < 0.5 * depth_pts[c]:
            raise MocapValueError(
                f"camera {cam!r}: the world origin is at depth {depth_origin[c]:.2f} m, near its principal "
                f"plane (check points at {depth_pts[c]:.2f} m); move the camera"
            )
    # Distortion must stay monotonic over the image (r(1 + k1 r² + k2 r⁴) increasing).
    if distortion_k1 != 0.0 or distortion_k2 != 0.0:
        # the largest radius on the image: a corner, from the principal point (not the full width)
        corners = np.array([[0.0, 0.0], [w - 1.0, 0.0], [0.0, h - 1.0], [w - 1.0, h - 1.0]])
        rmax2 = max(float(np.max(((corners[:, 0] - K[c, 0, 2]) / K[c, 0, 0]) ** 2
                                 + ((corners[:, 1] - K[c, 1, 2]) / K[c, 1, 1]) ** 2)) for c in range(n_cameras))
        r2 = np.linspace(0.0, rmax2, 200)
        if np.any(1.0 + 3.0 * distortion_k1 * r2 + 5.0 * distortion_k2 * r2**2 <= 0.0):
            raise MocapValueError(
                f"distortion k1={distortion_k1:g}, k2={distortion_k2:g} folds the image; use |k1| below about 0.5"
            )
    check_in_image(cams, pts, what="calibration point", names=names)
    return cams


# ------------------------------------------------------------------- jets

def _jet_mul(a, b):
    """Product of order-3 Taylor jets ``[f, f', f'', f''']`` (last axis), Leibniz rule."""
    a0, a1, a2, a3 = np.moveaxis(a, -1, 0)
    b0, b1, b2, b3 = np.moveaxis(b, -1, 0)
    return np.stack([
        a0 * b0,
        a1 * b0 + a0 * b1,
        a2 * b0 + 2.0 * a1 * b1 + a0 * b2,
        a3 * b0 + 3.0 * a2 * b1 + 3.0 * a1 * b2 + a0 * b3,
    ], axis=-1)


def _jet_sincos(th):
    """``sin`` and ``cos`` of an order-3 jet (Faà di Bruno)."""
    t0, t1, t2, t3 = np.moveaxis(th, -1, 0)
    s, c = np.sin(t0), np.cos(t0)

    def compose(g0, g1, g2, g3):
        return np.stack([g0, g1 * t1, g2 * t1**2 + g1 * t2, g3 * t1**3 + 3.0 * g2 * t1 * t2 + g1 * t3], axis=-1)

    return compose(s, c, -s, -c), compose(c, -s, -c, s)


def smoothstep7(tau) -> np.ndarray:
    """Minimum-snap rest-to-rest profile and its derivatives in τ, shape (..., 4).

    ``s = 35τ⁴ - 84τ⁵ + 70τ⁶ - 20τ⁷`` on [0, 1] (velocity, acceleration and jerk vanish at
    both ends, so jerk is continuous across movements); τ is clipped to [0, 1].
    """
    t = np.clip(np.asarray(tau, dtype=float), 0.0, 1.0)
    t2, t3 = t * t, t * t * t
    return np.stack([
        t2 * t2 * (35.0 - 84.0 * t + 70.0 * t2 - 20.0 * t3),
        140.0 * t3 * (1.0 - t) ** 3,
        t2 * (420.0 - 1680.0 * t + 2100.0 * t2 - 840.0 * t3),
        t * (840.0 - 5040.0 * t + 8400.0 * t2 - 4200.0 * t3),
    ], axis=-1)


def rcm_direction(phi1, phi2) -> np.ndarray:
    """Shaft direction in the RCM frame, ``u = (sin φ2, -sin φ1 cos φ2, cos φ1 cos φ2)`` (§f.1)."""
    phi1 = np.asarray(phi1, dtype=float)
    phi2 = np.asarray(phi2, dtype=float)
    return np.stack([np.sin(phi2), -np.sin(phi1) * np.cos(phi2), np.cos(phi1) * np.cos(phi2)], axis=-1)


# ------------------------------------------------------------------- tool motion

@dataclass(frozen=True, eq=False)
class ToolMotion:
    """Analytic RCM tool motion: evaluate joints and markers (with 3 derivatives) at any time.

    Joints ``q = (φ1 [rad], φ2 [rad], s3 [m])``: a rest pose, then movements k from
    ``move_from[k]`` to ``move_to[k]`` starting at ``move_start_s[k]`` and lasting
    ``move_duration_s[k]`` (7th-order smoothstep), constant in between; plus tremor
    ``Σ_i tremor_amp[j, i] sin(2π tremor_freq_hz[i] t + tremor_phase[j, i])`` on joint j.

    A point at signed distance ``s3 + offset`` from the trocar along the shaft is
    ``C + (s3 + offset) R_lab_rcm u(φ1, φ2)``: ``offset = 0`` for the tip,
    ``-tip_offset`` for T2 and ``-tip_offset - spacing`` for T1.
    """

    trocar_m: np.ndarray            # (3,)
    R_lab_rcm: np.ndarray           # (3, 3), columns x_C, y_C, z_C in the lab frame
    marker_names: tuple[str, ...]   # ("T1", "T2", "tip")
    marker_offsets_m: np.ndarray    # (M,)
    move_start_s: np.ndarray        # (n,)
    move_duration_s: np.ndarray     # (n,)
    move_from: np.ndarray           # (n, 3)
    move_to: np.ndarray             # (n, 3)
    rest_pose: np.ndarray           # (3,)
    tremor_freq_hz: np.ndarray      # (2,)
    tremor_amp: np.ndarray          # (3, 2) rad, rad, m
    tremor_phase: np.ndarray        # (3, 2) rad

    @property
    def breakpoints_s(self) -> np.ndarray:
        """Start and end times of every movement (where snap jumps)."""
        return np.sort(np.concatenate([self.move_start_s, self.move_start_s + self.move_duration_s]))

    def joint_jets(self, t, *, tremor: bool = True) -> np.ndarray:
        """Joints and their 1st-3rd time derivatives.

        Parameters
        ----------
        t : array_like, shape (T,)
            Seconds.

        Returns
        -------
        ndarray, shape (T, 3, 4)
            ``[..., j, n]`` = n-th derivative of joint j (φ1, φ2 in rad/sⁿ, s3 in m/sⁿ).
        """
        t = np.atleast_1d(np.asarray(t, dtype=float))
        q = np.zeros(t.shape + (3, 4))
        q[..., 0] = self.rest_pose
        if len(self.move_start_s):
            idx = np.clip(np.searchsorted(self.move_start_s, t, side="right") - 1, 0, None)
            T = self.move_duration_s[idx]
            s = smoothstep7((t - self.move_start_s[idx]) / T)
            s = s / np.stack([np.ones_like(T), T, T**2, T**3], axis=-1)
            delta = self.move_to[idx] - self.move_from[idx]
            q = self.move_from[idx][..., None] * np.array([1.0, 0, 0, 0]) + delta[..., None] * s[..., None, :]
        if tremor:
            w = 2.0 * np.pi * self.tremor_freq_hz                      # (2,)
            ph = w * t[..., None, None] + self.tremor_phase             # (T, 3, 2)
            for n in range(4):
                q[..., n] += np.sum(self.tremor_amp * w**n * np.sin(ph + n * np.pi / 2), axis=-1)
        return q

    def marker_jets(self, t, *, tremor: bool = True) -> np.ndarray:
        """Positions of the markers and tip with their 1st-3rd derivatives, lab frame.

        Returns
        -------
        ndarray, shape (T, M, 3, 4)
            ``[..., m, i, n]`` = n-th time derivative of coordinate i of marker m (m/sⁿ).
        """
        q = self.joint_jets(t, tremor=tremor)
        s1, c1 = _jet_sincos(q[..., 0, :])
        s2, c2 = _jet_sincos(q[..., 1, :])
        u = np.stack([s2, -_jet_mul(s1, c2), _jet_mul(c1, c2)], axis=-2)       # (T, 3, 4) RCM frame
        w = np.einsum("ij,tjn->tin", self.R_lab_rcm, u)                       # (T, 3, 4) lab frame
        d = np.repeat(q[..., None, 2, :], len(self.marker_offsets_m), axis=-2)  # (T, M, 4)
        d[..., 0] += self.marker_offsets_m
        X = _jet_mul(d[..., None, :], w[..., None, :, :])                     # (T, M, 3, 4)
        X[..., 0] += self.trocar_m
        return X

    def positions_m(self, t) -> np.ndarray:
        """Marker and tip positions only, (T,) -> (T, M, 3)."""
        return self.marker_jets(t)[..., 0]


SMOOTHSTEP7_PEAK_RATE = 35.0 / 16.0
"""Peak of ds/dτ of :func:`smoothstep7` (at τ = 1/2)."""


def _with_insertion(peaks, q_from, q_to, T) -> np.ndarray:
    """The marker peak speeds of a movement followed by its peak insertion speed |ds3/dt| (m/s)."""
    return np.append(peaks, SMOOTHSTEP7_PEAK_RATE * abs(float(q_to[2] - q_from[2])) / T)


def _movement_peaks(q_from, q_to, T, offsets_m, n=201) -> np.ndarray:
    """Peak speeds (m/s) of shaft points at ``s3 + offset`` during one tremor-free movement.

    ``|V|² = d² (cos²φ2 φ1'² + φ2'²) + s3'²`` with ``d = s3 + offset`` (the two partial
    derivatives of u are orthogonal, of norms cos φ2 and 1).
    """
    s = smoothstep7(np.linspace(0.0, 1.0, n))
    delta = q_to - q_from
    q = q_from + s[:, :1] * delta
    qd = s[:, 1:2] * delta / T
    ang2 = np.cos(q[:, 1]) ** 2 * qd[:, 0] ** 2 + qd[:, 1] ** 2
    d = q[:, 2:3] + np.asarray(offsets_m)[None, :]
    return np.sqrt((d**2 * ang2[:, None] + qd[:, 2:3] ** 2).max(axis=0))


@dataclass(frozen=True, eq=False)
class ToolTruth:
    """Sampled truth of one trial's tool motion.

    Attributes
    ----------
    motion : ToolMotion
        The analytic motion (evaluate at any time).
    time_s : ndarray, shape (T,)
        ``frame / rate_hz``.
    joints, joints_vel, joints_acc, joints_jerk : ndarray, shape (T, 3)
        ``(φ1 [rad], φ2 [rad], s3 [m])`` and their 1st-3rd time derivatives.
    marker_names : tuple of str
        ``("T1", "T2", "tip")``.
    positions_m, velocities_m_s, accelerations_m_s2, jerks_m_s3 : ndarray, shape (T, M, 3)
        Lab frame.
    tool_markers : tuple of str
        The observed shaft markers, proximal to distal (``("T1", "T2")``).
    tip_offset_m, marker_spacing_m : float
    """

    motion: ToolMotion
    time_s: np.ndarray
    joints: np.ndarray
    joints_vel: np.ndarray
    joints_acc: np.ndarray
    joints_jerk: np.ndarray
    marker_names: tuple[str, ...]
    positions_m: np.ndarray
    velocities_m_s: np.ndarray
    accelerations_m_s2: np.ndarray
    jerks_m_s3: np.ndarray
    tool_markers: tuple[str, ...]
    tip_offset_m: float
    marker_spacing_m: float

    @property
    def trocar_m(self) -> np.ndarray:
        return self.motion.trocar_m

    def joints_in(self, R_lab_rcm) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The joints, exactly, in another RCM frame with the same trocar.

        ``joints`` are in the frame the motion was drawn in (``R_lab_rcm``); the same
        shaft motion has other φ1, φ2 in another frame (s3 is the same). The shaft
        direction and its derivatives are exact, ``u = (tip - T2) / tip_offset_m`` from the
        marker jets; in the frame, ``v = Rᵀu``, ``φ2 = asin v_x`` and
        ``φ1 = atan2(-v_y, v_z)`` (docs/equations.md §f.2) are differentiated in closed
        form here (independently of :mod:`mocap.robot`, which the truth checks).

        Parameters
        ----------
        R_lab_rcm : array_like, shape (3, 3)
            Columns = the frame's axes in the lab frame.

        Returns
        -------
        q, dq, ddq : ndarray, shape (T, 3)
            ``(φ1 [rad], φ2 [rad], s3 [m])`` and their first and second time derivatives.
        """
        R = np.asarray(R_lab_rcm, dtype=float)
        i, k = self.marker_names.index(TIP), self.marker_names.index(self.tool_markers[-1])
        jets = (self.positions_m, self.velocities_m_s, self.accelerations_m_s2)
        v, v1, v2 = ((J[:, i] - J[:, k]) / self.tip_offset_m @ R for J in jets)     # (T, 3) each, in {C}
        x, x1, x2 = v[:, 0], v1[:, 0], v2[:, 0]
        c = np.sqrt(1.0 - x * x)
        p2, p2_1, p2_2 = np.arcsin(x), x1 / c, x2 / c + x * x1 * x1 / c**3
        a, a1, a2 = -v[:, 1], -v1[:, 1], -v2[:, 1]
        b, b1, b2 = v[:, 2], v1[:, 2], v2[:, 2]
        n, d = b * a1 - a * b1, a * a + b * b
        n1, d1 = b * a2 - a * b2, 2.0 * (a * a1 + b * b1)
        p1 = np.unwrap(np.arctan2(a, b))
        p1_1, p1_2 = n / d, (n1 * d - n * d1) / d**2
        s3 = self.joints[:, 2]
        return (np.column_stack([p1, p2, s3]), np.column_stack([p1_1, p2_1, self.joints_vel[:, 2]]),
                np.column_stack([p1_2, p2_2, self.joints_acc[:, 2]]))

    @property
    def R_lab_rcm(self) -> np.ndarray:
        return self.motion.R_lab_rcm

    @property
    def tip_m(self) -> np.ndarray:
        """(T, 3)."""
        return self.positions_m[:, self.marker_names.index(TIP)]


def simulate_tool(
    rng: np.random.Generator,
    *,
    n_frames: int,
    rate_hz: float = 100.0,
    trocar_m=None,
    tip_offset_m: float = 0.25,
    marker_spacing_m: float = 0.15,
    phi_max_rad: float = np.deg2rad(25.0),
    s3_range_m: tuple[float, float] = (0.055, 0.195),
    move_duration_s: tuple[float, float] = (0.4, 1.5),
    pause_s: tuple[float, float] = (0.2, 1.0),
    peak_tip_speed_m_s: float = 0.6,
    peak_marker_speed_m_s: float = 1.0,
    tremor_scale: float = 1.0,
    peak_insertion_speed_m_s: float = 0.15,
) -> ToolTruth:
    """Surgeon-like RCM tool motion about a trocar, sampled at ``rate_hz``.

    Draw order (fixed, so a longer trial only appends movements): trocar and RCM frame,
    tremor, rest pose, then (pause, movement) pairs until the trial is covered.

    * Trocar: ``trocar_m`` or ``(0.5, 0.5, 0.8) ± 3 cm``. RCM frame: ``x_C`` horizontal at a
      random azimuth, ``z_C`` = down tilted 2-5° about ``x_C``, ``y_C = z_C × x_C``.
    * Movements: targets φ1, φ2 uniform in ±``phi_max_rad``, s3 in ``s3_range_m``; duration
      uniform in ``move_duration_s``; a movement whose peak tip speed would exceed
      ``peak_tip_speed_m_s`` (or a marker's ``peak_marker_speed_m_s``) is shortened in
      amplitude until it peaks there; likewise for the insertion speed |ds3/dt| and
      ``peak_insertion_speed_m_s``; if no movement brings the tip to 97 % of its cap, the
      one that can come closest is sped up (not below 0.4 s, nor beyond any cap).
    * The insertion cap (0.15 m/s by default) keeps the demo within the shipped RCM robot
      (``mocap/data/rcm_robot.toml``): its s3 lead screw (4 mm per turn) at the motor's
      rated 3000 rpm moves the tool 0.2 m/s, and the cap leaves room for the tremor, the
      measurement noise and the drive's tracking.
    * Tremor: two frequencies in 8-12 Hz shared by the joints; per joint two sinusoids of
      0.2-0.4 mrad (φ1, φ2) and 0.04-0.08 mm (s3), times ``tremor_scale``, giving
      about 0.1-0.3 mm at the markers.

    Returns
    -------
    ToolTruth
    """
    if n_frames < 2:
        raise MocapValueError(f"a trial needs at least 2 frames, got {n_frames}")
    if tip_offset_m <= 0 or marker_spacing_m <= 0:
        raise MocapValueError("tip_offset_m and marker_spacing_m must be positive")
    duration = n_frames / rate_hz

    # Trocar and RCM frame.
    jitter = rng.uniform(-0.03, 0.03, 3)
    C = np.asarray(TROCAR_NOMINAL_M, dtype=float) + jitter if trocar_m is None else np.asarray(trocar_m, float)
    if C.shape != (3,):
        raise MocapValueError(f"trocar_m must have 3 coordinates, got {C.shape}")
    psi = rng.uniform(0.0, 2.0 * np.pi)
    tilt = np.deg2rad(rng.uniform(2.0, 5.0)) * rng.choice([-1.0, 1.0])
    x_C = np.array([np.cos(psi), np.sin(psi), 0.0])
    z_C = _rot_axis(x_C, tilt) @ np.array([0.0, 0.0, -1.0])
    y_C = np.cross(z_C, x_C)
    R_lab_rcm = np.stack([x_C, y_C, z_C], axis=1)

    # Tremor.
    f_trem = rng.uniform(8.0, 12.0, 2)
    amp = np.empty((3, 2))
    amp[:2] = rng.uniform(0.2e-3, 0.4e-3, (2, 2))
    amp[2] = rng.uniform(0.04e-3, 0.08e-3, 2)
    amp *= tremor_scale
    phase = rng.uniform(0.0, 2.0 * np.pi, (3, 2))

    # Point-to-point movements.
    lo = np.array([-phi_max_rad, -phi_max_rad, s3_range_m[0]])
    hi = np.array([phi_max_rad, phi_max_rad, s3_range_m[1]])
    rest = np.array([*rng.uniform(-0.8 * phi_max_rad, 0.8 * phi_max_rad, 2),
                     rng.uniform(0.7 * s3_range_m[0] + 0.3 * s3_range_m[1], 0.3 * s3_range_m[0] + 0.7 * s3_range_m[1])])
    offsets = np.array([-tip_offset_m - marker_spacing_m, -tip_offset_m, 0.0])
    caps = np.array([peak_marker_speed_m_s, peak_marker_speed_m_s, peak_tip_speed_m_s, peak_insertion_speed_m_s])
    tip_col = len(offsets) - 1
    pauses, durs, q_from, q_to, peaks = [], [], [], [], []
    q = rest.copy()
    elapsed = 0.0
    while elapsed < duration + 2.0:
        pause = rng.uniform(*pause_s)
        T = rng.uniform(*move_duration_s)
        target = rng.uniform(lo, hi)
        peak = _with_insertion(_movement_peaks(q, target, T, offsets), q, target, T)
        alpha = 1.0
        for _ in range(30):  # shrink the amplitude until the movement peaks at its cap
            ratio = np.max(peak / caps)
            if ratio <= 1.002:
                break
            alpha /= ratio
            peak = _with_insertion(_movement_peaks(q, q + alpha * (target - q), T, offsets), q,
                                   q + alpha * (target - q), T)
        target = q + alpha * (target - q)
        pauses.append(pause)
        durs.append(T)
        q_from.append(q)
        q_to.append(target)
        peaks.append(peak)
        q = target
        elapsed += pause + T
    durs = np.array(durs)
    peaks = np.array(peaks)  # (n, M): speeds scale as 1 / duration
    speedup = np.minimum(np.min(caps / np.maximum(peaks, 1e-300), axis=1), durs / move_duration_s[0])
    speedup = np.maximum(speedup, 1.0)
    if peaks[:, tip_col].max() < 0.97 * peak_tip_speed_m_s:
        k = int(np.argmax(peaks[:, tip_col] * speedup))
        durs[k] /= speedup[k]
    starts = np.cumsum(np.array(pauses)) + np.concatenate([[0.0], np.cumsum(durs)[:-1]])

    motion = ToolMotion(
        trocar_m=_readonly(C), R_lab_rcm=_readonly(R_lab_rcm),
        marker_names=(*TOOL_MARKERS, TIP),
        marker_offsets_m=_readonly(offsets),
        move_start_s=_readonly(starts), move_duration_s=_readonly(durs),
        move_from=_readonly(np.array(q_from)), move_to=_readonly(np.array(q_to)), rest_pose=_readonly(rest),
        tremor_freq_hz=_readonly(f_trem), tremor_amp=_readonly(amp), tremor_phase=_readonly(phase),
    )
    t = np.arange(n_frames) / rate_hz
    qj = motion.joint_jets(t)
    X = motion.marker_jets(t)
    return ToolTruth(
        motion=motion, time_s=_readonly(t),
        joints=_readonly(qj[..., 0]), joints_vel=_readonly(qj[..., 1]),
        joints_acc=_readonly(qj[..., 2]), joints_jerk=_readonly(qj[..., 3]),
        marker_names=motion.marker_names,
        positions_m=_readonly(X[..., 0]), velocities_m_s=_readonly(X[..., 1]),
        accelerations_m_s2=_readonly(X[..., 2]), jerks_m_s3=_readonly(X[..., 3]),
        tool_markers=TOOL_MARKERS, tip_offset_m=float(tip_offset_m), marker_spacing_m=float(marker_spacing_m),
    )


# ------------------------------------------------------------------- occlusions

@dataclass(frozen=True)
class OcclusionWindow:
    """A deliberate window where fewer than two cameras see ``marker``.

    ``frame_first..frame_last`` inclusive; ``cameras_seeing`` lists the (at most one)
    camera that still sees it (which may itself be randomly occluded there).
    """

    marker: str
    frame_first: int
    frame_last: int
    cameras_seeing: tuple[str, ...]
    rate_hz: float

    @property
    def n_frames(self) -> int:
        return self.frame_last - self.frame_first + 1

    @property
    def duration_s(self) -> float:
        """Missing samples times the sample interval."""
        return self.n_frames / self.rate_hz


def random_occlusions(
    rng: np.random.Generator,
    *,
    n_cameras: int,
    n_frames: int,
    n_markers: int,
    rate_hz: float,
    gap_rate: float,
    duration_s: tuple[float, float] = (0.03, 0.5),
) -> np.ndarray:
    """Random occlusion intervals per camera and marker.

    Each (camera, marker) stream gets intervals of ``duration_s`` (uniform) that cover
    ``round(gap_rate · (n_frames - 1))`` samples exactly, placed at random without
    touching each other, never at frame 0.

    Returns
    -------
    visible : ndarray of bool, shape (C, T, M)
    """
    visible = np.ones((n_cameras, n_frames, n_markers), dtype=bool)
    avail = n_frames - 1  # frame 0 stays visible
    target = int(round(gap_rate * avail))
    dmin = max(1, int(round(duration_s[0] * rate_hz)))
    dmax = max(dmin, int(round(duration_s[1] * rate_hz)))
    for c in range(n_cameras):
        for m in range(n_markers):
            if target <= 0:
                continue
            lens = []
            while sum(lens) < target:
                lens.append(int(rng.integers(dmin, dmax + 1)))
            lens[-1] -= sum(lens) - target
            if lens[-1] < dmin and len(lens) > 1:  # fold a short remainder into its neighbour
                extra = lens.pop()
                lens[-1] += extra
            k = len(lens)
            free = avail - target - (k - 1)  # visible samples beyond the one separating each pair
            if free < 0:
                raise MocapValueError(f"gap_rate {gap_rate:g} is too large for a trial of {n_frames} frames")
            cuts = np.sort(rng.integers(0, free + 1, k))
            gaps = np.diff(np.concatenate([[0], cuts])) + np.r_[0, np.ones(k - 1, dtype=int)]
            start = 1
            for g, L in zip(gaps, lens):
                start += int(g)
                visible[c, start:start + L, m] = False
                start += L
    return visible


def occlusion_windows(
    rng: np.random.Generator,
    *,
    n_frames: int,
    rate_hz: float,
    markers: tuple[str, ...],
    cameras: tuple[str, ...],
    n_short: int = 3,
    n_long: int = 1,
    short_s: tuple[float, float] = (0.05, 0.15),
    long_s: tuple[float, float] = (0.3, 0.6),
    margin_s: float = 0.5,
    separation_s: float = 0.5,
    edge_windows: bool = False,
) -> tuple[OcclusionWindow, ...]:
    """Deliberate windows where at most one camera sees a marker.

    ``n_short`` windows of ``short_s`` (fillable with ``max_gap_s = 0.2`` whether a gap is
    measured as missing samples × dt or as the span between the valid samples around it) and
    ``n_long`` of ``long_s`` (must stay missing), at least ``margin_s`` from the ends and
    ``separation_s`` apart, markers assigned in turn. With ``edge_windows`` two more short
    windows touch the first frame (last marker) and the last frame (first marker).

    Returns
    -------
    tuple of OcclusionWindow, sorted by first frame.
    """
    lens = [int(round(rng.uniform(*short_s) * rate_hz)) for _ in range(n_short)]
    lens += [int(round(rng.uniform(*long_s) * rate_hz)) for _ in range(n_long)]
    lens = [max(L, 1) for L in lens]
    order = rng.permutation(len(lens))
    lens = [lens[i] for i in order]
    lens, margin, sep = _fit_windows(lens, n_short, n_frames=n_frames, rate_hz=rate_hz, margin_s=margin_s,
                                     separation_s=separation_s, order=order)
    k = len(lens)
    free = n_frames - 2 * margin - sum(lens) - max(k - 1, 0) * sep
    if k and free < 0:
        raise MocapValueError(
            f"a trial of {n_frames} frames is too short for {k} occlusion windows of {sum(lens)} frames in all "
            f"(with {margin_s:g} s margins and {separation_s:g} s between them); use a longer duration_s "
            "or fewer windows"
        )
    cuts = np.sort(rng.integers(0, max(free, 0) + 1, k))
    gaps = np.diff(np.concatenate([[0], cuts])) if k else np.array([], dtype=int)
    first_marker = int(rng.integers(len(markers)))
    windows = []
    start = margin
    for i, (g, L) in enumerate(zip(gaps, lens)):
        start += int(g) + (sep if i else 0)
        see = int(rng.integers(0, 2))
        seeing = (cameras[int(rng.integers(len(cameras)))],) if see else ()
        windows.append(OcclusionWindow(markers[(first_marker + i) % len(markers)], start, start + L - 1,
                                       seeing, float(rate_hz)))
        start += L
    if edge_windows:
        for marker, at_start in ((markers[-1], True), (markers[0], False)):
            L = max(int(round(rng.uniform(*short_s) * rate_hz)), 1)
            a = 0 if at_start else n_frames - L
            windows.append(OcclusionWindow(marker, a, a + L - 1, (), float(rate_hz)))
    return tuple(sorted(windows, key=lambda w: (w.frame_first, w.marker)))


#: Shortest margin and separation of the occlusion windows in a short trial, s: the gap
#: filler needs valid samples on both sides of a gap (0.08 s by default).
MIN_WINDOW_SPACING_S = 0.1


def _fit_windows(lens, n_short, *, n_frames, rate_hz, margin_s, separation_s, order):
    """Make the windows fit a short trial: ``(lens, margin, separation)`` in frames.

    The nominal margins and separations are kept when the windows fit (every trial of
    round 1, so long trials are unchanged). Otherwise both shrink in proportion, down to
    :data:`MIN_WINDOW_SPACING_S`; if the windows still do not fit, short windows are left
    out first (keeping one), then the long ones, until they do.
    """
    def need(ls, m, s):
        return 2 * m + sum(ls) + max(len(ls) - 1, 0) * s

    margin, sep = int(round(margin_s * rate_hz)), int(round(separation_s * rate_hz))
    if not lens or need(lens, margin, sep) <= n_frames:
        return lens, margin, sep
    floor_m = min(margin, max(1, int(round(MIN_WINDOW_SPACING_S * rate_hz))))
    floor_s = min(sep, max(1, int(round(MIN_WINDOW_SPACING_S * rate_hz))))
    spacing = 2 * margin + max(len(lens) - 1, 0) * sep
    room = n_frames - sum(lens)
    f = max(room / spacing, 0.0) if spacing else 1.0
    margin, sep = max(floor_m, int(f * margin)), max(floor_s, int(f * sep))
    is_short = [int(i) < n_short for i in order]
    lens = list(lens)
    while lens and need(lens, margin, sep) > n_frames:
        shorts = [i for i, sh in enumerate(is_short) if sh]
        drop = shorts[-1] if len(shorts) > 1 or len(shorts) == len(lens) else \
            [i for i, sh in enumerate(is_short) if not sh][-1]
        del lens[drop], is_short[drop]
    return lens, margin, sep


def apply_windows(visible, windows, *, cameras, markers) -> np.ndarray:
    """Visibility after the deliberate windows, with at least two cameras elsewhere.

    Inside a window only the listed camera (if any) keeps its visibility. Outside every
    window, a sample seen by fewer than two cameras gets back the lowest-numbered randomly
    occluded cameras until two see it, so triangulation gaps are exactly the windows.

    Parameters
    ----------
    visible : ndarray of bool, shape (C, T, M)

    Returns
    -------
    ndarray of bool, shape (C, T, M)
    """
    vis = np.array(visible, dtype=bool, copy=True)
    C, T, M = vis.shape
    in_window = np.zeros((T, M), dtype=bool)
    for w in windows:
        m = markers.index(w.marker)
        in_window[w.frame_first:w.frame_last + 1, m] = True
    need = (vis.sum(axis=0) < 2) & ~in_window
    for c in range(C):
        add = need & ~vis[c]
        vis[c] |= add
        need &= vis.sum(axis=0) < 2
    for w in windows:
        m = markers.index(w.marker)
        sl = slice(w.frame_first, w.frame_last + 1)
        for c, cam in enumerate(cameras):
            if cam not in w.cameras_seeing:
                vis[c, sl, m] = False
    return vis


# ------------------------------------------------------------------- session

@dataclass(frozen=True, eq=False)
class SyntheticTrial:
    """One synthetic trial: tool truth and what the cameras recorded.

    Attributes
    ----------
    name : str
        ``trial_01``, ...
    rate_hz : float
    tool : ToolTruth
    uv_true_px : ndarray, shape (C, T, M, 2)
        Noise-free projections (distortion included) of the shaft markers
        ``tool.tool_markers``, occluded or not.
    visible : ndarray of bool, shape (C, T, M)
    uv_px : ndarray, shape (C, T, M, 2)
        Noisy observations, NaN where not visible.
    windows : tuple of OcclusionWindow
        The deliberate < 2-camera windows.
    """

    name: str
    rate_hz: float
    tool: ToolTruth
    uv_true_px: np.ndarray
    visible: np.ndarray
    uv_px: np.ndarray
    windows: tuple[OcclusionWindow, ...]

    @property
    def n_frames(self) -> int:
        return len(self.tool.time_s)

    @property
    def time_s(self) -> np.ndarray:
        return self.tool.time_s

    @property
    def markers(self) -> tuple[str, ...]:
        """Observed markers (columns of ``uv_px``)."""
        return self.tool.tool_markers


@dataclass(frozen=True, eq=False)
class SyntheticSession:
    """A synthetic lab session with its truth (see :func:`make_session`).

    Attributes
    ----------
    seed : int
    params : dict
        The arguments of :func:`make_session`.
    cameras : SyntheticCameras
    object_names : tuple of str
        Calibration control points ``P1..P8``.
    object_points_m : ndarray, shape (N, 3)
    calib_uv_true_px : ndarray, shape (C, N, 2)
        Noise-free projections of the control points.
    calib_uv_px : ndarray, shape (C, N, 2)
        Digitised control points (noisy), averaged over the digitised frames (what
        ``mocap calibrate`` does with them); frame 0 for a single-frame session.
    trials : tuple of SyntheticTrial
    calib_uv_frames_px : ndarray, shape (C, K, N, 2)
        Every digitised frame of the static cube (K = ``calib_frames``).

    The robot is mounted once per session: :attr:`frame_rotation` is the session's RCM
    frame (the pipeline's default, :func:`mocap.robot.default_rcm_frame`), the frame of
    the truth's joints (:meth:`truth_joints`); each trial's motion is drawn in a frame of
    its own (``tool.R_lab_rcm``), which only makes the movements vary.
    """

    seed: int
    params: dict
    cameras: SyntheticCameras
    object_names: tuple[str, ...]
    object_points_m: np.ndarray
    calib_uv_true_px: np.ndarray
    calib_uv_px: np.ndarray
    trials: tuple[SyntheticTrial, ...]
    calib_uv_frames_px: np.ndarray | None = None

    @property
    def frame_rotation(self) -> np.ndarray:
        """(3, 3): the session's RCM axes (columns) in the lab frame, :data:`SESSION_FRAME`."""
        return np.array(SESSION_FRAME, dtype=float)

    def truth_joints(self, trial) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """A trial's exact joints in the session frame, ``(q, dq, ddq)`` each (T, 3) (ToolTruth.joints_in)."""
        t = self.trial(trial) if isinstance(trial, str) else trial
        return t.tool.joints_in(self.frame_rotation)

    def trial(self, name: str) -> SyntheticTrial:
        for t in self.trials:
            if t.name == name:
                return t
        raise MocapValueError(f"no trial {name!r}; the session has {[t.name for t in self.trials]}")


def make_session(
    *,
    seed: int = 0,
    duration_s: float = 20.0,
    rate_hz: float = 100.0,
    pixel_noise_px: float = 0.5,
    gap_rate: float = 0.03,
    distortion_k1: float = 0.0,
    distortion_k2: float = 0.0,
    n_trials: int = 1,
    n_cameras: int = 4,
    tip_offset_m: float = 0.25,
    marker_spacing_m: float = 0.15,
    peak_tip_speed_m_s: float = 0.6,
    peak_marker_speed_m_s: float = 1.0,
    tremor_scale: float = 1.0,
    n_short_windows: int = 3,
    n_long_windows: int = 1,
    edge_windows: bool = False,
    calib_frames: int = 1,
) -> SyntheticSession:
    """A deterministic synthetic session: cameras, calibration digitisation, trials with truth.

    Parameters
    ----------
    seed : int
        Same seed and arguments give bit-identical arrays.
    duration_s, rate_hz : float
        Length and sampling of each trial (``round(duration_s · rate_hz)`` frames).
    pixel_noise_px : float
        SD of the Gaussian noise on every digitised point (calibration and trials).
    gap_rate : float
        Share of samples occluded at random per camera and marker (0 <= gap_rate < 0.5).
    distortion_k1, distortion_k2 : float
        Radial lens distortion (OpenCV model) applied to every projection.
    n_trials : int
        ``trial_01``, ``trial_02``, ...; each with its own trocar, motion and occlusions.
    tip_offset_m, marker_spacing_m : float
        T2 -> tip and T1 -> T2 distances along the shaft.
    peak_tip_speed_m_s : float
        Peak tip speed of the fastest movements (tremor adds about 2 cm/s).
    peak_marker_speed_m_s : float
        No movement moves a shaft marker faster than this.
    tremor_scale : float
        Multiplies the 8-12 Hz tremor amplitude (0 = none).
    n_short_windows, n_long_windows : int
        Deliberate < 2-camera windows per trial: short (0.05-0.15 s) and long (0.3-0.6 s).
    edge_windows : bool
        Also put a short window at the first and at the last frames.
    calib_frames : int
        Frames of the static cube digitised, each with its own noise (as a user clicking the
        corners in several frames of a calibration video); frame 0 is the same whatever
        ``calib_frames``.

    Returns
    -------
    SyntheticSession

    Raises
    ------
    MocapValueError
        For parameters out of range, or a geometry that puts a marker outside an image.
    """
    params = dict(
        seed=seed, duration_s=duration_s, rate_hz=rate_hz, pixel_noise_px=pixel_noise_px, gap_rate=gap_rate,
        distortion_k1=distortion_k1, distortion_k2=distortion_k2, n_trials=n_trials, n_cameras=n_cameras,
        tip_offset_m=tip_offset_m, marker_spacing_m=marker_spacing_m, peak_tip_speed_m_s=peak_tip_speed_m_s,
        peak_marker_speed_m_s=peak_marker_speed_m_s, tremor_scale=tremor_scale, n_short_windows=n_short_windows,
        n_long_windows=n_long_windows, edge_windows=edge_windows, calib_frames=calib_frames,
    )
    if not rate_hz > 0 or not duration_s > 0:
        raise MocapValueError(f"duration_s and rate_hz must be positive, got {duration_s} and {rate_hz}")
    if not pixel_noise_px >= 0:
        raise MocapValueError(f"pixel_noise_px must be >= 0, got {pixel_noise_px}")
    if not 0 <= gap_rate < 0.5:
        raise MocapValueError(f"gap_rate must be in [0, 0.5), got {gap_rate}")
    if int(n_trials) != n_trials or n_trials < 1 or n_trials > 99:
        raise MocapValueError(f"n_trials must be an integer from 1 to 99, got {n_trials}")
    if not peak_tip_speed_m_s > 0:
        raise MocapValueError(f"peak_tip_speed_m_s must be positive, got {peak_tip_speed_m_s}")
    if int(calib_frames) != calib_frames or calib_frames < 1:
        raise MocapValueError(f"calib_frames must be a positive integer, got {calib_frames}")
    n_frames = int(round(duration_s * rate_hz))

    root = np.random.default_rng(seed)
    cam_rng, calib_rng, trials_rng = root.spawn(3)
    cameras = make_cameras(cam_rng, n_cameras=n_cameras, distortion_k1=distortion_k1, distortion_k2=distortion_k2)
    obj_names, obj = load_cube()
    calib_true = cameras.project(obj)
    # Frame-major draws: frame 0 takes the same numbers as a single-frame session.
    noise = calib_rng.normal(0.0, 1.0, (int(calib_frames),) + calib_true.shape) * pixel_noise_px
    calib_frames_uv = np.moveaxis(calib_true + noise, 0, 1)                 # (C, K, N, 2)

    trials = []
    for k, trng in enumerate(trials_rng.spawn(int(n_trials))):
        tool_rng, noise_rng, occ_rng, win_rng = trng.spawn(4)
        tool = simulate_tool(tool_rng, n_frames=n_frames, rate_hz=rate_hz, tip_offset_m=tip_offset_m,
                             marker_spacing_m=marker_spacing_m, peak_tip_speed_m_s=peak_tip_speed_m_s,
                             peak_marker_speed_m_s=peak_marker_speed_m_s, tremor_scale=tremor_scale)
        M = len(tool.tool_markers)
        X = tool.positions_m[:, :M]
        check_in_image(cameras, X, what=f"tool marker (trial {k + 1})", names=tool.tool_markers)
        uv_true = cameras.project(X)                                        # (C, T, M, 2)
        noisy = uv_true + noise_rng.normal(0.0, 1.0, uv_true.shape) * pixel_noise_px
        vis = random_occlusions(occ_rng, n_cameras=cameras.n_cameras, n_frames=n_frames, n_markers=M,
                                rate_hz=rate_hz, gap_rate=gap_rate)
        windows = occlusion_windows(win_rng, n_frames=n_frames, rate_hz=rate_hz, markers=tool.tool_markers,
                                    cameras=cameras.names, n_short=n_short_windows, n_long=n_long_windows,
                                    edge_windows=edge_windows)
        vis = apply_windows(vis, windows, cameras=cameras.names, markers=tool.tool_markers)
        noisy[~vis] = np.nan
        trials.append(SyntheticTrial(
            name=f"trial_{k + 1:02d}", rate_hz=float(rate_hz), tool=tool,
            uv_true_px=_readonly(uv_true), visible=_readonly(vis), uv_px=_readonly(noisy), windows=windows,
        ))
    return SyntheticSession(
        seed=seed, params=params, cameras=cameras, object_names=obj_names, object_points_m=_readonly(obj),
        calib_uv_true_px=_readonly(calib_true), calib_uv_px=_readonly(calib_frames_uv.mean(axis=1)),
        calib_uv_frames_px=_readonly(calib_frames_uv), trials=tuple(trials),
    )
