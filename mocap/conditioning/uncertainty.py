"""Uncertainty through the conditioning chain: low-pass and central differences are linear.

A zero-phase Butterworth (``sosfiltfilt``) followed by a central difference is one linear,
time-invariant operator ``y = h * x`` away from segment edges. With independent errors of
covariance ``Σ_t`` per sample (what triangulation and gap filling give), the output
covariance is

    Cov(y_t) = Σ_j h_j² Σ_{t-j}

a convolution of the per-sample covariances with the *squared* composite impulse response.
The composite kernel (filter then difference) carries the correlation the filter puts
between neighbouring samples into the derivatives: differencing the filtered signal is
not differencing independent samples. The kernels are computed once, by filtering and
differencing a unit impulse (docs/uncertainty.md).

Edge approximation: near a segment edge ``sosfiltfilt`` pads the segment with its odd
extension ``2 x_0 - x_k``, so the true operator differs from the interior kernel within
about one kernel half-width of the edge; there the interior kernel is used with the
covariance of the nearest valid sample carried outward (it underestimates the edge
variance, which odd padding inflates).
"""

from __future__ import annotations

import numpy as np

from mocap.core.errors import MocapValueError

from ._common import check_rate
from .derivatives import central_differences

#: Kernels are cut where every |h_j| is below this fraction of the peak (h_j² below 1e-12).
KERNEL_TOL = 1e-6

#: Names of the composite kernels, in derivative order.
KERNEL_NAMES = ("position", "velocity", "acceleration", "jerk")


def composite_kernels(*, rate_hz, sos=None, max_half_width: int = 2000) -> dict:
    """Impulse responses of ``difference ∘ filtfilt`` for position, velocity, acceleration, jerk.

    Parameters
    ----------
    rate_hz : float
        Sampling rate (Hz).
    sos : array_like, shape (n_sections, 6), optional
        The low-pass (:func:`~mocap.conditioning.butterworth_sos`); None = no filter.
    max_half_width : int
        Length of the impulse experiment on each side (samples); the kernels are then
        trimmed to where they are non-negligible (:data:`KERNEL_TOL`).

    Returns
    -------
    dict of str -> ndarray, shape (2H + 1,)
        Centred kernels (units 1, 1/s, 1/s², 1/s³), all of the same odd length.
    """
    from scipy import signal

    rate = check_rate(rate_hz)
    H = int(max_half_width)
    if H < 3:
        raise MocapValueError(f"max_half_width must be >= 3 samples, got {max_half_width!r}")
    impulse = np.zeros(2 * H + 1)
    impulse[H] = 1.0
    h = impulse if sos is None else signal.sosfiltfilt(np.atleast_2d(sos), impulse, padtype=None)
    v, a, j = central_differences(h, rate_hz=rate)
    kernels = dict(zip(KERNEL_NAMES, (h, v, a, j)))
    kernels = {k: np.nan_to_num(x) for k, x in kernels.items()}
    keep = np.zeros(2 * H + 1, dtype=bool)
    for x in kernels.values():
        keep |= np.abs(x) > KERNEL_TOL * np.abs(x).max()
    half = int(np.max(np.abs(np.flatnonzero(keep) - H)))
    return {k: x[H - half:H + half + 1] for k, x in kernels.items()}


def _carry_nearest(cov, valid):
    """Replace the covariance of invalid samples by the nearest valid one's (per marker)."""
    T = valid.shape[0]
    t = np.arange(T)[:, None]
    fwd = np.maximum.accumulate(np.where(valid, t, -1), axis=0)
    bwd = np.minimum.accumulate(np.where(valid, t, T)[::-1], axis=0)[::-1]
    nearest = np.where((fwd >= 0) & ((bwd >= T) | (t - fwd <= bwd - t)), fwd, bwd)
    nearest = np.clip(nearest, 0, T - 1)
    return cov[nearest, np.arange(valid.shape[1])[None, :]]


