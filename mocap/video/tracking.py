"""Blob tracks per camera, and their labels across cameras from the calibration.

Pure (arrays in, arrays out). Two stages:

:func:`link_tracks` (one camera)
    Frame by frame, the active tracks' predicted positions (constant velocity, or constant
    position) are matched to the frame's blobs by :func:`scipy.optimize.linear_sum_assignment`
    on their distances, gated at ``max_jump_px``. Unmatched blobs start tracks; a track not
    matched for more than ``max_missing`` frames ends (an occlusion ends a track, the
    labelling joins the pieces again). A match that is *ambiguous* (another blob or another
    track's prediction within ``ambiguity_px`` of the matched distance) ends the track and
    starts a new one, so a track never swaps markers where two blobs pass near each other in
    the image; again the labelling re-joins the pieces.

:func:`label_across_cameras` (all cameras)
    1. *Correspondence.* For every pair of cameras and every pair of their tracks, each common
       frame is triangulated from the two views; a frame is consistent when the two-view
       reprojection RMS is below ``max_residual_px``. Track pairs consistent on at least
       ``min_common_frames`` frames and ``min_consistency`` of their common frames are
       candidate links, accepted greedily from the most consistent frames down (ties: the
       smaller mean residual first), unless the
       link would put two tracks of one camera that overlap in time into the same group, or
       the merged group, triangulated from all its cameras at once, is consistent on less than
       ``min_consistency`` of the frames both parts see. The
       groups are the 3D marker tracks (the labelling that minimises the triangulation
       residuals; tracks in no group — seen by one camera only, or inconsistent — are
       dropped and counted).
    2. *Identity.* Markers are listed proximal to distal. At every frame where exactly M groups
       are present (M = number of markers; with more, the M seen by the most cameras with the
       smallest triangulation residuals and, with ``marker_spacing_m``, whose distance best
       matches the spacing) the
       groups are ranked by the **ordering rule**: the proximal marker is the one farther from
       ``trocar_m`` when it is given, otherwise the *higher* one along ``up`` (the +z axis of
       the calibration frame by default: instruments enter from above). Frames where
       the spacing is off by more than ``spacing_tol_m`` do not vote (unless that is most
       frames: then the given spacing is wrong, which step 3 warns about). A group present where
       fewer than M are votes by continuity (nearest marker position at the nearest ranked
       frame). Each group takes the label with most votes. ``seed_labels`` (a marker clicked
       in one camera on one frame) override the votes of the group that holds the clicked
       track, and a seed that contradicts the rule reverses the rule for the whole trial.
    3. *Clean-up.* Where two groups claim one marker in one frame, the one with more votes
       keeps it. Each labelled marker is re-triangulated with outlier rejection
       (``max_residual_px``): observations the rejection drops are removed and counted.
       The median distance between the first two markers is compared with
       ``marker_spacing_m`` (a :class:`~mocap.core.errors.MocapWarning` when off by more than
       ``spacing_tol_m``).

Documented behaviour: a frame with no blobs leaves the markers missing in that camera (NaN);
more blobs than markers: the extra tracks end up in no group or in a group that loses the
vote, and are dropped and counted (:class:`Labelling`); a marker occluded in some cameras
keeps its label through the others; after an occlusion in every camera a new group is formed
and labelled again by the rule, the spacing and continuity.
"""

from __future__ import annotations

import itertools
import warnings
from dataclasses import dataclass, field

import numpy as np
from scipy.optimize import linear_sum_assignment

from mocap.core.errors import MocapValueError, MocapWarning
from mocap.core.types import Observations2D
from mocap.camera.dlt import dlt_design_matrix, hartley_normalisation
from mocap.camera.triangulate import triangulate_dlt

_BIG = 1e9


# ----------------------------------------------------------------------------- linking

