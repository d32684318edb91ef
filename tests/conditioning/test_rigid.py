"""Rigid distances (mocap.conditioning.rigid), and a measured rigid box keeping its distances
through filled frames.

Expected values come from analytic signals, independent reference code written here (plain
loops, scipy called directly), equations.md §i, or measured data.
"""

from __future__ import annotations

import itertools
import math

import numpy as np
import pytest
from conftest import real_data_path

from helpers import rms3, read_c3d_points

from mocap import conditioning as cond
from mocap.conditioning import FILLED, MISSING
from mocap.core.errors import MocapValueError, MocapWarning


# --------------------------------------------------------------------------------------
# rigid distance
# --------------------------------------------------------------------------------------
def test_rigid_distance_statistics():
    T = 6
    rng = np.random.default_rng(0)
    xa = rng.normal(size=(T, 3))
    u = rng.normal(size=(T, 3))
    u /= np.linalg.norm(u, axis=1, keepdims=True)
    dist = np.array([0.100, 0.102, 0.098, 0.101, 0.099, 0.5])
    xb = xa + u * dist[:, None]
    xb[5] = np.nan
    r = cond.rigid_distance(xa, xb)
    np.testing.assert_allclose(r.distance_m[:5], dist[:5], atol=1e-12)
    assert np.isnan(r.distance_m[5]) and r.n_frames == 5
    assert r.mean_m == pytest.approx(0.100, abs=1e-12)
    assert r.sd_m == pytest.approx(math.sqrt((4 + 4 + 1 + 1) * 1e-6 / 4), rel=1e-9)
    assert r.max_abs_dev_m == pytest.approx(0.002, abs=1e-12)
    with pytest.warns(MocapWarning, match="never valid"):
        r = cond.rigid_distance(np.full((3, 3), np.nan), np.zeros((3, 3)))
    assert r.n_frames == 0 and math.isnan(r.mean_m)
    with pytest.raises(MocapValueError, match="shape"):
        cond.rigid_distance(np.zeros((3, 3)), np.zeros((4, 3)))


def test_pyomeca_box_keeps_its_distances_through_filled_frames():
    """Vicon box (markers 0-7, rigid; measured distance SD <= 0.41 mm per PROVENANCE).

    1) the file's own gaps (1-6 frames on markers 0-3) and 2) artificial gaps of 5-20
    frames on markers 4-7 (no gaps of their own) are filled; the distances of every filled
    marker to the other box markers are compared with the spread of the measured frames.
    Measured: natural gaps -- filled distances stay within the measured range widened by
    0.42 mm; artificial gaps -- RMS position error 1.7 mm (linear 3.7 mm), distance
    deviation from the measured median RMS 0.73 mm, max 5.8 mm (linear RMS 2.4 mm), against
    a measured-frame SD of 0.13 mm (median pair; the box moves at up to 1 m/s).
    """
    folder = real_data_path("pyomeca-markers-analogs")
    pts, rate, labels = read_c3d_points(folder / "markers_analogs.c3d")
    assert rate == 100.0 and all(lab.startswith("boite:") for lab in labels[:8])
    box = pts[:, :8]
    natural = np.isnan(box).any(axis=2)
    assert natural[:, :4].sum() == 6 + 5 + 10 + 3 and not natural[:, 4:].any()

    pairs = list(itertools.combinations(range(8), 2))
    ref = {p: cond.rigid_distance(box[:, p[0]], box[:, p[1]]) for p in pairs}  # measured only
    med = {p: np.nanmedian(ref[p].distance_m) for p in pairs}

    # 1) natural gaps
    f, s = cond.fill_gaps_lagrange(box, rate_hz=rate)
    assert (s == FILLED).sum() == natural.sum() and (s != MISSING).all()
    n_checked = 0
    for p in pairs:
        d = cond.rigid_distance(f[:, p[0]], f[:, p[1]]).distance_m
        fl = (s[:, p[0]] == FILLED) | (s[:, p[1]] == FILLED)
        if fl.any():
            dev = np.abs(d[fl] - med[p]).max()
            measured_dev = np.nanmax(np.abs(ref[p].distance_m - med[p]))
            assert dev <= measured_dev + 1e-3
            n_checked += 1
    assert n_checked == 4 * 7 - 6  # every pair touching markers 0-3

    # 2) artificial gaps on markers 4-7, where the box moves
    gapped = box.copy()
    rng = np.random.default_rng(8)
    art = np.zeros(natural.shape, dtype=bool)
    for m in range(4, 8):
        for a in rng.choice(np.arange(40, 520, 40), size=6, replace=False):
            art[a : a + int(rng.integers(5, 21)), m] = True
    gapped[art] = np.nan
    f, s = cond.fill_gaps_lagrange(gapped, rate_hz=rate)
    fl_lin, _ = cond.fill_gaps_linear(gapped, rate_hz=rate)
    assert (s[art] == FILLED).all()
    e_def, e_lin = rms3((f - box)[art]), rms3((fl_lin - box)[art])
    assert e_def < 3e-3 and e_def <= 0.7 * e_lin  # measured 1.7 mm, ratio 0.45
    devs, measured_sd = [], []
    for p in pairs:
        touched = art[:, p[0]] | art[:, p[1]]
        if touched.any() and not natural[touched][:, list(p)].any():
            d = cond.rigid_distance(f[:, p[0]], f[:, p[1]]).distance_m
            devs.append(d[touched] - med[p])
            measured_sd.append(ref[p].sd_m)
    devs = np.concatenate(devs)
    # distances through filled frames: RMS deviation below 1.5 mm (measured 0.73 mm) and
    # no filled frame off by more than 10 mm (measured 5.8 mm; the box is 35-502 mm across)
    assert np.sqrt(np.mean(devs**2)) < 1.5e-3 and np.abs(devs).max() < 10e-3
    assert max(measured_sd) < 0.5e-3  # the box is rigid on measured frames (PROVENANCE)
