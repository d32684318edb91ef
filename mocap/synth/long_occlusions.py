"""Harder synthetic trials: long occlusions and a trocar that moves with the tissue.

Built on a :class:`~mocap.synth.lab.SyntheticSession`, these return a new session whose
trials lose more of their 2D observations (:func:`with_long_occlusions`) or whose tool
pivots about a moving point (:func:`with_trocar_motion`), for the reconstruction stage
(docs/equations.md §g.5):

* *blind windows*: one marker seen by no camera for 0.3-2 s;
* *single-camera stretches*: every marker seen by exactly one camera (a different camera
  per marker when there are enough), so that no marker can be triangulated although the
  frame has two or more 2D observations of the tool.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np

from mocap.core.errors import MocapValueError

from .lab import OcclusionWindow, SyntheticSession, _readonly


def long_occlusion_windows(rng: np.random.Generator, *, n_frames: int, rate_hz: float, markers, cameras,
                           blind_share: float = 0.12, blind_s=(0.3, 2.0), single_share: float = 0.08,
                           single_s=(0.3, 1.0), margin_s: float = 0.5, separation_s: float = 0.3):
    """Blind windows of one marker and single-camera stretches of every marker.

    Windows of ``blind_s`` (uniform) are drawn until they cover ``blind_share`` of the frames,
    each for one marker (in turn) seen by no camera; stretches of ``single_s`` until they cover
    ``single_share``, where each marker keeps one camera (markers take different cameras when
    there are enough). None of them overlaps another, and all keep ``margin_s`` from the ends
    and ``separation_s`` between them.

    Returns
    -------
    tuple of OcclusionWindow
        Sorted by first frame; a single-camera stretch is one window per marker (same frames,
        ``cameras_seeing`` its one camera).
    """
    markers, cameras = tuple(markers), tuple(cameras)
    margin, sep = int(round(margin_s * rate_hz)), int(round(separation_s * rate_hz))
    usable = n_frames - 2 * margin
    kinds = []
    for kind, share, span in (("blind", blind_share, blind_s), ("single", single_share, single_s)):
        target, total = int(round(share * n_frames)), 0
        lo, hi = max(1, int(round(span[0] * rate_hz))), max(1, int(round(span[1] * rate_hz)))
        while total < target:
            L = int(rng.integers(lo, hi + 1))
            kinds.append((kind, L))
            total += L
    order = rng.permutation(len(kinds))
    kinds = [kinds[i] for i in order]
    free = usable - sum(L for _, L in kinds) - max(len(kinds) - 1, 0) * sep
    if free < 0:
        raise MocapValueError(f"a trial of {n_frames} frames is too short for occlusions covering "
                              f"{blind_share + single_share:.0%} of it (with {margin_s:g} s margins and "
                              f"{separation_s:g} s between windows)")
    cuts = np.sort(rng.integers(0, free + 1, len(kinds)))
    gaps = np.diff(np.concatenate([[0], cuts]))
    windows, start, nb = [], margin, 0
    for i, ((kind, L), g) in enumerate(zip(kinds, gaps)):
        start += int(g) + (sep if i else 0)
        if kind == "blind":
            windows.append(OcclusionWindow(markers[nb % len(markers)], start, start + L - 1, (), float(rate_hz)))
            nb += 1
        else:
            pick = rng.permutation(len(cameras))
            for j, m in enumerate(markers):
                cam = cameras[int(pick[j % len(cameras)])]
                windows.append(OcclusionWindow(m, start, start + L - 1, (cam,), float(rate_hz)))
        start += L
    return tuple(sorted(windows, key=lambda w: (w.frame_first, w.marker)))


def with_long_occlusions(session: SyntheticSession, *, seed: int = 0, **window_options) -> SyntheticSession:
    """The session with :func:`long_occlusion_windows` added to every trial.

    Inside a window only its listed camera (if any) sees the marker; that camera sees it
    even where the random occlusions had hidden it (a fresh noisy observation of the same
    pixel noise SD). Everything else is the session's.

    Parameters
    ----------
    session : SyntheticSession
    seed : int
        Seed of the windows and of the fresh observations.
    **window_options
        Passed to :func:`long_occlusion_windows` (``blind_share``, ``blind_s``, ...).
    """
    rng = np.random.default_rng([seed, session.seed, 29])
    sd = float(session.params["pixel_noise_px"])
    cams = session.cameras.names
    trials = []
    for trial in session.trials:
        wins = long_occlusion_windows(rng, n_frames=trial.n_frames, rate_hz=trial.rate_hz, markers=trial.markers,
                                      cameras=cams, **window_options)
        vis = np.array(trial.visible, copy=True)
        uv = np.array(trial.uv_px, copy=True)
        for w in wins:
            m = trial.markers.index(w.marker)
            sl = slice(w.frame_first, w.frame_last + 1)
            for c, cam in enumerate(cams):
                if cam in w.cameras_seeing:
                    hidden = ~vis[c, sl, m]
                    fresh = trial.uv_true_px[c, sl, m] + rng.normal(0.0, sd, trial.uv_true_px[c, sl, m].shape)
                    uv[c, sl, m] = np.where(hidden[:, None], fresh, uv[c, sl, m])
                    vis[c, sl, m] = True
                else:
                    vis[c, sl, m] = False
        uv[~vis] = np.nan
        windows = tuple(sorted(trial.windows + wins, key=lambda w: (w.frame_first, w.marker)))
        trials.append(replace(trial, visible=_readonly(vis), uv_px=_readonly(uv), windows=windows))
    return replace(session, trials=tuple(trials), params={**session.params, "long_occlusions": dict(
        seed=seed, **window_options)})


def trocar_displacement(t, *, amplitude_m: float, freq_hz: float = 0.25, rng=None) -> np.ndarray:
    """A smooth displacement (T, 4, 3) of the trocar and its first three derivatives.

    Each axis is ``a_i sin(2π f_i t + φ_i)`` with ``f_i`` within ±30 % of ``freq_hz``, and
    the amplitudes chosen so that the largest excursion is about ``amplitude_m`` (breathing
    and tissue motion of a few mm).
    """
    rng = np.random.default_rng(0) if rng is None else rng
    t = np.asarray(t, dtype=float)
    f = freq_hz * rng.uniform(0.7, 1.3, 3)
    ph = rng.uniform(0, 2 * np.pi, 3)
    a = amplitude_m * rng.uniform(0.5, 1.0, 3) / np.sqrt(3)
    w = 2 * np.pi * f
    arg = w[None] * t[:, None] + ph[None]
    d = np.stack([a * np.sin(arg), a * w * np.cos(arg), -a * w**2 * np.sin(arg), -a * w**3 * np.cos(arg)], axis=1)
    return d


def with_trocar_motion(session: SyntheticSession, *, amplitude_m: float = 0.003, freq_hz: float = 0.25,
                       seed: int = 0) -> SyntheticSession:
    """The session with every trial's tool carried by a moving trocar.

    The whole tool (markers and tip) translates with :func:`trocar_displacement`, so the
    joints about the moving trocar are unchanged while the lab positions, the projections
    and the observations move (the observations keep their noise and visibility).
    ``tool.trocar_m`` stays the mean trocar; the displacement is in
    ``session.params["trocar_motion"]``.
    """
    rng = np.random.default_rng([seed, session.seed, 2929])
    trials = []
    for trial in session.trials:
        tool = trial.tool
        d = trocar_displacement(tool.time_s, amplitude_m=amplitude_m, freq_hz=freq_hz, rng=rng)
        tool = replace(tool, positions_m=_readonly(tool.positions_m + d[:, None, 0]),
                       velocities_m_s=_readonly(tool.velocities_m_s + d[:, None, 1]),
                       accelerations_m_s2=_readonly(tool.accelerations_m_s2 + d[:, None, 2]),
                       jerks_m_s3=_readonly(tool.jerks_m_s3 + d[:, None, 3]))
        M = len(tool.tool_markers)
        uv_true = session.cameras.project(tool.positions_m[:, :M])
        noisy = uv_true + (trial.uv_px - trial.uv_true_px)
        trials.append(replace(trial, tool=tool, uv_true_px=_readonly(uv_true), uv_px=_readonly(noisy)))
    return replace(session, trials=tuple(trials), params={**session.params, "trocar_motion": dict(
        amplitude_m=amplitude_m, freq_hz=freq_hz, seed=seed)})