def link_tracks(
    detections,
    *,
    max_jump_px: float = 15.0,
    predictor: str = "constant_velocity",
    max_missing: int = 2,
    ambiguity_px: float = 2.0,
    min_length: int = 1,
) -> np.ndarray:
    """Link blobs across frames into tracks (one camera).

    Parameters
    ----------
    detections : sequence of array_like, length T
        Blob centres of each frame, shape (K_t, 2) pixels; K_t may be 0.
    max_jump_px : float
        Largest distance between a track's predicted position and its next blob, pixels.
    predictor : {"constant_velocity", "constant_position"}
        Prediction of the next position.
    max_missing : int
        Frames a track may go unmatched (coasting on its prediction) before it ends.
    ambiguity_px : float
        A match is ambiguous when a second candidate is within ``ambiguity_px`` of the
        matched distance; the track then ends and a new one starts (0 disables).
    min_length : int
        Tracks with fewer detections are discarded.

    Returns
    -------
    tracks : ndarray, shape (T, N, 2)
        Track n's position in each frame, pixels; NaN where it has no blob. Tracks are in
        order of their first frame.
    """
    if predictor not in ("constant_velocity", "constant_position"):
        raise MocapValueError(f"unknown predictor {predictor!r}; expected 'constant_velocity' or 'constant_position'")
    if not max_jump_px > 0:
        raise MocapValueError(f"max_jump_px must be > 0, got {max_jump_px}")
    T = len(detections)
    cv = predictor == "constant_velocity"
    rec_t, rec_id, rec_uv = [], [], []
    pos = np.zeros((0, 2))
    vel = np.zeros((0, 2))
    last = np.zeros(0, dtype=np.int64)
    ids = np.zeros(0, dtype=np.int64)
    next_id = 0
    for t in range(T):
        d = np.asarray(detections[t], dtype=float).reshape(-1, 2)
        if not np.isfinite(d).all():
            d = d[np.isfinite(d).all(axis=1)]
        K, A = len(d), len(ids)
        det_track = np.full(K, -1, dtype=np.int64)         # index into the active arrays
        matched = np.zeros(A, dtype=bool)
        if A and K:
            pred = pos + vel * (t - last)[:, None] if cv else pos
            diff = pred[:, None, :] - d[None, :, :]
            dist = np.sqrt(diff[..., 0] ** 2 + diff[..., 1] ** 2)                 # (A, K)
            cost = np.where(dist <= max_jump_px, dist, _BIG)
            r, c = linear_sum_assignment(cost)
            good = cost[r, c] < _BIG
            r, c = r[good], c[good]
            if ambiguity_px > 0 and r.size and (A > 1 or K > 1):
                dm = dist[r, c]
                k = np.arange(r.size)
                row = dist[r]
                row[k, c] = np.inf
                col = dist[:, c]
                col[r, k] = np.inf
                amb = (row.min(axis=1) <= dm + ambiguity_px) | (col.min(axis=0) <= dm + ambiguity_px)
                r, c = r[~amb], c[~amb]
            det_track[c] = r
            matched[r] = True
            if cv:
                dt = (t - last[r]).astype(float)
                vel[r] = (d[c] - pos[r]) / dt[:, None]
            pos[r] = d[c]
            last[r] = t
            # End tracks unmatched for too long, and the ambiguous ones: a track whose
            # candidate was ambiguous must not coast into the crowd either.
            alive = matched | ((t - last) <= max_missing)
            if ambiguity_px > 0 and not matched.all():
                alive &= matched | ~(cost < _BIG).any(axis=1)
        else:
            alive = (t - last) <= max_missing
        if not alive.all():
            pos, vel, last, ids = pos[alive], vel[alive], last[alive], ids[alive]
            remap = np.cumsum(alive) - 1
        else:
            remap = None
        new = det_track < 0
        tid = np.empty(K, dtype=np.int64)
        old = ~new
        tid[old] = ids[det_track[old] if remap is None else remap[det_track[old]]]
        nn = int(new.sum())
        if nn:
            tid[new] = np.arange(next_id, next_id + nn)
            next_id += nn
            pos = np.concatenate([pos, d[new]])
            vel = np.concatenate([vel, np.zeros((nn, 2))])
            last = np.concatenate([last, np.full(nn, t, dtype=np.int64)])
            ids = np.concatenate([ids, tid[new]])
        rec_t.append(np.full(K, t, dtype=np.int64))
        rec_id.append(tid)
        rec_uv.append(d)
    if next_id == 0:
        return np.full((T, 0, 2), np.nan)
    t_all = np.concatenate(rec_t)
    id_all = np.concatenate(rec_id)
    uv_all = np.concatenate(rec_uv)
    length = np.bincount(id_all, minlength=next_id)
    keep = length >= int(min_length)
    new_index = np.cumsum(keep) - 1
    sel = keep[id_all]
    out = np.full((T, int(keep.sum()), 2), np.nan)
    out[t_all[sel], new_index[id_all[sel]]] = uv_all[sel]
    return out


# --------------------------------------------------------------------------- labelling

@dataclass(frozen=True)
class Labelling:
    """Result of :func:`label_across_cameras`.

    Attributes
    ----------
    observations : Observations2D
        ``uv`` (C, T, M, 2) of the labelled markers; NaN where not seen or dropped.
    track_labels : tuple of ndarray of int
        Per camera, shape (N_c,): marker index of each track, -1 = dropped. A track may
        carry its label for only part of its frames when another group won a conflict.
    n_groups : int
        3D marker tracks formed (groups of corresponding tracks).
    n_dropped_tracks : int
        Tracks that went into no labelled group (spurious blobs, reflections, one-camera
        sightings).
    n_dropped_observations : int
        Labelled-track samples removed by conflicts or by the outlier rejection.
    spacing_m : float
        Median distance between the first two markers (NaN when M < 2 or never both seen).
    details : dict
        Further figures (groups per frame, votes) for a report.
    """

    observations: Observations2D
    track_labels: tuple
    n_groups: int
    n_dropped_tracks: int
    n_dropped_observations: int
    spacing_m: float
    details: dict = field(default_factory=dict)


def _long(tracks):
    """(T, N, 2) -> frame, track, uv of the present samples, sorted by frame."""
    seen = np.isfinite(tracks).all(axis=-1)
    t, n = np.nonzero(seen)
    return t, n, tracks[t, n]


def _same_frame_pairs(ta, tb, T):
    """Indices (ia, ib) of every pair of samples of two cameras in the same frame (sorted ta, tb)."""
    cb = np.bincount(tb, minlength=T)
    sb = np.concatenate([[0], np.cumsum(cb)[:-1]])
    rep = cb[ta]
    ia = np.repeat(np.arange(len(ta)), rep)
    start = np.cumsum(rep) - rep
    off = np.arange(int(rep.sum())) - np.repeat(start, rep)
    ib = sb[ta[ia]] + off
    return ia, ib


