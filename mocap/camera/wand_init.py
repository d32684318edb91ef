"""Calibration from a wand alone: initial cameras from the data, bundle adjustment, lab frame.

No camera is known beforehand. The wand's two ends (a known distance ``L`` apart) are
seen in many frames; optional background points (unpaired, one point per observation)
add correspondences. The steps:

1. **Intrinsics to start from**: the lab's camera profile (focal length, principal point,
   distortion) when given, else the principal point at the image centre and a guessed
   focal length (:data:`FOCAL_GUESS` × the image width, refined later).
2. **Relative pose of the best-connected camera pair** from the essential matrix of the
   undistorted, normalised correspondences (OpenCV's five-point solver in RANSAC), the
   metric scale from the median triangulated wand length.
3. **Every other camera by PnP** (RANSAC) on the points already triangulated, the camera
   with the most such points first; points re-triangulated after each camera.
4. Everything re-expressed in camera 1's frame (camera 1 at the origin, looking along +z).
5. **Bundle adjustment** (:mod:`mocap.camera.bundle`'s problem, without control points):
   the cameras, each wand frame (midpoint and direction, the length held at ``L``) and each
   background point, under a robust loss; camera 1's pose is held (the gauge), intrinsics
   refined or held as asked. Frames with an observation beyond :data:`OUTLIER_SIGMAS` σ are
   dropped (counted, listed) and the adjustment is repeated. Brown distortion terms asked
   for (and not in the profile) that the data do not determine (:func:`distortion_test_of`)
   are left out and the calibration redone without them.
6. **Lab frame** from axis points (:func:`axis_frame`), else camera 1's frame.

The figures: the wand score (100 × SD / mean of the wand length triangulated frame by frame
with the final cameras, easyWand's figure), the wand-length bias (mean - L), the per-camera
reprojection RMS, and the score the pixel noise predicts (first-order propagation of the
fitted pixel noise through the triangulation, :func:`mocap.camera.bundle.predicted_length_sd`).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from mocap.camera.cameraset import CameraSet
from mocap.camera.distortion import DISTORTION_NAMES, BrownCamera, undistort_normalized
from mocap.core.errors import MocapValueError

#: Focal length guessed without a profile, as a multiple of the image width (a ~53 deg lens).
FOCAL_GUESS = 1.0
#: An observation beyond this many pixel-noise SDs drops its wand frame (or background point).
OUTLIER_SIGMAS = 5.0
#: Fewest frames where two or more cameras see both wand ends.
MIN_FRAMES = 20
#: RANSAC threshold of the essential matrix and PnP, pixels.
RANSAC_PX = 3.0
#: Axis names accepted in ``[frame] axes``.
AXES = ("+x", "-x", "+y", "-y", "+z", "-z")


@dataclass(frozen=True)
class WandOnlyResult:
    """Cameras calibrated from a wand alone, with their figures.

    Attributes
    ----------
    cameras : CameraSet
        In the lab frame (axis points) or camera 1's frame.
    initial : CameraSet
        The data-initialised cameras before the adjustment (camera 1's frame).
    model : str
    distortion_terms : tuple of str
    length_m : float
        The given wand length.
    lengths_m : ndarray, shape (T,)
        Wand length triangulated per frame with the final cameras (NaN where not rebuilt or dropped).
    wand_score : float
        ``100 × SD / mean`` of ``lengths_m`` over the kept frames (percent; the sample SD,
        N - 1, as easyWand's MATLAB ``std``).
    wand_score_predicted : float
        ``100 × predicted SD / L`` from the fitted pixel noise.
    length_bias_m : float
        Mean of ``lengths_m`` minus ``length_m``.
    sigma_px : float
        Per-axis pixel noise of the adjustment: the inlier residuals' sum of squares over
        their degrees of freedom (observation components minus fitted parameters).
    rms_px : ndarray, shape (C,)
        Reprojection RMS per camera (wand ends and background points kept), ``sqrt(mean(du² + dv²))``.
    n_observations : ndarray of int, shape (C,)
    frames_used : ndarray of int
        Frames in the final adjustment.
    dropped_frames : ndarray of int
        Frames removed as outliers.
    n_frames_usable : int
        Frames where two or more cameras see both ends.
    n_background, n_background_dropped : int
    frame : dict
        How the lab frame was set (``source``, ``axes``, ``origin_m`` in camera 1's frame).
    extra : dict
    """

    cameras: CameraSet
    initial: CameraSet
    model: str
    distortion_terms: tuple
    length_m: float
    lengths_m: np.ndarray
    wand_score: float
    wand_score_predicted: float
    length_bias_m: float
    sigma_px: float
    rms_px: np.ndarray
    n_observations: np.ndarray
    frames_used: np.ndarray
    dropped_frames: np.ndarray
    n_frames_usable: int
    n_background: int
    n_background_dropped: int
    frame: dict
    extra: dict = field(default_factory=dict)


# ------------------------------------------------------------------ geometry helpers

def normalized_points(uv_px, K, dist) -> np.ndarray:
    """Undistorted normalised coordinates (C, ..., 2) of pixels (C, ..., 2) (NaN stays NaN)."""
    uv = np.asarray(uv_px, dtype=float)
    out = np.full(uv.shape, np.nan)
    for c in range(uv.shape[0]):
        xy = np.stack([(uv[c, ..., 0] - K[c, 0, 2]) / K[c, 0, 0], (uv[c, ..., 1] - K[c, 1, 2]) / K[c, 1, 1]],
                      axis=-1)
        out[c] = undistort_normalized(xy, dist[c]) if np.any(dist[c]) else xy
    return out


def triangulate_normalized(xy, R, t, placed) -> np.ndarray:
    """Linear (DLT) triangulation of normalised observations.

    Parameters
    ----------
    xy : ndarray, shape (C, N, 2)
        NaN where unseen.
    R, t : ndarray, shapes (C, 3, 3), (C, 3)
    placed : ndarray of bool, shape (C,)
        Cameras whose pose is known.

    Returns
    -------
    ndarray, shape (N, 3)
        NaN where fewer than two placed cameras see the point.
    """
    P = np.concatenate([R, t[:, :, None]], axis=2)                             # (C, 3, 4)
    seen = np.isfinite(xy).all(axis=-1) & placed[:, None]                        # (C, N)
    x = np.where(seen[..., None], xy, 0.0)
    rows_u = x[..., 0:1] * P[:, None, 2] - P[:, None, 0]                         # (C, N, 4)
    rows_v = x[..., 1:2] * P[:, None, 2] - P[:, None, 1]
    A = np.concatenate([rows_u, rows_v], axis=0) * np.concatenate([seen, seen])[..., None]
    A = np.moveaxis(A, 1, 0)                                                     # (N, 2C, 4)
    X = np.full((xy.shape[1], 3), np.nan)
    ok = seen.sum(axis=0) >= 2
    if ok.any():
        _, _, Vt = np.linalg.svd(A[ok])
        h = Vt[:, -1]
        with np.errstate(divide="ignore", invalid="ignore"):
            X[ok] = h[:, :3] / h[:, 3:4]
    # Points behind a camera that sees them are not trusted.
    depth = np.einsum("cij,nj->cni", R, np.nan_to_num(X))[..., 2] + t[:, None, 2]
    behind = (seen & (depth <= 0)).any(axis=0)
    X[behind] = np.nan
    return X


def _points_of(xy_wand, xy_bg):
    """Correspondence table: wand ends then background points, (C, 2T + B, 2)."""
    C, T = xy_wand.shape[:2]
    pts = xy_wand.reshape(C, 2 * T, 2)
    if xy_bg is not None and xy_bg.shape[1]:
        pts = np.concatenate([pts, xy_bg], axis=1)
    return pts


def _pair_pose(x1, x2, thr):
    """Relative pose (R, t unit) of camera 2 w.r.t. camera 1 from normalised matches (N, 2)."""
    import cv2

    E, mask = cv2.findEssentialMat(x1, x2, np.eye(3), method=cv2.RANSAC, prob=0.9999, threshold=thr)
    if E is None or E.shape != (3, 3):
        if E is not None and E.shape[0] % 3 == 0 and E.shape[0] > 3:
            E = E[:3]
        else:
            return None
    _, R, t, mask2 = cv2.recoverPose(E, x1, x2, np.eye(3), mask=mask)
    return R, t.ravel(), int(np.count_nonzero(mask2))


def initial_poses(xy_wand, length_m, *, xy_background=None, thr_norm=1e-3):
    """Camera poses in camera 1's frame, metric, from normalised wand (and background) observations.

    Parameters
    ----------
    xy_wand : ndarray, shape (C, T, 2, 2)
        Undistorted normalised coordinates of the wand ends, NaN where unseen.
    length_m : float
    xy_background : ndarray, shape (C, B, 2), optional
    thr_norm : float
        RANSAC threshold in normalised units (pixels / focal length).

    Returns
    -------
    R : ndarray, shape (C, 3, 3)
    t : ndarray, shape (C, 3)

    Raises
    ------
    MocapValueError
        When a camera shares too few points with the others to be placed.
    """
    import cv2

    C = xy_wand.shape[0]
    pts = _points_of(xy_wand, xy_background)
    seen = np.isfinite(pts).all(axis=-1)                                         # (C, N)
    shared = (seen[:, None] & seen[None]).sum(axis=-1)
    np.fill_diagonal(shared, 0)
    a, b = np.unravel_index(np.argmax(shared), shared.shape)
    if shared[a, b] < 8:
        raise MocapValueError(f"no two cameras share 8 or more wand points (best: {int(shared[a, b])}); "
                              "cannot start the calibration")
    both = seen[a] & seen[b]
    pose = _pair_pose(pts[a, both], pts[b, both], thr_norm)
    if pose is None:
        raise MocapValueError(f"cameras {a + 1} and {b + 1}: no relative pose from their shared points")
    R = np.tile(np.eye(3), (C, 1, 1))
    t = np.zeros((C, 3))
    placed = np.zeros(C, dtype=bool)
    R[b], t[b] = pose[0], pose[1]
    placed[[a, b]] = True
    # Metric scale from the wand length.
    Xw = triangulate_normalized(xy_wand.reshape(C, -1, 2), R, t, placed).reshape(-1, 2, 3)
    L = np.linalg.norm(Xw[:, 1] - Xw[:, 0], axis=1)
    L = L[np.isfinite(L)]
    if not len(L):
        raise MocapValueError(f"cameras {a + 1} and {b + 1} see no wand frame together; cannot set the scale")
    t[b] *= length_m / np.median(L)
    while not placed.all():
        X = triangulate_normalized(pts, R, t, placed)
        have = np.isfinite(X).all(axis=1)
        counts = np.where(placed, -1, (seen & have).sum(axis=1))
        c = int(np.argmax(counts))
        if counts[c] < 6:
            raise MocapValueError(f"camera {c + 1} sees only {int(counts[c])} of the points the other cameras "
                                  "rebuild (6 needed): cannot place it")
        use = seen[c] & have
        ok, rvec, tvec, inl = cv2.solvePnPRansac(X[use].astype(np.float64), pts[c, use].astype(np.float64),
                                                 np.eye(3), None, reprojectionError=float(thr_norm),
                                                 iterationsCount=500, confidence=0.9999,
                                                 flags=cv2.SOLVEPNP_EPNP)
        if not ok:
            raise MocapValueError(f"camera {c + 1}: no pose from the {int(use.sum())} points it shares")
        idx = np.nonzero(use)[0] if inl is None else np.nonzero(use)[0][inl.ravel()]
        ok, rvec, tvec = cv2.solvePnP(X[idx], pts[c, idx], np.eye(3), None, rvec, tvec, useExtrinsicGuess=True,
                                      flags=cv2.SOLVEPNP_ITERATIVE)
        R[c] = cv2.Rodrigues(rvec)[0]
        t[c] = tvec.ravel()
        placed[c] = True
    # Camera 1's axes, the origin on its optical axis at the wand's median depth (a DLT needs
    # the origin away from every camera's principal plane).
    R0, t0 = R[0].copy(), t[0].copy()
    Rn = R @ R0.T
    tn = t - np.einsum("cij,j->ci", Rn, t0)
    Xw = triangulate_normalized(xy_wand.reshape(C, -1, 2), Rn, tn, placed)
    z = Xw[np.isfinite(Xw).all(axis=1), 2]
    return reframe(Rn, tn, np.eye(3), np.array([0.0, 0.0, float(np.median(z)) if len(z) else 1.0]))


# ------------------------------------------------------------------ lab frame

def parse_axes(text: str) -> tuple:
    """``"origin,+x,+y"`` -> ``("+x", "+y")``; MocapValueError for anything else.

    The first name must be ``origin``; then one or two distinct axes from ``+x -x +y -y +z -z``
    (of different letters), in the order of the axis points after the origin.
    """
    names = [s.strip().lower() for s in str(text).split(",") if s.strip()]
    if not names or names[0] != "origin":
        raise MocapValueError(f"axes {text!r}: expected 'origin' first, e.g. 'origin,+z' or 'origin,+x,+y'")
    rest = names[1:]
    bad = [n for n in rest if n not in AXES]
    if bad or not 1 <= len(rest) <= 2 or len({n[1] for n in rest}) != len(rest):
        raise MocapValueError(f"axes {text!r}: after 'origin', one or two axes of different letters from "
                              f"{', '.join(AXES)}")
    return tuple(rest)


def axis_frame(points, axes, *, camera_x=None):
    """Rotation and origin of the lab frame from its digitised points.

    Parameters
    ----------
    points : ndarray, shape (1 + len(axes), 3)
        The origin then one point on each named axis, in the calibration's frame.
    axes : tuple of str
        From :func:`parse_axes`.
    camera_x : ndarray, shape (3,), optional
        With a single axis: the direction whose component orthogonal to it sets the next
        axis in cyclic order (x -> y -> z -> x); default camera 1's image-right direction
        ``(1, 0, 0)``.

    Returns
    -------
    Rl : ndarray, shape (3, 3)
        Columns: the lab's x, y, z axes in the calibration's frame.
    origin : ndarray, shape (3,)
    """
    P = np.asarray(points, dtype=float)
    if len(P) != len(axes) + 1 or not np.isfinite(P).all():
        raise MocapValueError(f"axis points: expected {len(axes) + 1} rebuilt points (origin, {', '.join(axes)}), "
                              f"got {int(np.isfinite(P).all(axis=1).sum())} of {len(P)}")
    o = P[0]
    cols = {}
    first = axes[0]
    v = (P[1] - o) * (1.0 if first[0] == "+" else -1.0)
    cols[first[1]] = v / np.linalg.norm(v)
    order = "xyz"
    if len(axes) == 2:
        second = axes[1]
        w = (P[2] - o) * (1.0 if second[0] == "+" else -1.0)
        name2 = second[1]
    else:
        w = np.array([1.0, 0.0, 0.0]) if camera_x is None else np.asarray(camera_x, dtype=float)
        name2 = order[(order.index(first[1]) + 1) % 3]
        if abs(np.dot(w / np.linalg.norm(w), cols[first[1]])) > 0.99:
            w = np.array([0.0, 1.0, 0.0])
    a1 = cols[first[1]]
    w = w - np.dot(w, a1) * a1
    cols[name2] = w / np.linalg.norm(w)
    third = [n for n in order if n not in cols][0]
    # Right-handed: x × y = z and cyclic.
    i3 = order.index(third)
    ni, nj = order[(i3 + 1) % 3], order[(i3 + 2) % 3]
    cols[third] = np.cross(cols[ni], cols[nj])
    return np.column_stack([cols["x"], cols["y"], cols["z"]]), o


def reframe(R, t, Rl, origin):
    """Camera poses (C, 3, 3), (C, 3) expressed in the frame ``X_old = Rl X_new + origin``."""
    return R @ Rl, np.einsum("cij,j->ci", R, origin) + t


# ------------------------------------------------------------------ adjustment

def _intrinsics_start(image_size_px, profile):
    """K (C, 3, 3), dist (C, 5) to start from."""
    C = len(image_size_px)
    K = np.zeros((C, 3, 3))
    dist = np.zeros((C, 5))
    for c, (w, h) in enumerate(image_size_px):
        if profile is not None and profile[c] is not None:
            Kc, dc = profile[c]
            K[c] = Kc
            dist[c] = dc
        else:
            f = FOCAL_GUESS * float(w)
            K[c] = [[f, 0.0, (w - 1) / 2.0], [0.0, f, (h - 1) / 2.0], [0.0, 0.0, 1.0]]
    return K, dist


class _Masked:
    """A least-squares problem with some parameters held at their value."""

    def __init__(self, prob, x_full, free):
        self.prob, self.x, self.free = prob, np.array(x_full, dtype=float), np.asarray(free)
        self._sp = prob.sparsity()[:, self.free]

    def full(self, q):
        x = self.x.copy()
        x[self.free] = q
        return x

    def residuals(self, q):
        return self.prob.residuals(self.full(q))

    def sparsity(self):
        return self._sp


def _wand_problem_class():
    from mocap.camera.bundle import _Problem, _project_pairs, _unpack_cameras

    class WandProblem(_Problem):
        """:class:`mocap.camera.bundle._Problem` without control points, plus free background points."""

        def __init__(self, cams, model, terms, frames, bg_uv, bg_X):
            C = len(cams)
            super().__init__(cams, model, "physical", terms, np.zeros((0, 3)), np.zeros((C, 0, 2)), frames)
            self.n_base = self.C * self.nc + self.n_len + 5 * self.F
            seen = np.isfinite(bg_uv).all(axis=-1) if bg_uv is not None else np.zeros((C, 0), dtype=bool)
            self.b_cam, self.b_pt = np.nonzero(seen)
            self.b_uv = bg_uv[seen] if bg_uv is not None else np.zeros((0, 2))
            self.bX0 = np.zeros((0, 3)) if bg_X is None else np.asarray(bg_X, dtype=float)
            self.B = len(self.bX0)

        def x0(self):
            return np.concatenate([super().x0(), self.bX0.ravel()])

        def split(self, p):
            return super().split(p[:self.n_base])

        def residuals(self, p):
            base = super().residuals(p[:self.n_base])
            if not self.B:
                return base
            cam, _, _ = self.split(p)
            state = _unpack_cameras(cam, self.model, self.param, self.terms)
            X = p[self.n_base:].reshape(self.B, 3)
            r = _project_pairs(state, self.b_cam, X[self.b_pt], self.model, self.param) - self.b_uv
            return np.concatenate([base, r.ravel()])

        def sparsity(self):
            from scipy import sparse

            S = super().sparsity()
            if not self.B:
                return S
            n_b = len(self.b_cam)
            S = sparse.hstack([S, sparse.csr_matrix((S.shape[0], 3 * self.B))])
            rows, cols = [], []
            for k in range(2):
                r = 2 * np.arange(n_b) + k
                rows += [np.repeat(r, self.nc), np.repeat(r, 3)]
                cols += [(self.b_cam[:, None] * self.nc + np.arange(self.nc)).ravel(),
                         (self.n_base + 3 * self.b_pt[:, None] + np.arange(3)).ravel()]
            rows, cols = np.concatenate(rows), np.concatenate(cols)
            Sb = sparse.coo_matrix((np.ones(len(rows)), (rows, cols)), shape=(2 * n_b, S.shape[1]))
            return sparse.vstack([S, Sb]).tocsr()

    return WandProblem


def _frames_dict(uv, X, length_m):
    d0 = X[:, 1] - X[:, 0]
    d0 /= np.linalg.norm(d0, axis=1, keepdims=True)
    F = len(X)
    return {"mid": X.mean(axis=1), "d0": d0, "uv": uv, "len_index": np.full(F, -1), "len_fixed": np.full(F, length_m),
            "n_len": 0, "len0": np.zeros(0)}


def _free_mask(prob, model, intrinsics, n_terms):
    """Free parameters: camera 1's pose held; intrinsics held when ``intrinsics == 'fixed'``."""
    n = len(prob.x0())
    free = np.ones(n, dtype=bool)
    nc = prob.nc
    free[4:10] = False                                         # camera 1: rotation vector and t
    if intrinsics == "fixed":
        for c in range(prob.C):
            free[c * nc:c * nc + 4] = False
            if model == "brown":
                free[c * nc + 10:c * nc + 10 + n_terms] = False
    return np.nonzero(free)[0]


def wand_only_calibrate(wand_uv, image_size_px, length_m, *, camera_names=None, background_uv=None,
                        axis_uv=None, axes=None, profile=None, intrinsics: str = "refine", model: str = "brown",
                        distortion_terms=("k1",), loss: str = "soft_l1", max_frames: int = 2000,
                        focal_guess=None, origin_m=None, distortion_test: bool = True) -> WandOnlyResult:
    """Calibrate every camera from wand observations alone.

    Parameters
    ----------
    wand_uv : array_like, shape (C, T, 2, 2)
        Pixels (upper-left origin) of the wand's two ends per camera and frame, NaN where unseen.
    image_size_px : sequence of (int, int), length C
        (width, height) of each camera.
    length_m : float
        The wand's length (distance between its two ends), metres.
    camera_names : sequence of str, optional
        Default ``cam1..camC``.
    background_uv : array_like, shape (C, B, 2), optional
        Unpaired points, each seen by two or more cameras.
    axis_uv : array_like, shape (C, K, 2), optional
        The lab frame's points: the origin then one point per axis of ``axes``.
    axes : tuple of str, optional
        From :func:`parse_axes`; required with ``axis_uv``.
    profile : sequence of (K (3, 3), dist (5,)) or None, optional
        Per camera, the intrinsics and distortion to start from (None: guessed).
    intrinsics : {"refine", "fixed"}
        Refine the intrinsics (and distortion terms), or hold them at the profile's values.
    model : {"brown", "dlt"}
        ``"dlt"``: a distortion-free pinhole, stored as its 11 DLT parameters; refused when
        the profile has distortion (the DLT cannot carry it).
    distortion_terms : sequence of str
        Brown model: coefficients estimated (the profile's non-zero ones are always kept).
    loss : str
        :func:`scipy.optimize.least_squares` loss.
    max_frames : int
        Wand frames in the adjustment (well spread) ; the wand score uses every kept frame.
    focal_guess : float, optional
        Multiple of the image width to start the focal length from without a profile.
    origin_m : array_like, shape (3,), optional
        Lab coordinates of the origin axis point (default ``(0, 0, 0)``): the frame is shifted
        so that the point sits there (an L-frame placed away from the lab's origin).
    distortion_test : bool
        Brown model, refined intrinsics: test each asked-for term the profile does not have
        (joint Wald test over the cameras, :func:`distortion_test`) and, when some are not
        determined, redo the calibration without them. ``extra["distortion_test"]`` reports
        it (None when not run).

    Returns
    -------
    WandOnlyResult

    Raises
    ------
    MocapValueError
        Too few frames, a camera that cannot be placed, bad options.
    """
    import warnings

    from mocap.camera.bundle import _camera_rms, _sigma, _solve, predicted_length_sd, spread_frames, usable_frames
    from mocap.core.errors import MocapWarning

    uv = np.array(wand_uv, dtype=float)
    if uv.ndim != 4 or uv.shape[2:] != (2, 2):
        raise MocapValueError(f"wand observations must be (cameras, frames, 2 ends, 2), got {uv.shape}")
    C, T = uv.shape[:2]
    names = tuple(camera_names) if camera_names is not None else tuple(f"cam{c + 1}" for c in range(C))
    if len(image_size_px) != C:
        raise MocapValueError(f"image sizes: {len(image_size_px)} given for {C} cameras")
    if intrinsics not in ("refine", "fixed"):
        raise MocapValueError(f"intrinsics {intrinsics!r}: expected 'refine' or 'fixed'")
    if model not in ("brown", "dlt"):
        raise MocapValueError(f"unknown camera model {model!r}; expected 'dlt' or 'brown'")
    if not length_m > 0:
        raise MocapValueError(f"wand length must be positive, got {length_m}")
    usable = usable_frames(uv)
    if usable.sum() < MIN_FRAMES:
        raise MocapValueError(f"only {int(usable.sum())} frames where two or more cameras see both wand ends, "
                              f"at least {MIN_FRAMES} needed")
    K, dist = _intrinsics_start(image_size_px, profile)
    if focal_guess is not None:
        for c, (w, _) in enumerate(image_size_px):
            if profile is None or profile[c] is None:
                K[c, 0, 0] = K[c, 1, 1] = float(focal_guess) * w
    if model == "dlt" and np.any(dist):
        raise MocapValueError("the camera profile has lens distortion, which the 11-parameter DLT cannot carry; "
                              "use --model brown")
    terms, prof_terms = (), []
    if model == "brown":
        prof_terms = [n for i, n in enumerate(DISTORTION_NAMES) if np.any(dist[:, i] != 0)]
        terms = tuple(n for n in DISTORTION_NAMES if n in set(distortion_terms) | set(prof_terms))
    bg = None if background_uv is None else np.array(background_uv, dtype=float)
    if bg is not None and (bg.ndim != 3 or bg.shape[0] != C or bg.shape[2] != 2):
        raise MocapValueError(f"background points must be (cameras={C}, points, 2), got {bg.shape}")
    if bg is not None:
        bg = bg[:, np.isfinite(bg).all(axis=-1).sum(axis=0) >= 2]

    # 1-4: initial poses.
    f_mean = float(np.mean(K[:, 0, 0]))
    xy = normalized_points(uv.reshape(C, T * 2, 2), K, dist).reshape(C, T, 2, 2)
    xy_bg = None if bg is None else normalized_points(bg, K, dist)
    R, t = initial_poses(np.where(usable[None, :, None, None], xy, np.nan), length_m, xy_background=xy_bg,
                         thr_norm=RANSAC_PX / f_mean)
    init = CameraSet.from_models(names, [BrownCamera(K[c], dist[c], R[c], t[c]) for c in range(C)])

    # 5: bundle adjustment, twice when frames are dropped.
    WandProblem = _wand_problem_class()
    keep = usable.copy()
    cams = init
    dropped = np.zeros(T, dtype=bool)
    bg_keep = None if bg is None else np.ones(bg.shape[1], dtype=bool)
    for rnd in range(2):
        Xall = triangulate_normalized(normalized_points(uv.reshape(C, T * 2, 2), *_kd(cams)).reshape(C, T * 2, 2),
                                      *_rt(cams), np.ones(C, dtype=bool)).reshape(T, 2, 3)
        cand = np.nonzero(keep & np.isfinite(Xall).all(axis=(1, 2)))[0]
        pick = cand[spread_frames(Xall[cand].reshape(len(cand), 6), int(max_frames))]
        bgu = None if bg is None else bg[:, bg_keep]
        bgX = None
        if bgu is not None:
            bgX = triangulate_normalized(normalized_points(bgu, *_kd(cams)), *_rt(cams), np.ones(C, dtype=bool))
            okb = np.isfinite(bgX).all(axis=1)
            bgu, bgX = bgu[:, okb], bgX[okb]
            idx_b = np.nonzero(bg_keep)[0][okb]
        prob = WandProblem(cams, model, terms, _frames_dict(uv[:, pick], Xall[pick], length_m), bgu, bgX)
        x0 = prob.x0()
        free = _free_mask(prob, model, intrinsics, len(terms))
        masked = _Masked(prob, x0, free)
        r0 = masked.residuals(x0[free])
        s0 = _sigma(r0)
        sol = _solve(masked, x0[free], loss=loss, f_scale=max(3.0 * s0, 0.5))
        sigma = _sigma(sol.fun, len(free))
        if loss != "linear" and 3.0 * sigma < 0.5 * max(3.0 * s0, 0.5):
            sol = _solve(masked, sol.x, loss=loss, f_scale=max(3.0 * sigma, 0.1))
            sigma = _sigma(sol.fun, len(free))
        x = masked.full(sol.x)
        cams = prob.cameras(x)
        res = sol.fun.reshape(-1, 2)
        e = np.linalg.norm(res, axis=1)
        n_w = len(prob.w_cam)
        bad_w = e[:n_w] > OUTLIER_SIGMAS * max(sigma, 1e-6)
        bad_frames = np.unique(pick[prob.w_frame[bad_w]])
        bad_b = e[n_w:] > OUTLIER_SIGMAS * max(sigma, 1e-6)
        if rnd == 1 or (not len(bad_frames) and not bad_b.any()):
            break
        dropped[bad_frames] = True
        keep &= ~dropped
        if bg is not None and bad_b.any():
            bg_keep[idx_b[np.unique(prob.b_pt[bad_b])]] = False
    test = None
    tested = tuple(t for t in terms if t not in prof_terms) if model == "brown" else ()
    if distortion_test and intrinsics == "refine" and tested:
        test = distortion_test_of(masked, sol, sigma, prob, free, terms, tested)
        if test["dropped"]:
            redo = wand_only_calibrate(
                wand_uv, image_size_px, length_m, camera_names=camera_names, background_uv=background_uv,
                axis_uv=axis_uv, axes=axes, profile=profile, intrinsics=intrinsics, model=model,
                distortion_terms=tuple(t for t in distortion_terms if t not in test["dropped"]), loss=loss,
                max_frames=max_frames, focal_guess=focal_guess, origin_m=origin_m, distortion_test=False)
            redo.extra["distortion_test"] = test
            return redo
    # Figures over every kept frame (the adjustment may have used a spread subset).
    lengths = np.full(T, np.nan)
    tri = cams.triangulate(np.where(keep[None, :, None, None], uv, np.nan))
    X = tri.points_m                                                             # (T, 2, 3)
    lengths[:] = np.linalg.norm(X[:, 1] - X[:, 0], axis=-1)
    ok = np.isfinite(lengths)
    if ok.sum() < 2:
        raise MocapValueError("the calibrated cameras rebuild fewer than two wand frames")
    # easyWand's score: MATLAB's std, the sample SD (N - 1), over the mean.
    mean = float(np.mean(lengths[ok]))
    sd = float(np.std(lengths[ok], ddof=1))
    all_X = cams.triangulate(np.where(usable[None, :, None, None], uv, np.nan)).points_m
    all_L = np.linalg.norm(all_X[:, 1] - all_X[:, 0], axis=-1)
    all_L = all_L[np.isfinite(all_L)]
    score_all = float(100.0 * np.std(all_L, ddof=1) / np.mean(all_L))
    # Pixel noise for the prediction: the inliers' residual sum of squares over its degrees of
    # freedom (unbiased for Gaussian noise; the median-based sigma of the robust loss reads
    # a few percent low once thousands of frame parameters are fitted).
    r_in = res[e < OUTLIER_SIGMAS * max(sigma, 1e-6)]
    sigma_ls = float(np.sqrt(np.sum(r_in**2) / max(r_in.size - len(free), 1)))
    pred_sd = predicted_length_sd(cams, X[ok], uv[:, ok], sigma_ls)
    rms = _camera_rms(prob.w_cam if not prob.B else np.concatenate([prob.w_cam, prob.b_cam]), res, C,
                      keep=e < OUTLIER_SIGMAS * max(sigma, 1e-6))
    n_obs = np.bincount(np.concatenate([prob.w_cam, prob.b_cam]) if prob.B else prob.w_cam, minlength=C)
    initial = init
    # 6: lab frame.
    frame = {"source": "camera 1", "axes": None}
    if axis_uv is not None:
        A = np.array(axis_uv, dtype=float)
        if axes is None:
            raise MocapValueError("axis points given without their axes")
        P = cams.triangulate(A[:, :, None]).points_m[:, 0]                       # (K, 3)
        if len(P) != len(axes) + 1:
            raise MocapValueError(f"axis points: {len(P)} points for axes origin,{','.join(axes)} "
                                  f"({len(axes) + 1} expected)")
        Rl, o = axis_frame(P, axes)
        shift = np.zeros(3) if origin_m is None else np.asarray(origin_m, dtype=float)
        if shift.shape != (3,) or not np.isfinite(shift).all():
            raise MocapValueError(f"origin_m: expected three finite coordinates, got {origin_m!r}")
        # X_old = Rl (X_lab - shift) + o.
        o = o - Rl @ shift
        cams = _reframed(cams, Rl, o)
        frame = {"source": "axis points", "axes": ",".join(("origin",) + tuple(axes)),
                 "origin_m": [float(v) for v in shift], "rotation": Rl.tolist(),
                 "origin_in_camera1_frame_m": [float(v) for v in P[0]]}
    else:
        warnings.warn("no axis points: the lab frame is camera 1's axes (z along its optical axis, y down its "
                      "image), the origin on its optical axis at the wand's median depth; add axis_xypts.csv and "
                      "[frame] axes to set it",
                      MocapWarning, stacklevel=2)
    return WandOnlyResult(
        cameras=cams, initial=initial, model=model, distortion_terms=terms, length_m=float(length_m),
        lengths_m=lengths, wand_score=100.0 * sd / mean, wand_score_predicted=100.0 * pred_sd / float(length_m),
        length_bias_m=mean - float(length_m), sigma_px=sigma_ls, rms_px=rms, n_observations=n_obs,
        frames_used=np.sort(pick), dropped_frames=np.nonzero(dropped)[0], n_frames_usable=int(usable.sum()),
        n_background=0 if bg is None else int(bg.shape[1]),
        n_background_dropped=0 if bg is None else int((~bg_keep).sum()), frame=frame,
        extra={"loss": loss, "intrinsics": intrinsics, "length_mean_m": mean, "length_sd_m": sd,
               "length_sd_predicted_m": pred_sd, "n_frames_kept": int(ok.sum()), "wand_score_all_frames": score_all, "nfev": int(sol.nfev),
               "focal_start_px": [float(v) for v in K[:, 0, 0]], "distortion_test": test},
    )


def distortion_test_of(masked, sol, sigma, prob, free, terms, tested, *, p_threshold=None) -> dict:
    """Joint Wald test per distortion term over the cameras (as :func:`mocap.camera.bundle.distortion_significance`).

    The covariance of the free parameters is ``sigma² (JᵀJ)⁻¹`` at the solution (the gauge:
    camera 1's pose held, the scale by the wand's length). For a term, its estimates ``e`` in
    the C cameras and their covariance ``S`` give ``W = eᵀ S⁻¹ e``, ``χ²(C)`` if the lenses
    have no such term; kept when its upper-tail probability is below ``p_threshold``
    (default :data:`mocap.camera.bundle.DISTORTION_P`).

    Returns
    -------
    dict
        ``p_threshold``, ``dropped`` and ``terms`` (per name ``estimate``, ``se``, ``z``,
        ``chi2``, ``dof``, ``p_value``, ``kept``), as the cube + wand test reports.
    """
    from mocap.camera.bundle import DISTORTION_P, wald_term_tests

    p_threshold = DISTORTION_P if p_threshold is None else float(p_threshold)
    C, nc = prob.C, prob.nc
    cam, _, _ = prob.split(masked.full(sol.x))
    where = {int(j): i for i, j in enumerate(free)}
    columns = [where[c * nc + 10 + terms.index(t)] for t in tested for c in range(C)]
    estimates = cam[:, [10 + terms.index(t) for t in tested]]
    return wald_term_tests(sol.jac, sigma, columns, estimates, tested, p_threshold=p_threshold)


def _kd(cams):
    """K (C, 3, 3) and dist (C, 5) of a CameraSet's lenses (pinhole from the DLT where none)."""
    lenses = [cams.lenses[c] or BrownCamera.from_dlt(cams.dlt[c]) for c in range(len(cams))]
    return np.array([l.K for l in lenses]), np.array([l.dist for l in lenses])


def _rt(cams):
    lenses = [cams.lenses[c] or BrownCamera.from_dlt(cams.dlt[c]) for c in range(len(cams))]
    return np.array([l.R for l in lenses]), np.array([l.t_m for l in lenses])


def _reframed(cams, Rl, origin):
    """The cameras in the frame ``X_old = Rl X_new + origin`` (same pixels for the same physical point)."""
    from mocap.camera.dlt import dlt_from_projection

    if all(l is not None for l in cams.lenses):
        models = []
        for l in cams.lenses:
            Rn, tn = reframe(l.R[None], l.t_m[None], Rl, origin)
            models.append(BrownCamera(l.K, l.dist, Rn[0], tn[0]))
        return CameraSet.from_models(cams.names, models, cams.info)
    # DLT: P_new = P_old [[Rl, o], [0, 1]].
    out = []
    for L in cams.dlt:
        P = np.append(L, 1.0).reshape(3, 4)
        T4 = np.eye(4)
        T4[:3, :3], T4[:3, 3] = Rl, origin
        out.append(dlt_from_projection((P @ T4)[None])[0])
    return CameraSet(cams.names, np.array(out), cams.info)


# ------------------------------------------------------------------ calibration.json

def wand_only_dict(result: WandOnlyResult, *, frames=None, files=None, image_size_px=None) -> dict:
    """The ``calibration.json`` body of a wand-only calibration.

    Parameters
    ----------
    result : WandOnlyResult
    frames : ndarray of int, shape (T,), optional
        The wand file's frame numbers (default ``0 .. T-1``), for ``dropped_frames``.
    files : dict, optional
        Input files named in ``wand_only.files``.
    image_size_px : sequence of (W, H), optional
        Each camera's image size, kept as its ``image_size_px`` (a DLTdv8 export's profile
        states it).

    Returns
    -------
    dict
        Per camera ``model``, the parameters, ``rms_px`` (= ``wand_rms_px``, the reprojection
        RMS of its wand and background observations), ``n_points`` (its observations),
        ``intrinsics``; top level ``model``, ``method`` ``"wand only"``, ``wand_score``,
        ``wand_length_bias_m`` and the ``wand_only`` and ``frame`` tables (docs/formats.md).
    """
    from mocap.camera.bundle import decompose_geometry

    cams = result.cameras
    T = len(result.lengths_m)
    frames = np.arange(T) if frames is None else np.asarray(frames)
    infos = []
    for c, name in enumerate(cams.names):
        rms = result.rms_px[c]
        infos.append({
            "model": cams.models[c],
            "rms_px": None if not np.isfinite(rms) else float(rms),
            "wand_rms_px": None if not np.isfinite(rms) else float(rms),
            "n_points": int(result.n_observations[c]),
            "center_m": [float(v) for v in cams.centers()[c]],
            "intrinsics": decompose_geometry(cams, c),
        })
        if image_size_px is not None:
            infos[-1]["image_size_px"] = [float(v) for v in image_size_px[c]]
    body = CameraSet(cams.names, cams.dlt, tuple(infos), cams.lenses)
    ex = result.extra
    extra = {
        "model": result.model,
        "method": "wand only",
        "wand_score": float(result.wand_score),
        "wand_length_bias_m": float(result.length_bias_m),
        "wand_only": {
            "length_m": result.length_m,
            "wand_score": float(result.wand_score),
            "wand_score_predicted": float(result.wand_score_predicted),
            "wand_score_all_frames": ex["wand_score_all_frames"],
            "length_mean_m": ex["length_mean_m"],
            "length_sd_m": ex["length_sd_m"],
            "length_sd_predicted_m": ex["length_sd_predicted_m"],
            "length_bias_m": float(result.length_bias_m),
            "sigma_px": float(result.sigma_px),
            "loss": ex["loss"],
            "intrinsics": ex["intrinsics"],
            "distortion_terms": list(result.distortion_terms),
            "distortion_test": ex.get("distortion_test"),
            "focal_start_px": ex["focal_start_px"],
            "n_frames_usable": int(result.n_frames_usable),
            "n_frames_adjusted": int(len(result.frames_used)),
            "n_frames_scored": int(ex["n_frames_kept"]),
            "n_frames_dropped": int(len(result.dropped_frames)),
            "dropped_frames": [int(frames[i]) for i in result.dropped_frames],
            "n_background": int(result.n_background),
            "n_background_dropped": int(result.n_background_dropped),
            "files": dict(files or {}),
        },
        "frame": dict(result.frame),
    }
    return body.to_dict(**extra)
