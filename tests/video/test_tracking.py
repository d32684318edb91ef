"""Tracks per camera and labels across cameras (mocap.tracking), on projected truth."""

import warnings

import numpy as np
import pytest

from helpers import CUBE, four_cameras, pivot_tool, small_cameras
from mocap.camera.dlt import project
from mocap.core.errors import MocapValueError, MocapWarning
from mocap.video.tracking import label_across_cameras, label_control_points, link_tracks


# ---------------------------------------------------------------- shared scene





def _tracks_from_truth(uv, visible, rng, *, extra=None, noise=0.05):
    """Per camera: shuffle the visible points of each frame (as a detector would), link them."""
    tracks = []
    for c in range(uv.shape[0]):
        dets = []
        for t in range(uv.shape[1]):
            d = uv[c, t][visible[c, t]] + rng.normal(0, noise, (int(visible[c, t].sum()), 2))
            if extra is not None and c in extra:
                d = np.vstack([d, extra[c][t]])
            dets.append(d[rng.permutation(len(d))])
        tracks.append(link_tracks(dets, max_jump_px=10))
    return tracks


def _check_labels(obs_uv, truth, visible, tol=0.5):
    """Every labelled observation lies on its own marker's truth; return (n_right, n_seen)."""
    seen = np.isfinite(obs_uv).all(axis=-1)
    err = np.linalg.norm(obs_uv - truth, axis=-1)
    assert np.all(err[seen] < tol), "an observation carries the wrong label"
    assert not np.any(seen & ~visible)
    return int(seen.sum()), int(visible.sum())


# ------------------------------------------------------------------ link_tracks

def test_link_two_markers_with_a_short_gap_and_a_long_one():
    T = 50
    a = np.stack([np.linspace(10, 60, T), np.full(T, 20.0)], -1)
    b = np.stack([np.full(T, 40.0), np.linspace(80, 30, T)], -1)
    dets = []
    for t in range(T):
        d = [a[t]] if not 10 <= t < 12 else []          # 2-frame gap: bridged (max_missing=2)
        d += [b[t]] if not 25 <= t < 35 else []         # 10-frame gap: a new track
        dets.append(np.array(d).reshape(-1, 2))
    tr = link_tracks(dets, max_jump_px=5, max_missing=2)
    assert tr.shape == (T, 3, 2)
    counts = np.isfinite(tr[..., 0]).sum(axis=0)
    assert sorted(counts) == sorted([T - 2, 25, 15])
    # Each track follows one marker only.
    for n in range(3):
        p = tr[:, n]
        ok = np.isfinite(p[:, 0])
        on_a = np.linalg.norm(p[ok] - a[ok], axis=1) < 1e-9
        on_b = np.linalg.norm(p[ok] - b[ok], axis=1) < 1e-9
        assert on_a.all() or on_b.all()


def test_crossing_markers_never_swap_tracks():
    T = 60
    t = np.arange(T)
    a = np.stack([10 + t * 1.0, 50 + 0.0 * t], -1)
    b = np.stack([70 - t * 1.0, 50.3 + 0.0 * t], -1)       # they cross at t = 30
    dets = [np.array([a[i], b[i]]) for i in range(T)]
    tr = link_tracks(dets, max_jump_px=5)
    for n in range(tr.shape[1]):
        p = tr[:, n]
        ok = np.isfinite(p[:, 0])
        on_a = np.linalg.norm(p[ok] - a[ok], axis=1) < 1e-9
        on_b = np.linalg.norm(p[ok] - b[ok], axis=1) < 1e-9
        assert on_a.all() or on_b.all(), f"track {n} swaps markers"


def test_link_edge_cases():
    assert link_tracks([np.zeros((0, 2))] * 4).shape == (4, 0, 2)
    tr = link_tracks([np.array([[1.0, 1.0]]), np.zeros((0, 2)), np.array([[50.0, 50.0]])], min_length=2)
    assert tr.shape == (3, 0, 2)
    with pytest.raises(MocapValueError, match="predictor"):
        link_tracks([], predictor="kalman")
    tr = link_tracks([np.array([[0.0, 0.0]]), np.array([[3.0, 0.0]]), np.array([[6.0, 0.0]])],
                     predictor="constant_position", max_jump_px=4)
    assert tr.shape == (3, 1, 2)


# ------------------------------------------------------- label_across_cameras

@pytest.fixture(scope="module")
def scene():
    T = 150
    dlt = small_cameras()
    X = pivot_tool(T)
    uv = project(dlt, X)                                      # (C, T, 2, 2)
    visible = np.ones((4, T, 2), bool)
    visible[0, 40:60, 0] = False                              # occlusions in single cameras
    visible[2, 80:95, 1] = False
    visible[:, 100:106, 1] = False                            # T2 hidden in every camera
    visible[1:3, 120:126, 0] = False
    return dlt, X, uv, visible


def test_labels_right_through_occlusions_and_track_breaks(scene):
    dlt, X, uv, visible = scene
    rng = np.random.default_rng(0)
    tracks = _tracks_from_truth(uv, visible, rng)
    lab = label_across_cameras(tracks, dlt, markers=("T1", "T2"), marker_spacing_m=0.15)
    n_right, n_seen = _check_labels(lab.observations.uv, uv, visible)
    assert n_right == n_seen
    assert lab.spacing_m == pytest.approx(0.15, abs=1e-3)
    assert lab.observations.markers == ("T1", "T2") and lab.observations.uv.shape == (4, 150, 2, 2)
    assert lab.n_dropped_tracks == 0