class _Groups:
    """Union-find over all cameras' tracks, merging two groups only when the result is a
    plausible single marker: no two tracks of one camera overlapping in time, and the
    merged group triangulates consistently (all its cameras at once) on the frames both
    parts see."""

    def __init__(self, tracks, offset, cam, first, last, dlt, max_residual_px, min_consistency):
        self.tracks, self.offset, self.dlt = tracks, offset, dlt
        self.cam, self.first, self.last = cam, first, last
        self.gate, self.share = max_residual_px, min_consistency
        self.parent = np.arange(len(cam))
        self.members = {i: [i] for i in range(len(cam))}

    def find(self, i):
        while self.parent[i] != i:
            self.parent[i] = self.parent[self.parent[i]]
            i = self.parent[i]
        return i

    def observations(self, members, t0, t1):
        """(C, t1 - t0, 2) pixels of a group's tracks on frames t0..t1-1."""
        C = len(self.tracks)
        out = np.full((C, t1 - t0, 2), np.nan)
        for g in members:
            c = self.cam[g]
            tr = self.tracks[c][t0:t1, g - self.offset[c]]
            sel = np.isfinite(tr).all(axis=-1)
            out[c, sel] = tr[sel]
        return out

    def union(self, i, j) -> bool:
        ri, rj = self.find(i), self.find(j)
        if ri == rj:
            return True
        A, B = np.array(self.members[ri]), np.array(self.members[rj])
        same = self.cam[A][:, None] == self.cam[B][None, :]
        over = (self.first[A][:, None] <= self.last[B][None, :]) & (self.first[B][None, :] <= self.last[A][:, None])
        if np.any(same & over):
            return False
        if len(A) > 1 or len(B) > 1:
            t0 = int(max(self.first[A].min(), self.first[B].min()))
            t1 = int(min(self.last[A].max(), self.last[B].max())) + 1
            if t1 > t0:
                oa = self.observations(A, t0, t1)
                ob = self.observations(B, t0, t1)
                both = np.isfinite(oa).all(axis=-1).any(axis=0) & np.isfinite(ob).all(axis=-1).any(axis=0)
                if both.any():
                    merged = np.where(np.isfinite(oa), oa, ob)[:, both]
                    res = triangulate_dlt(self.dlt, merged).residual_px
                    if np.mean(res < self.gate) < self.share:
                        return False
        if len(A) < len(B):
            ri, rj = rj, ri
        self.parent[rj] = ri
        self.members[ri] += self.members.pop(rj)
        return True


def _seed_list(seed_labels, camera_names, markers, seed_frame):
    """Normalise seeds to a list of (frame, camera index, marker index, u, v)."""
    out = []
    if seed_labels is None:
        return out
    items = seed_labels.items() if isinstance(seed_labels, dict) else None
    if items is None:
        for row in seed_labels:
            frame, cam, mk, u, v = row
            out.append((int(frame), cam, mk, float(u), float(v)))
    else:
        for cam, per in items:
            for mk, (u, v) in per.items():
                out.append((int(seed_frame), cam, mk, float(u), float(v)))
    norm = []
    for frame, cam, mk, u, v in out:
        if isinstance(cam, str):
            if cam not in camera_names:
                raise MocapValueError(f"seed label for unknown camera {cam!r}; cameras are {list(camera_names)}")
            cam = camera_names.index(cam)
        if mk not in markers:
            raise MocapValueError(f"seed label for unknown marker {mk!r}; markers are {list(markers)}")
        norm.append((frame, int(cam), markers.index(mk), u, v))
    return norm


@dataclass(frozen=True)
class _TrackIndex:
    """All cameras' tracks numbered globally: track ``g`` is column ``g - offset[c]`` of camera ``c``."""

    n_per_camera: list        # N_c
    offset: np.ndarray        # (C + 1,) first global index of each camera's tracks
    camera: np.ndarray        # (G,) camera of each track
    samples: list             # per camera: frame, track, uv of its present samples (_long)
    first: np.ndarray         # (G,) first frame seen
    last: np.ndarray          # (G,) last frame seen

    @property
    def n_tracks(self) -> int:
        return int(self.offset[-1])


def _check_label_inputs(tracks, dlt, markers):
    """Validated ``(L (C, 11), tracks [(T, N_c, 2)], markers tuple, T)``."""
    L = np.asarray(dlt, dtype=float)
    C = len(tracks)
    if L.shape != (C, 11):
        raise MocapValueError(f"{C} cameras of tracks but DLT parameters of shape {L.shape}; expected ({C}, 11)")
    markers = tuple(str(m) for m in markers)
    if len(markers) == 0:
        raise MocapValueError("no marker names given")
    tracks = [np.asarray(tr, dtype=float) for tr in tracks]
    T = tracks[0].shape[0] if C else 0
    for c, tr in enumerate(tracks):
        if tr.ndim != 3 or tr.shape[0] != T or tr.shape[2] != 2:
            raise MocapValueError(f"tracks of camera {c} have shape {tr.shape}; expected (T={T}, N, 2)")
    return L, tracks, markers, T


def _index_tracks(tracks, T) -> _TrackIndex:
    N = [tr.shape[1] for tr in tracks]
    offset = np.concatenate([[0], np.cumsum(N)]).astype(np.int64)
    G = int(offset[-1])
    samples = [_long(tr) for tr in tracks]
    first = np.full(G, T, dtype=np.int64)
    last = np.full(G, -1, dtype=np.int64)
    for c, (t, n, _) in enumerate(samples):
        np.minimum.at(first, offset[c] + n, t)
        np.maximum.at(last, offset[c] + n, t)
    return _TrackIndex(N, offset, np.repeat(np.arange(len(tracks)), N), samples, first, last)


