"""Long occlusions and a moving trocar for the synthetic lab (mocap.synth.long_occlusions)."""

import numpy as np

from mocap.synth.lab import make_session
from mocap.synth.long_occlusions import trocar_displacement, with_long_occlusions, with_trocar_motion


def test_blind_windows_and_single_camera_stretches():
    base = make_session(seed=2, duration_s=20.0)
    s = with_long_occlusions(base, seed=2)
    t, t0 = s.trials[0], base.trials[0]
    assert s.params["long_occlusions"] == {"seed": 2}
    new = [w for w in t.windows if w not in t0.windows]
    blind = [w for w in new if not w.cameras_seeing]
    single = [w for w in new if w.cameras_seeing]
    n = t.n_frames
    assert sum(w.n_frames for w in blind) >= 0.10 * n
    assert all(0.3 - 1e-9 <= w.duration_s <= 2.0 + 1e-9 for w in blind)
    seen = t.visible.sum(axis=0)                                      # (T, M)
    for w in blind:
        m = t.markers.index(w.marker)
        assert (seen[w.frame_first:w.frame_last + 1, m] == 0).all()
    assert single
    for w in single:
        m = t.markers.index(w.marker)
        sl = slice(w.frame_first, w.frame_last + 1)
        c = s.cameras.names.index(w.cameras_seeing[0])
        assert (seen[sl, m] == 1).all() and t.visible[c, sl, m].all()
        assert np.isfinite(t.uv_px[c, sl, m]).all()
    # each stretch gives its markers different cameras: two observations, no triangulation
    by_frame = {}
    for w in single:
        by_frame.setdefault(w.frame_first, set()).add(w.cameras_seeing)
    assert all(len(v) == len(t.markers) for v in by_frame.values())
    # hidden samples are NaN; samples seen before keep their values
    assert np.isnan(t.uv_px[~t.visible]).all()
    kept = t.visible & t0.visible
    np.testing.assert_array_equal(t.uv_px[kept], t0.uv_px[kept])
    # deterministic
    np.testing.assert_array_equal(with_long_occlusions(base, seed=2).trials[0].uv_px, t.uv_px)


def test_moving_trocar_moves_the_tool_and_keeps_the_noise():
    base = make_session(seed=3, duration_s=5.0)
    s = with_trocar_motion(base, amplitude_m=0.003, seed=1)
    t, t0 = s.trials[0], base.trials[0]
    d = t.tool.positions_m - t0.tool.positions_m                     # the same shift for every marker
    np.testing.assert_allclose(d, np.broadcast_to(d[:, :1], d.shape), atol=1e-15)
    assert 0.001 < np.abs(d).max() < 0.003
    np.testing.assert_allclose(t.uv_px - t.uv_true_px, t0.uv_px - t0.uv_true_px, atol=1e-9, equal_nan=True)
    np.testing.assert_allclose(t.uv_true_px, s.cameras.project(t.tool.positions_m[:, :2]))
    # the derivatives are those of the displacement
    jets = trocar_displacement(np.linspace(0, 4, 4001), amplitude_m=0.003, rng=np.random.default_rng(0))
    np.testing.assert_allclose(np.gradient(jets[:, 0], 1e-3, axis=0)[1:-1], jets[1:-1, 1], atol=1e-7)
