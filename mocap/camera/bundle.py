"""Bundle adjustment of every camera at once, with the tool's shaft markers as a calibration wand.

The calibration object (the cube) fixes the lab frame and the scale; the two shaft markers,
a fixed distance ``L`` apart, are seen by every camera in thousands of frames and pin the
cameras' relative geometry, intrinsics and lens distortion down far better than 8 corners.
The unknowns are the cameras and, per selected frame, the wand: its midpoint ``m`` (3) and
its direction (2, a local tangent parametrisation around the first estimate), so the markers
are ``m ∓ (L/2) d`` and the distance constraint holds exactly. ``L`` is a parameter per
trial unless it is known. The cost is the reprojection error (px) of the cube's control
points and of the wand markers, under a robust loss (``soft_l1``) against mislabelled
points, minimised by :func:`scipy.optimize.least_squares` (``trf``) with a sparse Jacobian
(each residual depends on one camera and one frame). Control points averaged over several
digitised frames weigh √n each. After the fit, :func:`cube_consistency` tests the control
points against the wand's pixel noise; a DLT that fails it (a distorted lens) is dropped for
the cube-only cameras, with a warning.

Camera parametrisations (``model``):

* ``"dlt"``: ``parametrization="physical"`` (default) is a pinhole with zero skew,
  ``fx, fy, cx, cy``, rotation vector, ``t`` (10 parameters, still an 11-parameter DLT);
  ``"free"`` refines the 11 DLT parameters themselves.
* ``"brown"``: the physical pinhole plus the distortion coefficients named in
  ``distortion_terms`` (default ``k1`` only: the tool covers the middle of the images, so
  higher terms rest on the cube's 8 corners alone and cost accuracy; see docs/calibration.md).
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass, field, replace

import numpy as np

from mocap.camera.distortion import DISTORTION_NAMES, BrownCamera, distort_normalized
from mocap.camera.cameraset import CameraSet
from mocap.camera.dlt import dlt_from_projection
from mocap.core.errors import MocapValueError, MocapWarning

#: Fewest frames (>= 2 cameras seeing both markers) a wand trial must offer.
MIN_WAND_FRAMES = 50
#: Tolerance of the inner LSMR solves of the trust-region steps (too loose: zig-zag steps).
LSMR_TOL = 1e-9
#: Largest relative disagreement between a given wand distance and the cube-scaled data.
DISTANCE_TOLERANCE = 0.03
#: Below this upper-tail probability of the control points' chi-square, the refined DLT
#: cannot explain the cube and the wand together (a distorted lens): keep the cube-only DLT.
CUBE_CHECK_P = 1e-3
#: A distortion term is kept when the joint Wald test of its estimates in every camera
#: (:func:`distortion_significance`) rejects "zero in all cameras" below this probability;
#: else the data do not determine it, and the adjustment is redone without it.
DISTORTION_P = 1e-3
#: Rayleigh median / sigma (median of |e| for a 2D isotropic Gaussian residual).
_RAYLEIGH_MEDIAN = np.sqrt(2.0 * np.log(2.0))


@dataclass(frozen=True)
class Wand:
    """2D observations of one trial's two shaft markers.

    Attributes
    ----------
    name : str
        The trial, named in messages.
    uv_px : ndarray, shape (C, T, 2, 2)
        Pixels of the two markers in the calibration's C cameras (NaN where unseen).
    distance_m : float or None
        Known marker distance; None to estimate it.
    """

    name: str
    uv_px: np.ndarray
    distance_m: float | None = None


@dataclass(frozen=True)
class WandReport:
    """Figures of one wand trial.

    Attributes
    ----------
    name : str
    distance_m : float
        Known, or estimated by the adjustment.
    distance_estimated : bool
    initial_distance_m : float
        Median marker distance triangulated with the initial cameras.
    n_frames_usable, n_frames_used : int
        Frames with >= 2 cameras seeing both markers; frames in the adjustment.
    length_sd_before_m, length_sd_after_m : float
        SD of the triangulated marker distance over every usable frame.
    length_sd_predicted_m : float
        SD the pixel noise alone predicts with the refined cameras.
    """

    name: str
    distance_m: float
    distance_estimated: bool
    initial_distance_m: float
    n_frames_usable: int
    n_frames_used: int
    length_sd_before_m: float
    length_sd_after_m: float
    length_sd_predicted_m: float

    def to_dict(self) -> dict:
        return {k: (float(v) if isinstance(v, (float, np.floating)) else v) for k, v in self.__dict__.items()}


@dataclass(frozen=True)
class BundleResult:
    """Refined cameras and their figures.

    Attributes
    ----------
    cameras : CameraSet
    initial : CameraSet
    model, parametrization : str
    cube_rms_before_px, cube_rms_after_px : ndarray, shape (C,)
        Reprojection RMS of the control points per camera.
    wand_rms_before_px, wand_rms_after_px : ndarray, shape (C,)
        Reprojection RMS of the wand observations in the adjustment per camera (inliers:
        residual below 5 sigma), NaN for a camera without any.
    sigma_px : float
        Robust per-axis pixel noise after the adjustment (corrected for the fitted parameters).
    n_outliers : int
        Wand observations beyond 5 sigma after the adjustment.
    wands : tuple of WandReport
    cost, nfev, status
        From :func:`scipy.optimize.least_squares`.
    """

    cameras: CameraSet
    initial: CameraSet
    model: str
    parametrization: str
    cube_rms_before_px: np.ndarray
    cube_rms_after_px: np.ndarray
    wand_rms_before_px: np.ndarray
    wand_rms_after_px: np.ndarray
    sigma_px: float
    n_outliers: int
    wands: tuple
    cost: float
    nfev: int
    status: int
    extra: dict = field(default_factory=dict)


# ------------------------------------------------------------------ camera parameters

def _distortion_index(terms):
    """Positions in ``(k1, k2, p1, p2, k3)`` of the estimated coefficients ``terms`` (names)."""
    return [DISTORTION_NAMES.index(n) for n in terms]


def _n_camera_params(model, parametrization, terms):
    if model == "brown":
        return 10 + len(_distortion_index(terms))
    return 11 if parametrization == "free" else 10


def _pack_camera(cams: CameraSet, c, model, parametrization, terms):
    """Initial parameter vector of camera c."""
    from scipy.spatial.transform import Rotation

    if model == "dlt" and parametrization == "free":
        return cams.dlt[c].copy()
    lens = cams.lenses[c] or BrownCamera.from_dlt(cams.dlt[c])
    K = lens.K
    p = [K[0, 0], K[1, 1], K[0, 2], K[1, 2], *Rotation.from_matrix(lens.R).as_rotvec(), *lens.t_m]
    if model == "brown":
        p += list(lens.dist[_distortion_index(terms)])
    return np.array(p)


def _unpack_cameras(params, model, parametrization, terms):
    """(C, n) parameters -> (K (C, 3, 3), dist (C, 5), R (C, 3, 3), t (C, 3)) or DLT (C, 11)."""
    from scipy.spatial.transform import Rotation

    if model == "dlt" and parametrization == "free":
        return params
    C = len(params)
    K = np.zeros((C, 3, 3))
    K[:, 0, 0], K[:, 1, 1], K[:, 0, 2], K[:, 1, 2], K[:, 2, 2] = params[:, 0], params[:, 1], params[:, 2], \
        params[:, 3], 1.0
    R = Rotation.from_rotvec(params[:, 4:7]).as_matrix()
    dist = np.zeros((C, 5))
    if model == "brown":
        dist[:, _distortion_index(terms)] = params[:, 10:]
    return K, dist, R, params[:, 7:10]


def _project_pairs(cam_state, cam_idx, X, model, parametrization):
    """Pixels (n, 2) of points X (n, 3) in cameras cam_idx (n,)."""
    if model == "dlt" and parametrization == "free":
        L = cam_state[cam_idx]
        den = np.einsum("ni,ni->n", L[:, 8:11], X) + 1.0
        u = (np.einsum("ni,ni->n", L[:, 0:3], X) + L[:, 3]) / den
        v = (np.einsum("ni,ni->n", L[:, 4:7], X) + L[:, 7]) / den
        return np.stack([u, v], axis=-1)
    K, dist, R, t = cam_state
    Xc = np.einsum("nij,nj->ni", R[cam_idx], X) + t[cam_idx]
    xy = Xc[:, :2] / Xc[:, 2:3]
    if model == "brown":
        xy = distort_normalized(xy, dist[cam_idx])
    k = K[cam_idx]
    return np.stack([k[:, 0, 0] * xy[:, 0] + k[:, 0, 2], k[:, 1, 1] * xy[:, 1] + k[:, 1, 2]], axis=-1)


def _camera_set(params, names, model, parametrization, terms, infos=()):
    state = _unpack_cameras(params, model, parametrization, terms)
    if model == "dlt" and parametrization == "free":
        return CameraSet(tuple(names), state, tuple(infos))
    K, dist, R, t = state
    if model == "dlt":
        P = K @ np.concatenate([R, t[:, :, None]], axis=2)
        return CameraSet(tuple(names), dlt_from_projection(P), tuple(infos))
    return CameraSet.from_models(names, [BrownCamera(K[c], dist[c], R[c], t[c]) for c in range(len(names))], infos)


# ------------------------------------------------------------------ wand frames

def _tangent_basis(d):
    """Two unit vectors (F, 3) each orthogonal to the unit directions d (F, 3) and to each other."""
    helper = np.where(np.abs(d[:, :1]) < 0.9, [[1.0, 0.0, 0.0]], [[0.0, 1.0, 0.0]])
    e1 = np.cross(d, helper)
    e1 /= np.linalg.norm(e1, axis=1, keepdims=True)
    return e1, np.cross(d, e1)


def usable_frames(uv_px) -> np.ndarray:
    """Frames where at least two cameras see both markers, boolean (T,), from uv (C, T, 2, 2)."""
    both = np.isfinite(uv_px).all(axis=(-1, -2))                          # (C, T)
    return both.sum(axis=0) >= 2


def spread_frames(points, k: int) -> np.ndarray:
    """Indices of ``k`` well-spread frames by farthest-point sampling.

    Parameters
    ----------
    points : ndarray, shape (F, 6)
        Both marker positions per candidate frame (position and orientation of the wand).
    k : int

    Returns
    -------
    ndarray of int, sorted
    """
    F = len(points)
    if F <= k:
        return np.arange(F)
    start = int(np.argmin(np.linalg.norm(points - np.median(points, axis=0), axis=1)))
    chosen = [start]
    dmin = np.linalg.norm(points - points[start], axis=1)
    for _ in range(k - 1):
        nxt = int(np.argmax(dmin))
        chosen.append(nxt)
        np.minimum(dmin, np.linalg.norm(points - points[nxt], axis=1), out=dmin)
    return np.sort(np.array(chosen))


def _marker_lengths(cams: CameraSet, uv_px):
    """Triangulated marker distance per frame (T,), NaN where a marker is not rebuilt."""
    X = cams.triangulate(uv_px).points_m                                   # (T, 2, 3)
    return np.linalg.norm(X[:, 1] - X[:, 0], axis=-1), X


def _robust_sd(x) -> float:
    x = x[np.isfinite(x)]
    if len(x) < 2:
        return float("nan")
    return float(np.std(x))


# ------------------------------------------------------------------ the problem

class _Problem:
    """Residuals, sparsity and unpacking of one adjustment (all arrays prepared once)."""

    def __init__(self, cams, model, parametrization, terms, object_points, object_uv, frames, object_frames=None):
        self.names, self.model, self.param, self.terms = cams.names, model, parametrization, terms
        C = len(cams)
        self.nc = _n_camera_params(model, parametrization, terms)
        self.cam0 = np.array([_pack_camera(cams, c, model, parametrization, terms) for c in range(C)])
        seen = np.isfinite(object_uv).all(axis=-1)                              # (C, M)
        self.cube_cam, cube_pt = np.nonzero(seen)
        self.cube_pt = cube_pt
        self.cube_X = object_points[cube_pt]
        self.cube_uv = object_uv[seen]
        # A control point averaged over n digitised frames has sigma / sqrt(n): weight sqrt(n).
        n = np.ones(seen.shape) if object_frames is None else np.broadcast_to(object_frames, seen.shape)
        self.cube_base_weight = np.sqrt(n[seen].astype(float))
        self.cube_weight = self.cube_base_weight.copy()
        # Wand frames: mid (F, 3), first direction d0 (F, 3), length parameter or fixed value per frame.
        self.mid0, self.d0, self.len_index, self.len_fixed = (frames[k] for k in ("mid", "d0", "len_index",
                                                                                "len_fixed"))
        self.e1, self.e2 = _tangent_basis(self.d0)
        self.n_len = int(frames["n_len"])
        self.len0 = frames["len0"]
        uv = frames["uv"]                                                         # (C, F, 2, 2)
        ok = np.isfinite(uv).all(axis=-1)
        self.w_cam, self.w_frame, self.w_marker = np.nonzero(ok)
        self.w_uv = uv[ok]
        self.w_sign = np.where(self.w_marker == 0, -0.5, 0.5)
        self.F = len(self.mid0)
        self.C = C

    # layout: cameras (C * nc) | lengths (n_len) | frames (F * 5)
    def x0(self):
        return np.concatenate([self.cam0.ravel(), self.len0, np.concatenate([self.mid0, np.zeros((self.F, 2))],
                                                                             axis=1).ravel()])

    def split(self, p):
        nc = self.C * self.nc
        cam = p[:nc].reshape(self.C, self.nc)
        lens = p[nc:nc + self.n_len]
        fr = p[nc + self.n_len:].reshape(self.F, 5)
        return cam, lens, fr

    def wand_points(self, lens, fr):
        d = self.d0 + fr[:, 3:4] * self.e1 + fr[:, 4:5] * self.e2
        d /= np.linalg.norm(d, axis=1, keepdims=True)
        L = np.where(self.len_index >= 0, lens[np.maximum(self.len_index, 0)] if self.n_len else 0.0,
                     self.len_fixed)
        return fr[:, :3], d, L

    def residuals(self, p):
        cam, lens, fr = self.split(p)
        state = _unpack_cameras(cam, self.model, self.param, self.terms)
        r_cube = (_project_pairs(state, self.cube_cam, self.cube_X, self.model, self.param) - self.cube_uv)
        r_cube *= self.cube_weight[:, None]
        mid, d, L = self.wand_points(lens, fr)
        f = self.w_frame
        X = mid[f] + (self.w_sign * L[f])[:, None] * d[f]
        r_wand = _project_pairs(state, self.w_cam, X, self.model, self.param) - self.w_uv
        return np.concatenate([r_cube.ravel(), r_wand.ravel()])

    def sparsity(self):
        from scipy.sparse import coo_matrix

        nc, n_cam = self.nc, self.C * self.nc
        rows, cols = [], []
        n1 = len(self.cube_cam)
        for k in range(2):                 # u and v rows
            r = 2 * np.arange(n1) + k
            rows.append(np.repeat(r, nc))
            cols.append((self.cube_cam[:, None] * nc + np.arange(nc)).ravel())
            r = 2 * (n1 + np.arange(len(self.w_cam))) + k
            rows.append(np.repeat(r, nc))
            cols.append((self.w_cam[:, None] * nc + np.arange(nc)).ravel())
            rows.append(np.repeat(r, 5))
            cols.append((n_cam + self.n_len + self.w_frame[:, None] * 5 + np.arange(5)).ravel())
            li = self.len_index[self.w_frame]
            has = li >= 0
            rows.append(r[has])
            cols.append(n_cam + li[has])
        rows, cols = np.concatenate(rows), np.concatenate(cols)
        shape = (2 * (n1 + len(self.w_cam)), n_cam + self.n_len + 5 * self.F)
        return coo_matrix((np.ones(len(rows)), (rows, cols)), shape=shape).tocsr()

    def cameras(self, p, infos=()):
        cam, _, _ = self.split(p)
        return _camera_set(cam, self.names, self.model, self.param, self.terms, infos)

    def n_cube_residuals(self):
        return 2 * len(self.cube_cam)


def _sigma(res, n_params: int = 0) -> float:
    """Robust per-axis SD of residual components, corrected for the ``n_params`` fitted.

    Each frame's wand absorbs 5 of its ~14 residual components, so the raw spread of the
    residuals underestimates the pixel noise by ``sqrt((N - P) / N)``.
    """
    r = np.abs(res[np.isfinite(res)])
    if not r.size:
        return 0.0
    dof = max(r.size - n_params, 1)
    return float(1.4826 * np.median(r) * np.sqrt(r.size / dof))


def _solve(problem, p0, *, loss, f_scale, max_nfev=None):
    from scipy.optimize import least_squares

    return least_squares(problem.residuals, p0, jac_sparsity=problem.sparsity(), method="trf", loss=loss,
                         f_scale=f_scale, x_scale="jac", max_nfev=max_nfev,
                         tr_options={"atol": LSMR_TOL, "btol": LSMR_TOL})


# ------------------------------------------------------------------ preparation

def _prepare_wand(cams, wand, *, min_frames, tolerance):
    """Check one wand trial; its usable frames, cleaned observations and initial figures."""
    uv = np.array(wand.uv_px, dtype=float)
    if uv.ndim != 4 or uv.shape[0] != len(cams) or uv.shape[2:] != (2, 2):
        raise MocapValueError(f"wand trial {wand.name!r}: observations must be (C={len(cams)}, T, 2 markers, 2), "
                              f"got {uv.shape}")
    n_usable = int(usable_frames(uv).sum())
    if n_usable < min_frames:
        raise MocapValueError(f"wand trial {wand.name!r}: only {n_usable} frames where two or more cameras see "
                              f"both tool markers, at least {min_frames} needed")
    lengths, X = _marker_lengths(cams, uv)
    ok = usable_frames(uv) & np.isfinite(lengths)
    L_med = float(np.median(lengths[ok]))
    if wand.distance_m is not None:
        off = wand.distance_m / L_med - 1.0
        if abs(off) > tolerance:
            raise MocapValueError(
                f"wand trial {wand.name!r}: marker distance {wand.distance_m:g} m disagrees with the data by "
                f"{off * 100:+.1f} % (the cube-calibrated cameras measure {L_med:.4g} m); correct it or leave it "
                "out to estimate it")
    # Gross mislabels: drop observations far off the initial fit and frames of implausible length.
    err = cams.triangulate(uv).camera_residual_px                         # (C, T, 2)
    e = err[np.isfinite(err)]
    limit = max(25.0, 10.0 * float(np.median(e))) if e.size else np.inf
    uv[err > limit] = np.nan
    ok &= np.abs(lengths / L_med - 1.0) < 0.25
    ok &= usable_frames(uv)
    return {"uv": uv, "X": X, "ok": ok, "lengths": lengths, "L_med": L_med, "n_usable": n_usable,
            "usable": usable_frames(np.array(wand.uv_px, dtype=float))}


def _select(preps, wands, max_frames):
    """Pool the candidate frames of every trial and pick ``max_frames`` well-spread ones."""
    feats, owner, frame = [], [], []
    for w, prep in enumerate(preps):
        idx = np.nonzero(prep["ok"])[0]
        feats.append(prep["X"][idx].reshape(len(idx), 6))
        owner.append(np.full(len(idx), w))
        frame.append(idx)
    feats, owner, frame = np.concatenate(feats), np.concatenate(owner), np.concatenate(frame)
    pick = spread_frames(feats, max_frames)
    owner, frame = owner[pick], frame[pick]
    X = np.stack([preps[w]["X"][f] for w, f in zip(owner, frame)])              # (F, 2, 3)
    uv = np.stack([preps[w]["uv"][:, f] for w, f in zip(owner, frame)], axis=1)  # (C, F, 2, 2)
    d0 = X[:, 1] - X[:, 0]
    d0 /= np.linalg.norm(d0, axis=1, keepdims=True)
    free = [w for w, wand in enumerate(wands) if wand.distance_m is None]
    len_index = np.array([free.index(w) if w in free else -1 for w in owner])
    len_fixed = np.array([wands[w].distance_m or 0.0 for w in owner], dtype=float)
    return {"mid": X.mean(axis=1), "d0": d0, "uv": uv, "len_index": len_index, "len_fixed": len_fixed,
            "n_len": len(free), "len0": np.array([preps[w]["L_med"] for w in free]), "owner": owner,
            "free": free}


def _camera_rms(cam_idx, res, C, keep=None):
    """Per-camera sqrt(mean(du² + dv²)) of residual pairs res (n, 2)."""
    sq = np.sum(res**2, axis=1)
    if keep is not None:
        sq = np.where(keep, sq, np.nan)
    out = np.full(C, np.nan)
    for c in range(C):
        s = sq[(cam_idx == c) & np.isfinite(sq)]
        if s.size:
            out[c] = np.sqrt(s.mean())
    return out


def predicted_length_sd(cams: CameraSet, X, uv_px, sigma_px: float) -> float:
    """SD of the marker distance that pixel noise alone gives (first-order propagation).

    Parameters
    ----------
    cams : CameraSet
    X : ndarray, shape (T, 2, 3)
        Triangulated markers.
    uv_px : ndarray, shape (C, T, 2, 2)
        Their observations (which cameras see what).
    sigma_px : float
        Per-axis pixel noise.

    Returns
    -------
    float
        RMS over frames of ``sqrt(dᵀ (Σ1 + Σ2) d)``, Σ = σ² (Σ_c J_cᵀ J_c)⁻¹.
    """
    ok = np.isfinite(X).all(axis=(-1, -2)) & (np.isfinite(uv_px).all(axis=-1).sum(axis=0) >= 2).all(axis=-1)
    X, uv = X[ok], uv_px[:, ok]
    seen = np.isfinite(uv).all(axis=-1)                                      # (C, T, 2)
    h = 1e-6
    J = np.stack([(cams.project(X + h * e) - cams.project(X - h * e)) / (2 * h) for e in np.eye(3)], axis=-1)
    J = np.where(seen[..., None, None], J, 0.0)                              # (C, T, 2, 2, 3)
    A = np.einsum("ctmki,ctmkj->tmij", J, J)
    cov = sigma_px**2 * np.linalg.inv(A)                                     # (T, 2, 3, 3)
    d = X[:, 1] - X[:, 0]
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    var = np.einsum("ti,tij,tj->t", d, cov[:, 0] + cov[:, 1], d)
    return float(np.sqrt(np.mean(var)))


# ------------------------------------------------------------------ entry point

def bundle_adjust(cameras: CameraSet, object_points, object_uv, wands, *, model: str = "dlt",
                  parametrization: str = "free", distortion_terms=("k1",), loss: str = "soft_l1",
                  max_frames: int = 400, min_frames: int = MIN_WAND_FRAMES,
                  distance_tolerance: float = DISTANCE_TOLERANCE, leave_one_out: bool = False,
                  object_frames=None, keep_cube_if_inconsistent: bool = True,
                  distortion_test: bool = True) -> BundleResult:
    """Refine every camera from the calibration object and the tool markers of wand trials.

    Parameters
    ----------
    cameras : CameraSet
        Initial cameras (the cube-only DLT calibration), C cameras.
    object_points : array_like, shape (M, 3)
        Control points, metres (fix the lab frame and the scale).
    object_uv : array_like, shape (C, M, 2)
        Their pixels; NaN where unseen.
    wands : sequence of Wand
        Observations in the order of ``cameras.names``.
    model : {"dlt", "brown"}
    parametrization : {"free", "physical"}
        DLT model only: the 11 free parameters (default: measured a little more accurate)
        or a zero-skew pinhole (10 parameters).
    distortion_terms : sequence of str
        Brown model: the coefficients estimated, from ``k1, k2, p1, p2, k3`` (the others
        stay at their initial value, 0 from a DLT).
    loss : str
        :func:`scipy.optimize.least_squares` loss (``soft_l1``, ``huber``, ``cauchy``, ``linear``).
    max_frames : int
        Wand frames in the adjustment (pooled over trials, spread by farthest-point sampling).
    min_frames : int
        A trial with fewer frames where two cameras see both markers is refused.
    distance_tolerance : float
        A given marker distance more than this share off the cube-scaled data is refused.
    leave_one_out : bool
        Also rebuild each control point with cameras adjusted without it (one warm-started
        refit per point).
    object_frames : array_like of int, shape (C, M), optional
        Digitised frames averaged into each ``object_uv`` entry (a static cube clicked in
        several frames): its residual is weighted by ``sqrt(n)``, its noise being
        ``sigma / sqrt(n)``. Default: one frame each.
    keep_cube_if_inconsistent : bool
        ``model="dlt"`` only: when the refined cameras' control-point residuals fail the
        chi-square check of :func:`cube_consistency` (p < ``CUBE_CHECK_P``: the
        11-parameter model cannot fit the cube at the image edges and the wand in the
        middle at once), return the initial cameras, with a :class:`MocapWarning` that
        says to use ``model="brown"``; ``extra["rejected"]`` holds the reason.
    distortion_test : bool
        ``model="brown"`` only: test each estimated distortion term
        (:func:`distortion_significance`); terms the data do not determine (joint Wald
        test p >= :data:`DISTORTION_P`) are left out and the adjustment redone without them. ``extra["distortion_test"]`` reports the test, and
        ``extra["distortion_terms"]`` the terms kept.

    Returns
    -------
    BundleResult

    Raises
    ------
    MocapValueError
        Naming the trial: wrong shape, too few frames, a disagreeing distance.
    """
    if model not in ("dlt", "brown"):
        raise MocapValueError(f"unknown camera model {model!r}; expected 'dlt' or 'brown'")
    if parametrization not in ("physical", "free"):
        raise MocapValueError(f"unknown parametrization {parametrization!r}; expected 'physical' or 'free'")
    if not wands:
        raise MocapValueError("bundle adjustment needs at least one wand trial")
    if int(max_frames) != max_frames or max_frames < 20:
        raise MocapValueError(f"wand frames: expected an integer of at least 20, got {max_frames}")
    terms = tuple(distortion_terms) if model == "brown" else ()
    bad = [t for t in terms if t not in DISTORTION_NAMES]
    if bad or len(set(terms)) != len(terms):
        raise MocapValueError(f"distortion terms {list(terms)}: expected distinct names from "
                              f"{', '.join(DISTORTION_NAMES)}")
    Xo = np.asarray(object_points, dtype=float)
    uvo = np.asarray(object_uv, dtype=float)
    preps = [_prepare_wand(cameras, w, min_frames=min_frames, tolerance=distance_tolerance) for w in wands]
    frames = _select(preps, wands, max_frames)
    parametrization = "physical" if model == "brown" else parametrization
    if object_frames is not None:
        object_frames = np.asarray(object_frames, dtype=float)
        if object_frames.shape != uvo.shape[:2] or not np.all(object_frames[np.isfinite(uvo).all(axis=-1)] >= 1):
            raise MocapValueError(f"object_frames: expected counts >= 1 of shape {uvo.shape[:2]}, got "
                                  f"{object_frames.shape}")
    prob = _Problem(cameras, model, parametrization, terms, Xo, uvo, frames, object_frames)
    p0 = prob.x0()
    r0 = prob.residuals(p0)
    sol = _solve(prob, p0, loss=loss, f_scale=max(3.0 * _sigma(r0), 0.5))
    sigma = _sigma(sol.fun, p0.size)
    if loss != "linear" and 3.0 * sigma < 0.5 * max(3.0 * _sigma(r0), 0.5):
        sol = _solve(prob, sol.x, loss=loss, f_scale=max(3.0 * sigma, 0.1))
        sigma = _sigma(sol.fun, p0.size)
    test = None
    if model == "brown" and terms and distortion_test:
        test = distortion_significance(prob, sol, sigma)
        kept = tuple(t for t in terms if test["terms"][t]["kept"])
        if kept != terms:
            out = bundle_adjust(cameras, object_points, object_uv, wands, model=model,
                                parametrization=parametrization, distortion_terms=kept, loss=loss,
                                max_frames=max_frames, min_frames=min_frames, distance_tolerance=distance_tolerance,
                                leave_one_out=leave_one_out, object_frames=object_frames,
                                keep_cube_if_inconsistent=keep_cube_if_inconsistent, distortion_test=False)
            out.extra["distortion_test"] = test
            return out
    refined = prob.cameras(sol.x)
    result = _report(prob, p0, sol, sigma, cameras, refined, preps, frames, wands, model, parametrization, loss)
    result.extra["distortion_terms"] = list(terms)
    if test is not None:
        result.extra["distortion_test"] = test
    check = result.extra["cube_check"] = cube_consistency(prob, sol, sigma)
    if model == "dlt" and keep_cube_if_inconsistent and check["p_value"] < CUBE_CHECK_P:
        return _keep_initial(result, Xo, uvo, check)
    rec = refined.triangulate(uvo[:, :, None]).points_m[:, 0] - Xo
    result.extra["reconstruction_error_m"] = rec
    if leave_one_out:
        result.extra["leave_one_out_error_m"] = _leave_one_out(prob, sol.x, Xo, uvo, loss=loss,
                                                               f_scale=max(3.0 * sigma, 0.1))
    return result


def _keep_initial(result: BundleResult, object_points, object_uv, check) -> BundleResult:
    """The result with the initial cameras and their figures, warning why the refinement was dropped."""
    why = (f"the 11-parameter DLT cannot fit the control points and the wand together (chi-square "
           f"{check['chi2']:.0f} for {check['dof']:.0f} degrees of freedom at the wand's {result.sigma_px:.2f} px noise, "
           f"p = {check['p_value']:.1g}): the lenses look distorted; kept the cube-only DLT calibration, "
           "use --model brown to fit the distortion")
    warnings.warn(why, MocapWarning, stacklevel=3)
    init = result.initial
    wands = tuple(replace(w, length_sd_after_m=w.length_sd_before_m) for w in result.wands)
    extra = dict(result.extra, rejected=why)
    extra["reconstruction_error_m"] = init.triangulate(object_uv[:, :, None]).points_m[:, 0] - object_points
    return replace(result, cameras=init, cube_rms_after_px=result.cube_rms_before_px,
                   wand_rms_after_px=result.wand_rms_before_px, wands=wands, extra=extra)


def cube_consistency(prob, sol, sigma) -> dict:
    """Do the refined cameras explain the control points at the pixel noise the wand shows?

    Under a camera model that fits, the weighted control-point residuals ``r`` (``n`` pixel
    components) follow ``sigma² χ²(n - h)``, ``h`` the trace of the hat matrix over those
    rows (the share of the fit they absorb: the lab frame and what the wand leaves to the
    cube). ``sigma`` comes from the thousands of wand observations. A lens the model cannot
    represent makes the cube (at the image edges) and the wand (in the middle) disagree,
    and the statistic far exceeds its degrees of freedom.

    Returns
    -------
    dict
        ``chi2``, ``dof``, ``p_value`` (upper tail) and ``n`` (residual components).
    """
    from scipy import sparse
    from scipy.stats import chi2

    from scipy.sparse.linalg import splu

    n = prob.n_cube_residuals()
    J = sparse.csr_matrix(sol.jac)
    Jc = J[:n].toarray()
    try:
        # Sparse LU: the normal matrix is an arrowhead (cameras | 5 x 5 block per wand frame).
        h = float(np.sum(Jc.T * splu((J.T @ J).tocsc()).solve(Jc.T)))
    except RuntimeError:                                  # singular: the cube's share is undefined
        h = float("nan")
    r = sol.fun[:n]
    stat = float(np.sum(r**2) / sigma**2) if sigma > 0 else float("inf")
    dof = n - h
    p = float(chi2.sf(stat, dof)) if np.isfinite(dof) and dof > 0 else float("nan")
    return {"chi2": stat, "dof": float(dof), "p_value": p, "n": int(n)}


def distortion_significance(prob, sol, sigma, *, p_threshold: float = DISTORTION_P) -> dict:
    """Are the estimated distortion terms determined by the data? (Wald test per term.)

    The covariance of the camera parameters is the Gauss-Newton one at the solution,
    ``sigma² (JᵀJ)⁻¹`` (the lab frame fixed by the cube), with ``sigma`` the robust pixel
    noise of the residuals. For each term, its estimates ``e`` in the C cameras and their
    C × C covariance ``S`` give ``W = eᵀ S⁻¹ e``, which follows ``χ²(C)`` if the lenses have
    no such term. The term is kept when the upper-tail probability is below
    ``p_threshold``. Without distortion in the data an estimate is noise; fitted anyway, it
    trades against the corners at the image edges and misplaces the lab frame.

    Returns
    -------
    dict
        ``p_threshold``, ``dropped`` (names) and ``terms``: per name ``estimate``, ``se`` and
        ``z`` (= estimate / se, one per camera, in camera order), ``chi2``, ``dof``,
        ``p_value`` and ``kept``.
    """
    cam, _, _ = prob.split(sol.x)
    C = prob.C
    columns = [c * prob.nc + 10 + k for k in range(len(prob.terms)) for c in range(C)]
    return wald_term_tests(sol.jac, sigma, columns, cam[:, 10:10 + len(prob.terms)], prob.terms,
                           p_threshold=p_threshold)


def wald_term_tests(jac, sigma, columns, estimates, names, *, p_threshold: float) -> dict:
    """Joint Wald test of each lens term over the cameras (:func:`distortion_significance`).

    Parameters
    ----------
    jac : sparse or ndarray, shape (n_residuals, n_parameters)
        The adjustment's Jacobian at the solution.
    sigma : float
        Robust pixel noise (the covariance is ``sigma² (JᵀJ)⁻¹``).
    columns : sequence of int, length K C
        The Jacobian columns of the tested terms, term-major (term 1 in cameras 1..C, ...).
    estimates : ndarray, shape (C, K)
        The terms' estimates per camera, in the order of ``names``.
    names : sequence of str, length K
    p_threshold : float

    Returns
    -------
    dict
        ``p_threshold``, ``dropped`` and ``terms``, as :func:`distortion_significance`.
    """
    from scipy import sparse
    from scipy.sparse.linalg import splu
    from scipy.stats import chi2 as chi2_dist

    J = sparse.csr_matrix(jac)
    C = estimates.shape[0]
    E = np.zeros((J.shape[1], len(columns)))
    E[columns, np.arange(len(columns))] = 1.0
    try:
        cov = sigma**2 * splu((J.T @ J).tocsc()).solve(E)[columns]    # (K C, K C)
    except RuntimeError:                                  # singular: nothing can be said, keep the terms
        cov = np.full((len(columns), len(columns)), np.nan)
    out = {}
    for k, t in enumerate(names):
        est = estimates[:, k]
        S = cov[k * C:(k + 1) * C, k * C:(k + 1) * C]
        se = np.sqrt(np.maximum(np.diag(S), 0.0))
        with np.errstate(divide="ignore", invalid="ignore"):
            z = est / se
        try:
            W = float(est @ np.linalg.solve(0.5 * (S + S.T), est))
        except np.linalg.LinAlgError:
            W = float("nan")
        p = float(chi2_dist.sf(W, C)) if np.isfinite(W) else float("nan")
        kept = bool(not np.isfinite(p) or p < p_threshold)
        out[t] = {"estimate": [float(v) for v in est], "se": [_num(v) for v in se], "z": [_num(v) for v in z],
                  "chi2": _num(W), "dof": C, "p_value": _num(p), "kept": kept}
    return {"p_threshold": float(p_threshold), "dropped": [t for t in names if not out[t]["kept"]], "terms": out}


def _leave_one_out(prob, x, object_points, object_uv, *, loss, f_scale, max_nfev=6):
    """Each control point rebuilt by cameras adjusted without it (warm start from ``x``), (M, 3) error."""
    M = len(object_points)
    err = np.full((M, 3), np.nan)
    for j in range(M):
        prob.cube_weight = prob.cube_base_weight * (prob.cube_pt != j)
        sol = _solve(prob, x, loss=loss, f_scale=f_scale, max_nfev=max_nfev)
        X = prob.cameras(sol.x).triangulate(object_uv[:, j:j + 1]).points_m[0]
        err[j] = X - object_points[j]
    prob.cube_weight = prob.cube_base_weight.copy()
    return err


def _report(prob, p0, sol, sigma, initial, refined, preps, frames, wands, model, parametrization, loss):
    C, n1 = prob.C, len(prob.cube_cam)
    r_before, r_after = prob.residuals(p0).reshape(-1, 2), sol.fun.reshape(-1, 2)
    inlier = np.linalg.norm(r_after[n1:], axis=1) < 5.0 * sigma
    reports = []
    _, lens, _ = prob.split(sol.x)
    for w, (wand, prep) in enumerate(zip(wands, preps)):
        uv_all = np.array(wand.uv_px, dtype=float)
        usable = prep["usable"]
        before = prep["lengths"][usable]
        after, X = _marker_lengths(refined, uv_all[:, usable])
        est = wand.distance_m is None
        L = float(lens[frames["free"].index(w)]) if est else float(wand.distance_m)
        reports.append(WandReport(
            name=wand.name, distance_m=L, distance_estimated=est, initial_distance_m=prep["L_med"],
            n_frames_usable=prep["n_usable"], n_frames_used=int(np.sum(frames["owner"] == w)),
            length_sd_before_m=_robust_sd(before), length_sd_after_m=_robust_sd(after),
            length_sd_predicted_m=predicted_length_sd(refined, X, uv_all[:, usable], sigma)))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        return BundleResult(
            cameras=refined, initial=initial, model=model, parametrization=parametrization,
            cube_rms_before_px=_camera_rms(prob.cube_cam, r_before[:n1], C),
            cube_rms_after_px=_camera_rms(prob.cube_cam, r_after[:n1], C),
            wand_rms_before_px=_camera_rms(prob.w_cam, r_before[n1:], C),
            wand_rms_after_px=_camera_rms(prob.w_cam, r_after[n1:], C, keep=inlier),
            sigma_px=sigma, n_outliers=int(np.sum(~inlier)), wands=tuple(reports), cost=float(sol.cost),
            nfev=int(sol.nfev), status=int(sol.status), extra={"loss": loss, "n_frames": prob.F,
                                                               "n_observations": int(len(prob.w_cam))})


# ------------------------------------------------------------------ calibration.json

def _rms3(err) -> float | None:
    err = err[np.all(np.isfinite(err), axis=1)]
    return float(np.sqrt(np.mean(np.sum(err**2, axis=1)))) if len(err) else None


def wand_calibration_dict(result: BundleResult, cube, object_points, object_uv, *,
                          object_file: str = "object.csv") -> dict:
    """The ``calibration.json`` body of a wand-refined calibration.

    Parameters
    ----------
    result : BundleResult
    cube : CalibrationResult
        The cube-only calibration the adjustment started from (its figures are kept
        under ``cube_only``).
    object_points : array_like, shape (M, 3)
    object_uv : array_like, shape (C, M, 2)
    object_file : str

    Returns
    -------
    dict
        Per camera ``model``, the parameters, ``rms_px`` / ``residuals_px`` of the control
        points, ``wand_rms_px`` (and the values before); top level ``model``,
        ``reconstruction_rms_m``, ``leave_one_out_rms_m``, ``wand`` and ``cube_only``.
    """
    X = np.asarray(object_points, dtype=float)
    uv = np.asarray(object_uv, dtype=float)
    cams = result.cameras
    res = uv - cams.project(X)                                                  # (C, M, 2)
    infos = []
    for c, name in enumerate(cams.names):
        seen = np.isfinite(res[c]).all(axis=1)
        geo = decompose_geometry(cams, c)
        infos.append({
            "model": cams.models[c],
            "rms_px": float(np.sqrt(np.mean(np.sum(res[c][seen] ** 2, axis=1)))),
            "n_points": int(seen.sum()),
            "center_m": [float(v) for v in cams.centers()[c]],
            "residuals_px": {m: [float(r[0]), float(r[1])] for m, r, s in zip(cube.marker_names, res[c], seen) if s},
            "intrinsics": geo,
            "cube_only_rms_px": float(cube.cameras.info[c].get("rms_px", np.nan)),
            "wand_rms_px": _num(result.wand_rms_after_px[c]),
            "wand_rms_before_px": _num(result.wand_rms_before_px[c]),
        })
    refined = CameraSet(cams.names, cams.dlt, tuple(infos), cams.lenses)
    rec = result.extra["reconstruction_error_m"]
    loo = result.extra.get("leave_one_out_error_m")
    rejected = result.extra.get("rejected")
    extra = {
        "object": object_file,
        "model": result.model,
        "method": "cube-only DLT (wand refinement rejected)" if rejected else "wand bundle adjustment",
        "reconstruction_rms_m": _rms3(rec),
        "leave_one_out_rms_m": cube.leave_one_out_rms_m if rejected else (None if loo is None else _rms3(loo)),
        "reconstruction_error_m": {m: (None if not np.all(np.isfinite(e)) else [float(v) for v in e])
                                   for m, e in zip(cube.marker_names, rec)},
        "wand": {
            "parametrization": result.parametrization,
            "distortion_terms": result.extra.get("distortion_terms", []),
            "distortion_test": result.extra.get("distortion_test"),
            "loss": result.extra["loss"],
            "n_frames": result.extra["n_frames"],
            "n_observations": result.extra["n_observations"],
            "sigma_px": result.sigma_px,
            "n_outliers": result.n_outliers,
            "cube_check": {k: (_num(v) if isinstance(v, float) else v)
                           for k, v in result.extra.get("cube_check", {}).items()} or None,
            "rejected": rejected,
            "trials": [w.to_dict() for w in result.wands],
        },
        "cube_only": {
            "method": cube.method,
            "reconstruction_rms_m": cube.reconstruction_rms_m,
            "leave_one_out_rms_m": cube.leave_one_out_rms_m,
        },
    }
    return refined.to_dict(**extra)


def _num(x):
    return None if not np.isfinite(x) else float(x)


def decompose_geometry(cams: CameraSet, c: int) -> dict:
    """Focal lengths, principal point, skew and rotation of camera c (its lens, else the DLT's decomposition)."""
    from mocap.camera.dlt import decompose_dlt

    lens = cams.lenses[c]
    if lens is None:
        geo = decompose_dlt(cams.dlt[c]).to_dict()
        return {k: v for k, v in geo.items() if k != "center_m"}
    K = lens.K
    return {"focal_px": [float(K[0, 0]), float(K[1, 1])], "principal_point_px": [float(K[0, 2]), float(K[1, 2])],
            "skew_px": 0.0, "rotation": lens.R.tolist()}
