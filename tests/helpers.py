"""Small camera rigs for tests, built from first principles (K, R, C), not from mocap.synth."""

from __future__ import annotations

import numpy as np

from mocap.camera.dlt import dlt_from_projection

CUBE = np.array([[i, j, k] for i in (0, 1) for j in (0, 1) for k in (0, 1)], dtype=float)


def look_at(center, target, up=(0.0, 0.0, 1.0)):
    """Rotation world -> camera for a camera at ``center`` looking at ``target`` (v down)."""
    z = np.asarray(target, float) - np.asarray(center, float)
    z /= np.linalg.norm(z)
    x = np.cross(z, up)
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    return np.stack([x, y, z])


def four_cameras(distance=4.2, height=2.0, focal=1500.0, target=(0.5, 0.5, 0.5), azimuths=(20, 110, 200, 290)):
    """(4, 11) DLT parameters, K, list of R, centres of a four-camera lab rig."""
    K = np.array([[focal, 0.0, 640.0], [0.0, focal, 512.0], [0.0, 0.0, 1.0]])
    dlts, Rs, Cs = [], [], []
    for az in azimuths:
        a = np.radians(az)
        C = np.array([target[0] + distance * np.cos(a), target[1] + distance * np.sin(a), height])
        R = look_at(C, target)
        P = K @ np.hstack([R, (-R @ C)[:, None]])
        dlts.append(dlt_from_projection(P))
        Rs.append(R)
        Cs.append(C)
    return np.array(dlts), K, Rs, np.array(Cs)


def rx(a):
    """Rotation about x by a (rad)."""
    c, s = np.cos(a), np.sin(a)
    return np.array([[1, 0, 0], [0, c, -s], [0, s, c]])


def ry(a):
    """Rotation about y by a (rad)."""
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]])
def small_cameras(W=320, H=256, focal=900.0, distance=4.2, height=2.0, target=(0.5, 0.5, 0.6),
                  azimuths=(20, 110, 200, 290)):
    """(4, 11) DLT of a four-camera rig imaging W x H frames (small frames keep tests fast)."""
    K = np.array([[focal, 0, W / 2], [0, focal, H / 2], [0, 0, 1.0]])
    out = []
    for az in azimuths:
        a = np.radians(az)
        C = np.array([target[0] + distance * np.cos(a), target[1] + distance * np.sin(a), height])
        R = look_at(C, target)
        out.append(dlt_from_projection(K @ np.hstack([R, (-R @ C)[:, None]])))
    return np.array(out)


def pivot_tool(T, rate=100.0, pivot=(0.5, 0.5, 0.6), d1=0.30, d2=0.15, seed=0):
    """(T, 2, 3) positions of T1 (proximal, higher) and T2, 0.15 m apart, pivoting about ``pivot``."""
    t = np.arange(T) / rate
    ph = np.random.default_rng(seed).uniform(0, 2 * np.pi, 2)
    a1 = 0.35 * np.sin(2 * np.pi * 0.7 * t + ph[0])
    a2 = 0.35 * np.sin(2 * np.pi * 0.45 * t + ph[1])
    u = np.stack([np.sin(a2), -np.sin(a1) * np.cos(a2), np.cos(a1) * np.cos(a2)], -1)
    P = np.asarray(pivot)
    return np.stack([P + d1 * u, P + d2 * u], 1)