def carry_nearest(covariance) -> np.ndarray:
    """Covariance (T, M, 3, 3) with every non-finite sample replaced by its marker's nearest finite one.

    For errors that vary slowly along the trajectory (the calibration's), so that filled
    samples get the value of their neighbours. All-NaN markers stay NaN.
    """
    cov = np.asarray(covariance, dtype=float)
    valid = np.isfinite(cov).all(axis=(-1, -2))
    return _carry_nearest(cov, valid) if valid.any() else cov.copy()


def propagate_covariance(covariance, kernels, *, defined=None) -> dict:
    """Per-sample covariance after the linear operators whose impulse responses are ``kernels``.

    Parameters
    ----------
    covariance : array_like, shape (T, M, 3, 3)
        Covariance of each input sample (m²), independent between samples; NaN = missing.
    kernels : dict of str -> ndarray, shape (L,)
        Centred impulse responses (e.g. :func:`composite_kernels`).
    defined : dict of str -> ndarray of bool, shape (T, M), optional
        Where each output exists (e.g. finite derivative); NaN elsewhere. Default: where
        the input covariance is finite.

    Returns
    -------
    dict of str -> ndarray, shape (T, M, 3, 3)
        ``Cov(y_t) = Σ_j h_j² Cov(x_{t-j})``, per kernel (units of the kernel squared × m²).
    """
    cov = np.asarray(covariance, dtype=float)
    if cov.ndim != 4 or cov.shape[2:] != (3, 3):
        raise MocapValueError(f"covariance must have shape (T, M, 3, 3), got {cov.shape}")
    T, M = cov.shape[:2]
    valid = np.isfinite(cov).all(axis=(-1, -2))
    if not valid.any():
        return {k: np.full(cov.shape, np.nan) for k in kernels}
    iu, ju = np.triu_indices(3)
    upper = _carry_nearest(cov, valid)[:, :, iu, ju].reshape(T, M * 6)     # symmetric: 6 of 9 entries
    squared = {name: np.asarray(h, dtype=float) ** 2 for name, h in kernels.items()}
    out = {}
    diagonal = iu == ju
    for name, res in _convolve_columns(upper, squared).items():
        res = res.reshape(T, M, 6)
        # the exact sums of non-negative terms are >= 0; the FFT's rounding (~1e-16 of the
        # largest) can dip below 0 where the variance is zero or tiny next to it
        res[..., diagonal] = np.maximum(res[..., diagonal], 0.0)
        full = np.empty((T, M, 3, 3))
        full[:, :, iu, ju] = res
        full[:, :, ju, iu] = res
        ok = np.asarray(defined[name], dtype=bool) if defined and name in defined else valid
        full[~ok] = np.nan
        out[name] = full
    return out