def _candidate_links(L, idx: _TrackIndex, T, max_residual_px, min_common_frames, min_consistency) -> list:
    """Track pairs of two cameras consistent on enough common frames (step 1 of the module notes).

    Returns ``[(n_consistent, mean residual px, g1, g2), ...]``, most consistent first.
    """
    N, offset = idx.n_per_camera, idx.offset
    edges = []
    for a, b in itertools.combinations(range(len(N)), 2):
        ta, na, uva = idx.samples[a]
        tb, nb, uvb = idx.samples[b]
        if ta.size == 0 or tb.size == 0:
            continue
        ia, ib = _same_frame_pairs(ta, tb, T)
        if ia.size == 0:
            continue
        tri = triangulate_dlt(L[[a, b]], np.stack([uva[ia], uvb[ib]]))
        ok = tri.residual_px < max_residual_px
        key = na[ia] * N[b] + nb[ib]
        n_over = np.bincount(key, minlength=N[a] * N[b])
        n_cons = np.bincount(key, weights=ok, minlength=N[a] * N[b])
        r_cons = np.bincount(key, weights=np.where(ok, tri.residual_px, 0.0), minlength=N[a] * N[b])
        good = np.flatnonzero((n_cons >= min_common_frames) & (n_cons >= min_consistency * n_over))
        for k in good:
            edges.append((int(n_cons[k]), float(r_cons[k] / n_cons[k]), int(offset[a] + k // N[b]),
                          int(offset[b] + k % N[b])))
    # Most consistent frames first; among equals, the smallest mean residual.
    edges.sort(key=lambda e: (-e[0], e[1], e[2], e[3]))
    return edges


def _group_geometry(tracks, idx: _TrackIndex, groups: _Groups, roots, L, T):
    """Each group's observations ``gobs`` (K, C, T, 2), the group of every track (G,) (-1: none),
    and the group's 3D track: points (K, T, 3), residual px (K, T) (NaN below two cameras),
    cameras (K, T)."""
    K, C = len(roots), len(tracks)
    gobs = np.full((K, C, T, 2), np.nan)
    track_group = np.full(idx.n_tracks, -1, dtype=np.int64)
    for k, r in enumerate(roots):
        for g in groups.members[r]:
            c = idx.camera[g]
            j = g - idx.offset[c]
            track_group[g] = k
            sel = np.isfinite(tracks[c][:, j]).all(axis=-1)
            gobs[k, c, sel] = tracks[c][sel, j]
    if not K:
        return gobs, track_group, np.full((0, T, 3), np.nan), np.full((0, T), np.nan), np.zeros((0, T), np.int64)
    tri = triangulate_dlt(L, gobs.transpose(1, 0, 2, 3))                  # (K, T)
    res = np.where(tri.n_cameras >= 2, tri.residual_px, np.nan)
    return gobs, track_group, tri.points_m, res, tri.n_cameras


def _ordering_score(X, up, trocar_m) -> np.ndarray:
    """(T, K) score of the ordering rule: larger = more proximal."""
    if up is None and trocar_m is None:
        raise MocapValueError("give an ordering rule: 'up' (a direction) or 'trocar_m' (a point)")
    if trocar_m is not None:
        return np.linalg.norm(X - np.asarray(trocar_m, dtype=float), axis=-1).T
    u = np.asarray(up, dtype=float)
    return (X @ (u / np.linalg.norm(u))).T


def _best_subset(t, ks, M, X, res, ncam, C, max_residual_px, marker_spacing_m, spacing_tol_m):
    """The M groups of ``ks`` most consistent at frame ``t`` (residual, cameras, spacing)."""
    best, best_cost = None, np.inf
    for sub in itertools.combinations(ks, M):
        sub = np.array(sub)
        cost = np.sum(res[sub, t]) / max_residual_px + np.sum(C - ncam[sub, t]) / C
        if marker_spacing_m is not None:
            d = np.linalg.norm(X[sub[0], t] - X[sub[1], t])
            cost += abs(d - marker_spacing_m) / spacing_tol_m
        if cost < best_cost:
            best, best_cost = sub, cost
    return best


def _rank_by_rule(present, score, X, res, ncam, M, C, max_residual_px, marker_spacing_m, spacing_tol_m):
    """(T, K) marker index each group gets from the ordering rule per frame, -1 = none."""
    T, K = present.shape
    n_present = present.sum(axis=1)
    ranked_label = np.full((T, K), -1, dtype=np.int64)
    if M == 1:
        ranked_label[present] = 0
        return ranked_label
    # Frames with exactly M groups: rank them (vectorised).
    exact = n_present == M
    if exact.any():
        s = np.where(present[exact], score[exact], -np.inf)
        order = np.argsort(-s, axis=1, kind="stable")           # present first, proximal first
        lab = np.full(s.shape, -1, dtype=np.int64)
        rows = np.arange(s.shape[0])[:, None]
        lab[rows, order[:, :M]] = np.arange(M)[None, :]
        lab[~present[exact]] = -1
        ranked_label[exact] = lab
    # Frames with more: choose the M most consistent groups.
    for t in np.flatnonzero(n_present > M):
        best = _best_subset(t, np.flatnonzero(present[t]), M, X, res, ncam, C, max_residual_px,
                            marker_spacing_m, spacing_tol_m)
        sub = best[np.argsort(-score[t, best], kind="stable")]
        ranked_label[t, sub] = np.arange(M)
    ranked = (ranked_label >= 0).sum(axis=1) == M
    if marker_spacing_m is not None and ranked.any():
        # Frames whose chosen pair does not have the tool's spacing do not vote.
        for_t = np.flatnonzero(ranked)
        k0 = np.argmax(ranked_label[for_t] == 0, axis=1)
        k1 = np.argmax(ranked_label[for_t] == 1, axis=1)
        d = np.linalg.norm(X[k0, for_t] - X[k1, for_t], axis=-1)
        bad = np.abs(d - marker_spacing_m) > spacing_tol_m
        if bad.mean() <= 0.5:       # otherwise the spacing itself is wrong: warned below
            ranked_label[for_t[bad]] = -1
    return ranked_label


def _seeded_groups(seeds, tracks, idx: _TrackIndex, track_group, markers, camera_names, seed_radius_px, T):
    """``[(group, marker index), ...]`` of the seed clicks (the nearest track's group)."""
    seeded = []
    for frame, c, m, u, v in seeds:
        if not 0 <= frame < T:
            raise MocapValueError(f"seed label on frame index {frame}, outside 0..{T - 1}")
        pts = tracks[c][frame]
        d = np.linalg.norm(pts - [u, v], axis=1)
        d = np.where(np.isfinite(d), d, np.inf)
        if d.size == 0 or d.min() > seed_radius_px:
            raise MocapValueError(
                f"seed label {markers[m]!r} at ({u:.1f}, {v:.1f}) px in camera {camera_names[c]!r}, frame index "
                f"{frame}: no blob within {seed_radius_px:g} px")
        k = track_group[idx.offset[c] + int(np.argmin(d))]
        if k < 0:
            raise MocapValueError(
                f"seed label {markers[m]!r} in camera {camera_names[c]!r}: the clicked blob is not seen by a second "
                "camera on the same frames; click a frame where two cameras see it")
        seeded.append((int(k), m))
    return seeded


def _continuity_votes(votes, ranked_label, ranked_frames, present, X):
    """Add a vote per unranked present group-frame for the marker nearest at the nearest ranked frame."""
    T, M = ranked_label.shape[0], votes.shape[1]
    Xm = np.full((T, M, 3), np.nan)
    tt, kk = np.nonzero(ranked_label >= 0)
    Xm[tt, ranked_label[tt, kk]] = X[kk, tt]
    unr = present & ~(ranked_label >= 0).any(axis=1)[:, None]
    tt, kk = np.nonzero(unr)
    if tt.size:
        pos = np.searchsorted(ranked_frames, tt)
        before = ranked_frames[np.clip(pos - 1, 0, None)]
        after = ranked_frames[np.clip(pos, None, ranked_frames.size - 1)]
        near = np.where(np.abs(tt - before) <= np.abs(after - tt), before, after)
        dist = np.linalg.norm(X[kk, tt][:, None, :] - Xm[near], axis=-1)          # (n, M)
        dist = np.where(np.isfinite(dist), dist, np.inf)
        has = np.isfinite(dist).any(axis=1)
        np.add.at(votes, (kk[has], np.argmin(dist[has], axis=1)), 1.0)


def _vote(ranked_label, seeded, present, X, markers, seed_labels):
    """Votes (K, M) of the rule, continuity and seeds, and the frames the rule ranked.

    A seed that contradicts the rule reverses it for the whole trial; a seeded group keeps
    its marker, and the groups seen with it cannot take that marker.
    """
    K, M = present.shape[1], len(markers)
    votes = np.zeros((K, M))
    if seeded and M > 1:
        agree = sum(int(np.sum(ranked_label[:, k] == m)) for k, m in seeded)
        disagree = sum(int(np.sum(ranked_label[:, k] == M - 1 - m)) for k, m in seeded)
        if disagree > agree:
            ranked_label = np.where(ranked_label >= 0, M - 1 - ranked_label, -1)
    tt, kk = np.nonzero(ranked_label >= 0)
    np.add.at(votes, (kk, ranked_label[tt, kk]), 1.0)
    ranked_frames = np.flatnonzero((ranked_label >= 0).any(axis=1))
    if M > 1 and ranked_frames.size:
        _continuity_votes(votes, ranked_label, ranked_frames, present, X)
    elif M > 1 and K and not seed_labels:
        raise MocapValueError(
            f"cannot tell the markers {list(markers)} apart: they are never seen together by two cameras; "
            "give seed labels (a marker clicked in one camera on one frame)")
    for k, m in seeded:
        votes[k] = 0.0
        votes[k, m] = 1e9
    for k, m in seeded:          # a seeded group's partners cannot take its marker
        over = (present[:, k][:, None] & present).any(axis=0)
        over[k] = False
        votes[over, m] = np.minimum(votes[over, m], 0.0)
    return votes, ranked_frames


def _labelled_pixels(gobs, group_label, strength, M):
    """(C, T, M, 2) pixels of the labelled groups and the number of samples lost to conflicts."""
    K, C, T, _ = gobs.shape
    uv = np.full((C, T, M, 2), np.nan)
    n_conflict = 0
    # Groups by increasing strength: the strongest claimant of a (frame, marker) writes last.
    for k in np.argsort(strength, kind="stable"):
        m = group_label[k]
        if m < 0:
            continue
        sel = np.isfinite(gobs[k]).all(axis=-1).any(axis=0)           # frames with any member
        claimed = np.isfinite(uv[:, :, m]).all(axis=-1) & sel[None]
        n_conflict += int(claimed.sum())
        uv[:, sel, m] = gobs[k][:, sel]
    return uv, n_conflict


def _median_spacing(L, uv, markers, marker_spacing_m, spacing_tol_m) -> float:
    """Median distance between the first two labelled markers, m (NaN when M < 2); warns when
    it is off the tool's spacing by more than the tolerance."""
    if len(markers) < 2:
        return np.nan
    spacing = np.nan
    tri = triangulate_dlt(L, uv)
    d = np.linalg.norm(tri.points_m[:, 0] - tri.points_m[:, 1], axis=-1)
    if np.isfinite(d).any():
        spacing = float(np.nanmedian(d))
    if marker_spacing_m is not None and np.isfinite(spacing) and abs(spacing - marker_spacing_m) > spacing_tol_m:
        warnings.warn(
            f"labelled markers {markers[0]}-{markers[1]} are {spacing:.4f} m apart (median) but the tool's spacing "
            f"is {marker_spacing_m:.4f} m: check the calibration, the marker spacing or give seed labels",
            MocapWarning, stacklevel=3)
    return spacing


def label_across_cameras(
    tracks,
    dlt,
    *,
    markers=("T1", "T2"),
    camera_names=None,
    frames=None,
    marker_spacing_m: float | None = None,
    spacing_tol_m: float | None = None,
    seed_labels=None,
    seed_frame: int = 0,
    seed_radius_px: float = 10.0,
    up=(0.0, 0.0, 1.0),
    trocar_m=None,
    max_residual_px: float = 3.0,
    min_common_frames: int = 3,
    min_consistency: float = 0.8,
) -> Labelling:
    """Label every camera's tracks with marker names, consistently across cameras.

    See the module notes for the method and the ordering rule.

    Parameters
    ----------
    tracks : sequence of ndarray, length C
        Per camera, (T, N_c, 2) pixel tracks from :func:`link_tracks` (same T for all).
    dlt : array_like, shape (C, 11)
        The calibration.
    markers : sequence of str, length M
        Marker names, proximal to distal.
    camera_names : sequence of str, optional
        Default ``cam1 ...``.
    frames : array_like of int, shape (T,), optional
        Frame numbers for the output (default ``0 .. T-1``).
    marker_spacing_m : float, optional
        Known distance between the first two markers (the tool's), metres: used to choose
        among more than M groups and as a check.
    spacing_tol_m : float, optional
        Default ``max(0.005, 0.1 · marker_spacing_m)``.
    seed_labels : dict or sequence, optional
        ``{camera: {marker: (u, v)}}`` clicked on frame ``seed_frame``, or rows
        ``(frame, camera, marker, u, v)``; camera by name or index. The track nearest to the
        click (within ``seed_radius_px``) gets the marker.
    seed_frame : int
        Frame *index* (0-based position in ``tracks``) of dict seeds.
    seed_radius_px : float
    up : array_like, shape (3,)
        Direction of "higher" for the default ordering rule.
    trocar_m : array_like, shape (3,), optional
        When given, the proximal marker is the one farther from this point.
    max_residual_px : float
        Two-view RMS reprojection error below which a track pair is consistent in a frame;
        also the outlier threshold of the final triangulation.
    min_common_frames : int
        Least consistent frames for a link between two tracks.
    min_consistency : float
        Least share of consistent frames among the common frames of a link.

    Returns
    -------
    Labelling

    Raises
    ------
    MocapValueError
        Shapes that do not match, or more than one marker but the groups never seen together
        and no seed (the markers cannot be told apart).
    """
    L, tracks, markers, T = _check_label_inputs(tracks, dlt, markers)
    C, M = len(tracks), len(markers)
    camera_names = tuple(camera_names) if camera_names is not None else tuple(f"cam{c + 1}" for c in range(C))
    frames = np.arange(T) if frames is None else np.asarray(frames, dtype=np.int64)
    if spacing_tol_m is None and marker_spacing_m is not None:
        spacing_tol_m = max(0.005, 0.1 * float(marker_spacing_m))

    # 1. correspondence: link consistent track pairs into groups, one 3D track per group.
    idx = _index_tracks(tracks, T)
    edges = _candidate_links(L, idx, T, max_residual_px, min_common_frames, min_consistency)
    groups = _Groups(tracks, idx.offset, idx.camera, idx.first, idx.last, L, max_residual_px, min_consistency)
    for _, _, g1, g2 in edges:
        groups.union(g1, g2)
    roots = [r for r, mem in groups.members.items() if len(mem) > 1]
    K = len(roots)
    gobs, track_group, X, res, ncam = _group_geometry(tracks, idx, groups, roots, L, T)
    present = np.isfinite(res).T                                              # (T, K)

    # 2. identity: the ordering rule, seeds and continuity vote for each group's marker.
    score = _ordering_score(X, up, trocar_m)
    ranked_label = _rank_by_rule(present, score, X, res, ncam, M, C, max_residual_px, marker_spacing_m,
                                 spacing_tol_m)
    seeds = _seed_list(seed_labels, camera_names, markers, seed_frame)
    seeded = _seeded_groups(seeds, tracks, idx, track_group, markers, camera_names, seed_radius_px, T)
    votes, ranked_frames = _vote(ranked_label, seeded, present, X, markers, seed_labels)
    group_label = np.where(votes.max(axis=1) > 0, np.argmax(votes, axis=1), -1) if K else np.zeros(0, np.int64)
    strength = votes.max(axis=1) if K else np.zeros(0)

    # 3. observations: the labelled pixels, outliers of the re-triangulation dropped.
    uv, n_conflict = _labelled_pixels(gobs, group_label, strength, M)
    n_before = int(np.isfinite(uv).all(axis=-1).sum())
    tri = triangulate_dlt(L, uv, reject_outliers=True, outlier_threshold_px=max_residual_px)
    drop = np.isfinite(uv).all(axis=-1) & ~tri.used & (tri.n_cameras >= 2)[None]
    uv[drop] = np.nan
    spacing = _median_spacing(L, uv, markers, marker_spacing_m, spacing_tol_m)
    gl = np.where(track_group >= 0, group_label[np.clip(track_group, 0, None)] if K else -1, -1)
    track_labels = tuple(gl[idx.offset[c]:idx.offset[c + 1]].astype(np.int64) for c in range(C))
    details = {
        "n_tracks": idx.n_tracks,
        "n_links": len(edges),
        "n_before_rejection": n_before,
        "groups_per_frame_max": int(present.sum(axis=1).max()) if T else 0,
        "frames_ranked": int(ranked_frames.size) if M > 1 else int(T),
        "group_votes": votes.tolist(),
    }
    return Labelling(Observations2D(camera_names, markers, frames, uv), track_labels, K, int(np.sum(gl < 0)),
                     int(drop.sum()) + n_conflict, spacing, details)



# ------------------------------------------------------------ calibration objects

def _batch_dlt(Xn, uvn):
    """Homogeneous DLT for many correspondences at once.

    Xn (P, K, 3) normalised object points, uvn (K, 2) normalised pixels -> P (P, 3, 4).
    The smallest eigenvector of AᵀA per candidate (batched ``eigh`` on 12 x 12).
    """
    A = dlt_design_matrix(Xn, uvn)
    AtA = np.einsum("pki,pkj->pij", A, A)
    _, vec = np.linalg.eigh(AtA)
    return vec[:, :, 0].reshape(len(Xn), 3, 4)


def _project_P(P, X):
    """P (..., 3, 4), X (N, 3) -> (..., N, 2) pixels and the third row (..., N)."""
    Xh = np.concatenate([X, np.ones((len(X), 1))], axis=1)
    h = np.einsum("...ij,nj->...ni", P, Xh)
    return h[..., :2] / h[..., 2:3], h[..., 2]


def _seeded_blobs(B, seed, names, seed_radius_px) -> dict:
    """``{point index: blob index}`` of the seeded control points (nearest blob to each click)."""
    fixed = {}
    for name, (u, v) in (seed or {}).items():
        if name not in names:
            raise MocapValueError(f"seed for unknown control point {name!r}; the object has {list(names)}")
        if len(B) == 0:
            raise MocapValueError("no blob found for the seeds")
        d = np.linalg.norm(B - [u, v], axis=1)
        if d.min() > seed_radius_px:
            raise MocapValueError(f"seed {name!r} at ({u:.1f}, {v:.1f}) px: no blob within {seed_radius_px:g} px")
        k = int(np.argmin(d))
        if k in fixed.values():
            raise MocapValueError(f"seed {name!r}: its nearest blob is already seeded as another point")
        fixed[names.index(name)] = k
    return fixed


def _candidate_assignments(fixed, N, K, max_candidates) -> np.ndarray:
    """(P, K) every assignment blob -> control point that keeps the seeds ``fixed``."""
    if K < 7:
        raise MocapValueError(
            f"{K} blobs found; telling {N} control points apart without an initial calibration needs at least 7 "
            "(or seed 6 points by hand)")
    if K > N:
        raise MocapValueError(
            f"{K} blobs found but the object has {N} points: hide reflections (ROI or mask), or give an initial "
            "calibration or 6 seeded points")
    free_pts = [i for i in range(N) if i not in fixed]
    free_blobs = [k for k in range(K) if k not in fixed.values()]
    n_cand = 1
    for i in range(len(free_blobs)):
        n_cand *= len(free_pts) - i
    if n_cand > max_candidates:
        raise MocapValueError(f"{n_cand} candidate labellings of {K} blobs: seed a few points by hand")
    perms = np.array(list(itertools.permutations(free_pts, len(free_blobs))), dtype=np.int64)
    perms = perms.reshape(-1, len(free_blobs))
    assign = np.empty((len(perms), K), dtype=np.int64)              # blob k -> point
    for i, k in fixed.items():
        assign[:, k] = i
    assign[:, free_blobs] = perms
    return assign


def _assignment_rms(assign, B, X, up, chunk: int = 20000) -> np.ndarray:
    """(P,) reprojection RMS px of each assignment's DLT; inf when it puts the object behind the
    camera or not upright (``up`` more than 45 degrees from image-up)."""
    T2, T3 = hartley_normalisation(B), hartley_normalisation(X)
    uvn = B @ T2[:2, :2].T + T2[:2, 2]
    Xn = X @ T3[:3, :3].T + T3[:3, 3]
    best_rms = np.full(len(assign), np.inf)
    for s in range(0, len(assign), chunk):                          # bounded memory
        a = assign[s:s + chunk]
        Pn = _batch_dlt(Xn[a], uvn)
        P = np.linalg.solve(T2, Pn) @ T3                             # denormalise (P, 3, 4)
        proj, w = _project_P(P, X)                                   # (P, N, 2), (P, N)
        obs = proj[np.arange(len(a))[:, None], a]                    # projected points of each blob
        rms = np.sqrt(np.mean(np.sum((obs - B[None]) ** 2, axis=-1), axis=1))
        sgn = np.sign(np.linalg.det(P[:, :, :3]))
        front = np.all(sgn[:, None] * w > 0, axis=1)
        c = X.mean(axis=0)
        scale = np.linalg.norm(X - c, axis=1).mean()
        ends, _ = _project_P(P, np.stack([c, c + 0.5 * scale * np.asarray(up, float) / np.linalg.norm(up)]))
        d = ends[:, 1] - ends[:, 0]
        upright = -d[:, 1] > np.abs(d[:, 0])
        best_rms[s:s + chunk] = np.where(front & upright, rms, np.inf)
    return best_rms


def label_control_points(
    blobs,
    object_points,
    *,
    names=None,
    seed=None,
    initial_dlt=None,
    up=(0.0, 0.0, 1.0),
    seed_radius_px: float = 15.0,
    match_radius_px: float = 15.0,
    max_candidates: int = 400_000,
) -> np.ndarray:
    """Say which blob is which control point of a calibration object, in one camera.

    Three ways, tried in this order:

    1. ``initial_dlt`` (e.g. the previous calibration of this camera): project the object
       and match blobs to the projections (:func:`scipy.optimize.linear_sum_assignment`,
       gated at ``match_radius_px``).
    2. ``seed`` with at least 6 points: a DLT from the seeded points, then as 1.
    3. Otherwise (fewer or no seeds) every assignment of the blobs to the points that keeps
       the seeds is tried (``N!/(N-K)!`` / seeds, batched): each gets a DLT and its
       reprojection RMS; assignments that put the object behind the camera (mirror images)
       or show the ``up`` axis more than 45° away from image-up are discarded, and the best
       one must beat every other by a factor 4 (and 0.5 px). A symmetric object (the cube)
       is only determined up to its rotations about ``up``: seed one point that is not on the
       vertical axis through the object's centre (e.g. the origin corner P1).

    Parameters
    ----------
    blobs : array_like, shape (K, 2)
        Blob centres, pixels.
    object_points : array_like, shape (N, 3)
        Control points, metres.
    names : sequence of str, length N, optional
        For seeds given by name and for messages (default ``P1 ..``).
    seed : dict, optional
        ``{name: (u, v)}`` approximate pixel positions of some points.
    initial_dlt : array_like, shape (11,), optional
    up : array_like, shape (3,)
        The object's vertical direction.

    Returns
    -------
    uv : ndarray, shape (N, 2)
        Pixel position of each control point; NaN where no blob was assigned.

    Raises
    ------
    MocapValueError
        Too few blobs (fewer than 7 without 6 seeds or an initial DLT), too many candidate
        assignments, a seed with no blob near it, or an ambiguous answer (asks for a seed).
    """
    from mocap.camera.dlt import project, solve_dlt

    B = np.asarray(blobs, dtype=float).reshape(-1, 2)
    X = np.asarray(object_points, dtype=float)
    N, K = len(X), len(B)
    names = tuple(names) if names is not None else tuple(f"P{i + 1}" for i in range(N))
    out = np.full((N, 2), np.nan)

    def match(dlt):
        proj = project(dlt, X)
        d = np.linalg.norm(proj[:, None] - B[None], axis=-1)
        cost = np.where(d <= match_radius_px, d, _BIG)
        r, c = linear_sum_assignment(cost)
        ok = cost[r, c] < _BIG
        res = np.full((N, 2), np.nan)
        res[r[ok], :] = B[c[ok]]
        return res

    if initial_dlt is not None:
        uv = match(np.asarray(initial_dlt, dtype=float))
        seen = np.isfinite(uv).all(axis=1)
        if seen.sum() >= 6:                         # refine once from all matched points
            uv = match(solve_dlt(X[seen], uv[seen]).dlt)
        return uv

    fixed = _seeded_blobs(B, seed, names, seed_radius_px)
    if len(fixed) >= 6:
        idx = np.array(list(fixed))
        return match(solve_dlt(X[idx], B[[fixed[i] for i in idx]]).dlt)
    assign = _candidate_assignments(fixed, N, K, max_candidates)
    best_rms = _assignment_rms(assign, B, X, up)
    order = np.argsort(best_rms)
    if not np.isfinite(best_rms[order[0]]):
        raise MocapValueError("no labelling of the blobs puts the object in front of the camera and upright; "
                              "check 'up' or seed points by hand")
    b0 = best_rms[order[0]]
    if len(order) > 1 and best_rms[order[1]] < max(4.0 * b0, 0.5):
        raise MocapValueError(
            f"the blobs fit several labellings of the control points equally well ({b0:.2f} and "
            f"{best_rms[order[1]]:.2f} px RMS; a symmetric object): seed one point by hand, e.g. {names[0]}")
    out[assign[order[0]]] = B                      # points without a blob stay NaN
    return out
