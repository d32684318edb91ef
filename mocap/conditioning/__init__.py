"""Signal conditioning of marker trajectories: gap filling, low-pass, derivatives, skill metrics.

The stage sits between triangulation and kinematics::

    markers3d (T, M, 3) --fill_gaps_lagrange--> --lowpass_butterworth--> --central_differences-->
    x, v, a, j (T, M, 3) + status (T, M)

Conventions
-----------
* Time is axis 0. Positions are ``(T, M, 3)`` (frames, markers, xyz) in metres; ``(T,)``
  (one scalar signal) and ``(T, K)`` (K independent scalar signals) are accepted too.
* NaN means missing. For ``(T, M, 3)`` a marker-frame is valid only when all its
  coordinates are finite; its coordinates are missing together.
* Status arrays have the shape of one "channel" per frame: ``(T, M)`` for ``(T, M, 3)``,
  ``(T, K)`` for ``(T, K)``, ``(T,)`` for ``(T,)``; values ``MEASURED``, ``FILLED``,
  ``MISSING`` of :mod:`mocap.core.vocabulary` ``RECONSTRUCTED``; combining statuses takes the worst by ``STATUS_RANK``, :func:`worst_status`.

Every function is pure (no I/O, no printing). Unusable input raises
:class:`mocap.core.errors.MocapValueError`; doubtful input warns with
:class:`mocap.core.errors.MocapWarning`.

Modules: :mod:`~mocap.conditioning.gaps`, :mod:`~mocap.conditioning.filters`,
:mod:`~mocap.conditioning.derivatives`, :mod:`~mocap.conditioning.rigid`,
:mod:`~mocap.conditioning.metrics` (skill metrics). Reference: docs/equations.md §i.
"""

from mocap.core.vocabulary import FILLED, MEASURED, MISSING, RECONSTRUCTED, STATUS_NAMES, worst_status

from ._common import check_rate, find_segments
from .derivatives import central_differences, derivative_status
from .filters import (
    ResidualAnalysis,
    butterworth_sos,
    dual_pass_cutoff,
    filtfilt_padlen,
    lowpass_butterworth,
    winter_residual_cutoff,
)
from .gaps import (
    DEFAULT_FILL_ORDER,
    DEFAULT_FILL_WINDOW_S,
    default_fill_neighbours,
    fill_gaps_lagrange,
    fill_gaps_linear,
    fill_gaps_with_covariance,
    fill_gaps_with_weights,
)
from .rigid import RigidDistance, rigid_distance
from .uncertainty import (
    carry_nearest,
    composite_kernels,
    propagate_covariance,
    propagate_covariance_exact,
    sd_from_covariance,
    segment_operators,
)

__all__ = [
    "MEASURED", "FILLED", "MISSING", "RECONSTRUCTED", "STATUS_NAMES", "worst_status",
    "DEFAULT_FILL_ORDER", "DEFAULT_FILL_WINDOW_S", "default_fill_neighbours",
    "ResidualAnalysis", "RigidDistance",
    "fill_gaps_lagrange", "fill_gaps_linear", "find_segments", "check_rate",
    "butterworth_sos", "dual_pass_cutoff", "filtfilt_padlen", "lowpass_butterworth", "winter_residual_cutoff",
    "central_differences", "derivative_status", "rigid_distance",
    "fill_gaps_with_covariance", "carry_nearest", "composite_kernels", "propagate_covariance", "sd_from_covariance",
    "fill_gaps_with_weights", "propagate_covariance_exact", "segment_operators",
]