def _convolve_columns(x, kernels) -> dict:
    """``y_t = Σ_j g_j x_{t-j}`` along axis 0 for each centred odd-length kernel g, by FFT.

    The ends are extended with their first / last row (as ``mode="nearest"``), then one
    forward transform of x serves every kernel. Exact up to rounding: the error is about
    1e-16 of the largest |x| · Σ|g| (a direct sum of 250-sample kernels over 60,000 frames
    costs 30 times more).
    """
    from scipy import fft

    x = np.asarray(x, dtype=float)
    if not kernels:
        return {}
    T = x.shape[0]
    H = max((len(g) - 1) // 2 for g in kernels.values())
    padded = np.concatenate([np.repeat(x[:1], H, axis=0), x, np.repeat(x[-1:], H, axis=0)])
    n = fft.next_fast_len(T + 4 * H, real=True)
    spectrum = fft.rfft(padded, n, axis=0)
    out = {}
    for name, g in kernels.items():
        h = (len(g) - 1) // 2
        if 2 * h + 1 != len(g):
            raise MocapValueError(f"kernel {name!r} must have an odd length (centred), got {len(g)}")
        full = fft.irfft(spectrum * fft.rfft(g, n)[:, None], n, axis=0)
        out[name] = full[H + h:H + h + T]        # y_t sits at t + H (padding) + h (kernel centre)
    return out


def sd_from_covariance(covariance) -> np.ndarray:
    """Per-axis standard deviations ``sqrt(diag)``: (..., 3, 3) -> (..., 3)."""
    c = np.asarray(covariance, dtype=float)
    d = np.diagonal(c, axis1=-2, axis2=-1)
    with np.errstate(invalid="ignore"):
        return np.sqrt(np.where(d >= 0, d, np.nan))


# --------------------------------------------------------------------------------------
# exact rows at segment ends and around filled gaps
# --------------------------------------------------------------------------------------
def segment_operators(length, *, rate_hz, sos=None) -> dict:
    """The exact linear maps of one segment: ``y = A x`` for position, velocity, acceleration, jerk.

    The unit impulses ``np.eye(length)`` go through the very call the low-pass makes on a
    segment (``sosfiltfilt`` with odd padding of :func:`~mocap.conditioning.filtfilt_padlen`
    samples) and then through :func:`~mocap.conditioning.central_differences`, so the odd
    extension at both ends and the one-sided loss of the differences are in the rows.

    Parameters
    ----------
    length : int
        Segment length L (samples).
    rate_hz : float
        Sampling rate (Hz).
    sos : array_like, shape (n_sections, 6), optional
        The low-pass; None = no filter (as also for a segment of at most ``padlen``
        samples, which the low-pass keeps unfiltered or drops).

    Returns
    -------
    dict of str -> ndarray, shape (L, L)
        ``A[t, i]`` = response at sample t to a unit impulse at sample i (units 1, 1/s,
        1/s², 1/s³); NaN rows where a derivative is undefined (its stencil leaves the segment).
    """
    from scipy import signal

    from .filters import filtfilt_padlen

    L = int(length)
    eye = np.eye(L)
    if sos is not None and L > filtfilt_padlen(sos):
        sos = np.atleast_2d(sos)
        F = signal.sosfiltfilt(sos, eye, axis=0, padtype="odd", padlen=filtfilt_padlen(sos))
    else:
        F = eye
    v, a, j = central_differences(F, rate_hz=rate_hz)
    return dict(zip(KERNEL_NAMES, (F, v, a, j)))


def _runs(mask):
    """Start and stop (exclusive) of the runs of True in a 1-D boolean array."""
    d = np.diff(np.concatenate(([0], mask.astype(np.int8), [0])))
    return np.flatnonzero(d == 1), np.flatnonzero(d == -1)


def _merge(intervals):
    """Union of half-open integer intervals, as a sorted list of disjoint ones."""
    out = []
    for a, b in sorted(intervals):
        if out and a <= out[-1][1]:
            out[-1][1] = max(out[-1][1], b)
        else:
            out.append([a, b])
    return out


def propagate_covariance_exact(covariance, kernels, *, rate_hz, sos=None, segments=None, fill=None,
                               fill_model_cov=None, defined=None) -> dict:
    """:func:`propagate_covariance` with the exact operator where the interior kernel is not it.

    The low-pass and the differences are linear in the samples, ends included, and the fill
    is linear in the measured samples it uses. So every output is ``y_t = Σ_i G_ti m_i``
    over the *measured* samples m, with ``G = D ∘ filtfilt ∘ W`` (W: identity on measured
    samples, the fill's hat rows on filled ones), and ``Cov(y_t) = Σ_i G_ti² Σ_i`` (+ the
    fill's model error, ``Σ_f A_tf² Q_f``). Away from segment ends and from filled samples
    ``G_t`` is the interior kernel and the FFT convolution of :func:`propagate_covariance`
    is exact; within a kernel half-width H of a segment end or of a filled sample, the
    actual rows are used instead, in local blocks:

    * **Segment ends**: rows from :func:`segment_operators` of a block of 4H samples (for
      the first and the last H rows of a longer segment the odd padding and the filter's
      start-up reach no further than that), or of the whole segment when it is shorter.
    * **Filled gaps**: the rows ``A_t`` (kernel or edge rows) times W, so that the filled
      samples' covariance with each other and with their measured neighbours is carried.

    Parameters
    ----------
    covariance : array_like, shape (T, M, 3, 3)
        Covariance of each measured sample (m²), independent between samples; at filled
        samples the fill's prediction covariance (used only where the exact rows replace
        it); NaN = missing.
    kernels : dict of str -> ndarray, shape (2H + 1,)
        The interior kernels, :func:`composite_kernels` (names among :data:`KERNEL_NAMES`).
    rate_hz : float
        Sampling rate (Hz).
    sos : array_like, shape (n_sections, 6), optional
        The low-pass the kernels were made with; None = no filter.
    segments : array_like of bool, shape (T, M), optional
        Where the low-pass's input is finite (measured or filled): its segments are the runs.
        Default: where the covariance is finite.
    fill : FillWeights, optional
        The fill's weights (:func:`~mocap.conditioning.fill_gaps_with_weights`).
    fill_model_cov : array_like, shape (F, 3, 3), optional
        The fill's own model error per filled sample (m²), independent between samples.
    defined : dict of str -> ndarray of bool, shape (T, M), optional
        As for :func:`propagate_covariance`.

    Returns
    -------
    dict of str -> ndarray, shape (T, M, 3, 3)
    """
    cov = np.asarray(covariance, dtype=float)
    out = propagate_covariance(cov, kernels, defined=defined)
    if not out:
        return out
    T, M = cov.shape[:2]
    names = list(kernels)
    H = max((len(np.asarray(kernels[k])) - 1) // 2 for k in names)
    kern = {}
    for k in names:                                     # all centred on H
        h = np.asarray(kernels[k], dtype=float)
        pad = H - (len(h) - 1) // 2
        kern[k] = np.pad(h, pad)
    seg_mask = np.isfinite(cov).all(axis=(-1, -2)) if segments is None else np.asarray(segments, dtype=bool)
    Lb = 4 * H
    ops = {}

    def operators(L):
        if L not in ops:
            full = segment_operators(L, rate_hz=rate_hz, sos=sos)
            ops[L] = {k: full[k] for k in names}
        return ops[L]

    if fill is not None and len(fill.frame):
        f_frame, f_chan = np.asarray(fill.frame), np.asarray(fill.channel)
        f_nb, f_w = np.asarray(fill.neighbour_frames), np.asarray(fill.weights, dtype=float)
        q = None if fill_model_cov is None else np.asarray(fill_model_cov, dtype=float)
    else:
        f_frame = f_chan = np.empty(0, dtype=int)
    base = np.nan_to_num(np.where(np.isfinite(cov).all(axis=(-1, -2))[..., None, None], cov, 0.0))
    for m in range(M):
        on_m = np.flatnonzero(f_chan == m)
        fr_m = f_frame[on_m]
        starts, stops = _runs(seg_mask[:, m])
        for s, e in zip(starts, stops):
            L = int(e - s)
            fidx = on_m[(fr_m >= s) & (fr_m < e)]       # filled samples of this segment (rows of fill)
            Sig = base[s:e, m].reshape(L, 9)            # at filled samples: the prediction covariance
            # 1. rows whose filter row is not the kernel: whole rows (the segment, or its ends)
            if L <= Lb:
                blocks = [(np.arange(L), np.arange(L))]
            else:
                blocks = [(np.arange(H), np.arange(2 * H)), (np.arange(L - H, L), np.arange(L - 2 * H, L))]
            for rows, cols in blocks:
                for name, A in _operator_rows(rows, cols, L, H, Lb, kern, operators).items():
                    _put(out[name], s + rows, m, (A * A) @ Sig[cols])
            if not fidx.size:
                continue
            # 2. rows within H of a filled sample: replace each filled column by its weights on
            # the measured neighbours, Cov += -A_F² Σ̃_F + Σ_N (2 A_N C_N + C_N²) Σ_N with C = A_F W
            ffr = f_frame[fidx] - s
            gs, ge = _runs(np.isin(np.arange(L), ffr))
            for r0, r1 in _merge([(max(0, a - H), min(L, b + H)) for a, b in zip(gs, ge)]):
                here = (ffr >= r0 - H) & (ffr < r1 + H)
                fsel = fidx[here]
                fc = f_frame[fsel] - s
                nb = f_nb[fsel] - s
                ok = (nb >= 0) & (nb < L) & (f_w[fsel] != 0)
                ncol = np.unique(nb[ok])
                W = np.zeros((fsel.size, ncol.size))
                np.add.at(W, (np.broadcast_to(np.arange(fsel.size)[:, None], nb.shape)[ok],
                              np.searchsorted(ncol, nb[ok])), f_w[fsel][ok])
                rows = np.arange(r0, r1)
                cols = np.concatenate([fc, ncol])
                for name, A in _operator_rows(rows, cols, L, H, Lb, kern, operators).items():
                    AF, AN = A[:, :fc.size], A[:, fc.size:]
                    C = AF @ W
                    corr = (2.0 * AN * C + C * C) @ Sig[ncol] - (AF * AF) @ Sig[fc]
                    if q is not None:
                        corr += (AF * AF) @ q[fsel].reshape(-1, 9)
                    tgt = out[name][s + r0:s + r1, m]
                    out[name][s + r0:s + r1, m] = tgt + corr.reshape(-1, 3, 3)
    return out


def _put(target, frames, m, values):
    """``target[frames, m] = values`` (n, 9) where the target is defined (finite)."""
    old = target[frames, m]
    target[frames, m] = np.where(np.isfinite(old), values.reshape(-1, 3, 3), np.nan)


def _operator_rows(rows, cols, L, H, Lb, kern, operators) -> dict:
    """Rows ``rows`` (segment-local) of each operator, over columns ``cols``, in a segment of L samples."""
    if L <= Lb:
        full = operators(L)
        return {k: A[np.ix_(rows, cols)] for k, A in full.items()}
    d = rows[:, None] - cols[None, :] + H
    inside = (d >= 0) & (d <= 2 * H)
    dc = np.clip(d, 0, 2 * H)
    out = {k: np.where(inside, h[dc], 0.0) for k, h in kern.items()}
    head, tail = rows < H, rows >= L - H
    if head.any() or tail.any():
        edge = operators(Lb)
        for k in out:
            if head.any():
                cm = cols < Lb
                out[k][np.ix_(head, cm)] = edge[k][np.ix_(rows[head], cols[cm])]
                out[k][np.ix_(head, ~cm)] = 0.0
            if tail.any():
                cm = cols >= L - Lb
                out[k][np.ix_(tail, cm)] = edge[k][np.ix_(rows[tail] - (L - Lb), cols[cm] - (L - Lb))]
                out[k][np.ix_(tail, ~cm)] = 0.0
    return out


# --------------------------------------------------------------------------------------
# classes of samples, for coverage checks
# --------------------------------------------------------------------------------------
#: Sample classes of :func:`sample_classes`, in order of precedence (a sample takes the first that applies).
SAMPLE_CLASSES = ("filled", "near_fill", "edge", "interior")

#: Samples on each side of a filled sample that count as "near_fill".
NEAR_FILL_SAMPLES = 20

#: Edge zone in units of ``rate / cutoff`` samples (60 samples at 100 Hz and 5 Hz).
EDGE_ZONE_PERIODS = 3.0


def sample_classes(status, *, rate_hz, cutoff_hz, near_fill=NEAR_FILL_SAMPLES,
                   edge_periods=EDGE_ZONE_PERIODS) -> np.ndarray:
    """Class of every sample for per-class coverage: index into :data:`SAMPLE_CLASSES`, -1 = missing.

    Each sample gets the first class that applies: 0 ``filled`` (its status is FILLED);
    1 ``near_fill`` (within ``near_fill`` samples of a filled sample of the same channel);
    2 ``edge`` (within ``edge_periods · rate_hz / cutoff_hz`` samples of the first or last
    sample of its segment, a segment being a run of non-missing samples); 3 ``interior``.

    Parameters
    ----------
    status : array_like of int, shape (T,) or (T, M)
        MEASURED / FILLED / MISSING codes (time along axis 0).
    rate_hz, cutoff_hz : float
        Sampling rate and low-pass cut-off (Hz); ``cutoff_hz=None`` = no filter (edge zone
        of ``edge_periods`` samples).
    near_fill : int
        Half-width of the ``near_fill`` zone (samples).
    edge_periods : float
        Edge zone, in periods of the cut-off.

    Returns
    -------
    ndarray of int8, shape of ``status``

    Notes
    -----
    For a quantity made from several channels (a joint from two markers) take the minimum
    over the channels where all are non-missing: the first class that applies to any.
    """
    from mocap.core.vocabulary import FILLED, MISSING

    s = np.asarray(status)
    flat = s.reshape(s.shape[0], -1)
    T = flat.shape[0]
    rate = check_rate(rate_hz)
    edge = int(np.ceil(edge_periods * (rate / float(cutoff_hz) if cutoff_hz else 1.0) - 1e-9))
    t = np.arange(T)[:, None]

    def distance_to(mask):
        """Samples to the nearest True of each column (T + 1 where none)."""
        big = 2 * T + 1
        last = np.maximum.accumulate(np.where(mask, t, -big), axis=0)
        nxt = np.minimum.accumulate(np.where(mask, t, big)[::-1], axis=0)[::-1]
        return np.minimum(t - last, nxt - t)

    present = flat != MISSING
    filled = flat == FILLED
    # segment ends: present samples whose neighbour (or the trial's end) is missing
    before = np.vstack([np.zeros((1, flat.shape[1]), bool), present[:-1]])
    after = np.vstack([present[1:], np.zeros((1, flat.shape[1]), bool)])
    ends = present & (~before | ~after)
    out = np.full(flat.shape, 3, dtype=np.int8)
    out[distance_to(ends) < edge] = 2
    out[distance_to(filled) <= int(near_fill)] = 1
    out[filled] = 0
    out[~present] = -1
    return out.reshape(s.shape)


def coverage_by_class(value, sd, truth, classes, *, k=1.96) -> dict:
    """Share of samples with ``|value - truth| <= k sd``, per class of :func:`sample_classes`.

    Parameters
    ----------
    value, sd, truth : array_like, same shape (T, ...)
        Estimate, its standard deviation and the truth (same unit); NaN = not counted.
    classes : array_like of int, shape (T, ...) broadcastable to ``value``
        Class indices (:data:`SAMPLE_CLASSES`; -1 = not counted).
    k : float
        Coverage factor (1.96: 95 % for a normal error).

    Returns
    -------
    dict of str -> (int, int)
        ``{class name: (hits, n)}`` for every class in :data:`SAMPLE_CLASSES`.
    """
    v, s, tr = (np.asarray(a, dtype=float) for a in (value, sd, truth))
    c = np.broadcast_to(np.asarray(classes), v.shape)
    ok = np.isfinite(v) & np.isfinite(s) & np.isfinite(tr)
    with np.errstate(invalid="ignore"):
        hit = np.abs(v - tr) <= k * s
    return {name: (int(np.sum(hit & ok & (c == i))), int(np.sum(ok & (c == i))))
            for i, name in enumerate(SAMPLE_CLASSES)}
