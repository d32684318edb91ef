"""Poses, joint vectors and constants shared by the SAR tests (built from first principles)."""

from __future__ import annotations

import numpy as np

G = 9.81
L = 0.40
M1, C1 = 1.611, 0.115  # Table 2, manipulator 1
B0 = np.array([0.02, 0.30, 0.55])  # support point in frame 0 (m)
EZ = np.array([0.0, 0.0, 1.0])


def horizontal_poses(n=20, lo=0.12, hi=0.35):
    """Horizontal protocol of §c: stick along +Z0, A moved along it, |AB| in [lo, hi]."""
    ab = np.linspace(lo, hi, n)
    return B0 - ab[:, None] * EZ, ab


def random_unit_in_cone(rng, n, half_angle_deg, axis=EZ):
    """Unit vectors within a cone about ``axis`` (uniform in angle, random azimuth)."""
    th = np.radians(half_angle_deg) * rng.uniform(0, 1, n)
    ph = rng.uniform(0, 2 * np.pi, n)
    a = np.asarray(axis, float) / np.linalg.norm(axis)
    e1 = np.cross(a, [1.0, 0, 0] if abs(a[0]) < 0.9 else [0, 1.0, 0])
    e1 /= np.linalg.norm(e1)
    e2 = np.cross(a, e1)
    return (np.cos(th)[:, None] * a + np.sin(th)[:, None] * (np.cos(ph)[:, None] * e1 + np.sin(ph)[:, None] * e2))


def random_poses(rng, n, cone_deg=25.0, lo=0.12, hi=0.33, axis=EZ):
    u = random_unit_in_cone(rng, n, cone_deg, axis=axis)
    ab = rng.uniform(lo, hi, n)
    return B0 - ab[:, None] * u, ab, u


def random_q(rng, n, q5_max_deg=75.0):
    q = np.empty((n, 5))
    q[:, :3] = rng.uniform(-0.3, 0.3, (n, 3))
    q[:, 3] = rng.uniform(-np.pi, np.pi, n)
    q[:, 4] = np.radians(rng.uniform(-q5_max_deg, q5_max_deg, n))
    return q


def wrap(a):
    return (a + np.pi) % (2 * np.pi) - np.pi
