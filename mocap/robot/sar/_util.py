"""Shared helpers of the SAR stage: input validation, frame-0 constants, skew matrices."""

from __future__ import annotations

import numpy as np

from mocap.core.errors import MocapValueError

#: Unit vertical of SAR frame 0 (Y0 points up, equations.md §0).
E_Y = np.array([0.0, 1.0, 0.0])


def gravity_vector(g: float) -> np.ndarray:
    """Gravity in frame 0, ``(0, -g, 0)`` m/s² (§0)."""
    g = positive_scalar(g, "g")
    return np.array([0.0, -g, 0.0])


def positive_scalar(value, name: str, *, allow_zero: bool = False) -> float:
    """A finite float > 0 (or >= 0), else MocapValueError naming ``name``."""
    try:
        x = float(value)
    except (TypeError, ValueError):
        raise MocapValueError(f"{name} must be a number, got {value!r}") from None
    if not np.isfinite(x) or x < 0 or (x == 0 and not allow_zero):
        bound = ">= 0" if allow_zero else "> 0"
        raise MocapValueError(f"{name} must be finite and {bound}, got {value!r}")
    return x


def finite_scalar(value, name: str) -> float:
    """A finite float, else MocapValueError naming ``name``."""
    try:
        x = float(value)
    except (TypeError, ValueError):
        raise MocapValueError(f"{name} must be a number, got {value!r}") from None
    if not np.isfinite(x):
        raise MocapValueError(f"{name} must be finite, got {value!r}")
    return x


def vectors(x, name: str, *, allow_nan: bool = False) -> np.ndarray:
    """Float array of shape ``(..., 3)``; MocapValueError on a wrong shape or non-finite values."""
    a = np.asarray(x, dtype=float)
    if a.ndim == 0 or a.shape[-1] != 3:
        raise MocapValueError(
            f"{name} must have shape (3,) or (n, 3) (x, y, z in frame 0), got shape {a.shape}"
        )
    if not allow_nan and not np.all(np.isfinite(a)):
        bad = np.argwhere(~np.isfinite(a).all(axis=-1))
        raise MocapValueError(
            f"{name} contains NaN or inf at index {tuple(bad[0])} "
            f"({len(bad)} vector(s) in all); drop or fill those samples first"
        )
    return a


def poses(*arrays_and_names, allow_nan: bool = False) -> tuple[np.ndarray, ...]:
    """Broadcast several ``(3,)``/``(n, 3)`` inputs to a common ``(n, 3)`` shape.

    Call as ``poses((A, "A"), (B, "B"))``. A single vector is treated as n = 1.
    """
    arrs = [vectors(a, name, allow_nan=allow_nan) for a, name in arrays_and_names]
    for a, (_, name) in zip(arrs, arrays_and_names):
        if a.ndim > 2:
            raise MocapValueError(f"{name} must have shape (3,) or (n, 3), got shape {a.shape}")
    try:
        shape = np.broadcast_shapes(*(a.shape for a in arrs))
    except ValueError:
        shapes = ", ".join(f"{name} {a.shape}" for a, (_, name) in zip(arrs, arrays_and_names))
        raise MocapValueError(
            f"inputs must hold the same number of poses n (or one shared vector): {shapes}"
        ) from None
    n = shape[0] if len(shape) == 2 else 1
    return tuple(np.broadcast_to(a, (n, 3)).astype(float, copy=True) for a in arrs)


def norm(v: np.ndarray) -> np.ndarray:
    """Euclidean norm over the last axis."""
    return np.sqrt(np.einsum("...i,...i->...", v, v))


def dot(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Dot product over the last axis."""
    return np.einsum("...i,...i->...", a, b)


def skew(v: np.ndarray) -> np.ndarray:
    """``[v]x`` for ``v`` of shape ``(..., 3)``: returns ``(..., 3, 3)`` with ``[v]x w = v x w``."""
    v = np.asarray(v, dtype=float)
    z = np.zeros(v.shape[:-1])
    x, y, w = v[..., 0], v[..., 1], v[..., 2]
    return np.stack(
        [np.stack([z, -w, y], -1), np.stack([w, z, -x], -1), np.stack([-y, x, z], -1)], -2
    )