def test_spurious_blobs_are_dropped(scene):
    dlt, X, uv, visible = scene
    rng = np.random.default_rng(1)
    T = uv.shape[1]
    # A static reflection in camera 0, and a flickering random blob in camera 2.
    extra = {0: [np.array([[30.0, 200.0]])] * T,
             2: [rng.uniform(20, 300, (1, 2)) if t % 3 == 0 else np.zeros((0, 2)) for t in range(T)]}
    tracks = _tracks_from_truth(uv, visible, rng, extra=extra)
    lab = label_across_cameras(tracks, dlt, marker_spacing_m=0.15)
    n_right, n_seen = _check_labels(lab.observations.uv, uv, visible)
    assert n_right == n_seen
    assert lab.n_dropped_tracks >= 1
    assert np.all(lab.track_labels[0][np.isfinite(tracks[0][:, :, 0]).any(axis=0)] >= -1)


def test_ordering_rules_and_seed(scene):
    dlt, X, uv, visible = scene
    rng = np.random.default_rng(2)
    tracks = _tracks_from_truth(uv, visible, rng)
    # "Higher is proximal" along -z: the names swap.
    lab = label_across_cameras(tracks, dlt, up=(0, 0, -1))
    n_right, _ = _check_labels(lab.observations.uv[:, :, ::-1], uv, visible)
    assert n_right == visible.sum()
    # Farther from the trocar (the pivot) is proximal: right again.
    lab = label_across_cameras(tracks, dlt, trocar_m=(0.5, 0.5, 0.6))
    _check_labels(lab.observations.uv, uv, visible)
    # A seed overrides the rule.
    seed = {"cam2": {"T1": tuple(uv[1, 0, 1])}}                 # T1 is the lower marker here
    lab = label_across_cameras(tracks, dlt, seed_labels=seed)
    n_right, _ = _check_labels(lab.observations.uv[:, :, ::-1], uv, visible)
    assert n_right > 0.9 * visible.sum()
    with pytest.raises(MocapValueError, match="no blob within"):
        label_across_cameras(tracks, dlt, seed_labels={"cam1": {"T1": (1.0, 1.0)}})
    with pytest.raises(MocapValueError, match="unknown marker"):
        label_across_cameras(tracks, dlt, seed_labels={"cam1": {"T9": (1.0, 1.0)}})


def test_spacing_check_warns(scene):
    dlt, X, uv, visible = scene
    tracks = _tracks_from_truth(uv, visible, np.random.default_rng(3))
    with pytest.warns(MocapWarning, match="spacing"):
        label_across_cameras(tracks, dlt, marker_spacing_m=0.25)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        label_across_cameras(tracks, dlt, marker_spacing_m=0.15)


def test_markers_never_seen_together_need_a_seed(scene):
    dlt, X, uv, visible = scene
    vis = visible.copy()
    vis[:, :75, 1] = False
    vis[:, 75:, 0] = False
    tracks = _tracks_from_truth(uv, vis, np.random.default_rng(4))
    with pytest.raises(MocapValueError, match="never seen together"):
        label_across_cameras(tracks, dlt)
    lab = label_across_cameras(tracks, dlt, seed_labels=[(0, "cam1", "T1", *uv[0, 0, 0]),
                                                         (80, "cam1", "T2", *uv[0, 80, 1])])
    _check_labels(lab.observations.uv, uv, vis)


def test_label_shape_errors():
    dlt = small_cameras()
    with pytest.raises(MocapValueError, match="DLT"):
        label_across_cameras([np.zeros((3, 0, 2))] * 3, dlt)
    with pytest.raises(MocapValueError, match="shape"):
        label_across_cameras([np.zeros((3, 0, 2))] * 3 + [np.zeros((4, 0, 2))], dlt)
    lab = label_across_cameras([np.full((3, 0, 2), np.nan)] * 4, dlt)   # nothing seen: all NaN
    assert lab.n_groups == 0 and not lab.observations.seen.any()


# -------------------------------------------------------- label_control_points

def test_control_points_from_a_seed_an_initial_dlt_or_refused_when_ambiguous():
    dlt, *_ = four_cameras()
    names = tuple(f"P{i}" for i in range(1, 9))
    rng = np.random.default_rng(0)
    for c in (0, 2):
        uv = project(dlt[c], CUBE)
        blobs = uv[rng.permutation(8)] + rng.normal(0, 0.1, (8, 2))
        with pytest.raises(MocapValueError, match="seed one point"):
            label_control_points(blobs, CUBE, names=names)
        got = label_control_points(blobs, CUBE, names=names, seed={"P1": tuple(uv[0] + 4)})
        assert np.abs(got - uv).max() < 0.5
        got = label_control_points(blobs, CUBE, initial_dlt=dlt[c] * (1 + 1e-4 * rng.normal(size=11)))
        assert np.abs(got - uv).max() < 0.5
        seeds = {n: tuple(uv[i]) for i, n in enumerate(names[:6])}
        got = label_control_points(blobs[:7], CUBE, names=names, seed=seeds)
        assert np.isfinite(got).all(axis=1).sum() == 7
    with pytest.raises(MocapValueError, match="at least 7"):
        label_control_points(blobs[:5], CUBE)
    with pytest.raises(MocapValueError, match="no blob within"):
        label_control_points(blobs, CUBE, names=names, seed={"P1": (-100.0, -100.0)})
