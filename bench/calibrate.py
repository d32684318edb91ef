"""Wand bundle adjustment: refinement time and the accuracy table.

Run from the repository root:
``.venv/bin/python bench/calibrate.py [--seeds 1,2,3] [--calib-frames 1,10] [--no-timing]
[--wand-only 500,2000] [--no-cube]``.

* Timing: a 60 s, 100 Hz synthetic trial (4 cameras x 2 markers); the wand refinement with
  each model (wall and CPU seconds), against the cube-only calibration with its leave-one-out
  error measured in the same run (the baseline), target <= 30 s.
* Accuracy: per seed and distortion level (none, mild k1 = -0.1, strong k1 = +0.5), the tool
  markers' 3D RMS error (mm) of a 20 s trial triangulated with the cube-only DLT, the
  wand-refined DLT, the wand-refined Brown model and the true cameras; and the same after the
  best similarity onto the truth ("shape": the part the lab frame, fixed by the cube's 8
  corners, does not explain). ``*`` marks a wand DLT whose refinement the cube check rejected
  (the cube-only DLT is then kept); the last column is that check's p-value.
* Lab frame: per session, the RMS displacement over the tool's positions that the lab-frame
  error of the Brown refinement causes (its raw error against its shape error), beside the
  Cramér-Rao spread of that displacement: the 7-dof similarity fitted to the cube's pixels
  with the true cameras held fixed, its covariance from the pixel noise and the number of
  digitised cube frames (``--calib-frames``, averaged as ``mocap calibrate`` does); and the
  error of the true cameras registered on this session's own noisy cube pixels (the ML
  similarity), with the Brown refinement's error as a ratio to it: how close the wand comes
  to a perfect relative geometry placed in the lab by the same corners; and the same with a
  3D projective map (15 dof) in place of the similarity, the reference for the DLT.
* Criterion (issue 15, decided in issue 25): per session, the wand DLT within 1.05 x the true
  cameras registered by the projective map, the wand Brown within 1.05 x them registered by
  the similarity, each not worse than the cube-only DLT beyond the draw-to-draw spread (the
  SD over the seeds of one distortion level of the cube-only error / true cameras' error),
  and with ten or more cube frames within 1.05 x the raw true cameras; counted per model.
* Wand only (no cube, ``mocap.synth.wand``): the time of a 4-camera x 500-frame wand-only Brown
  calibration against the cube-only calibration in the same run (target <= 30 s), and per seed
  the tool markers' error against the true cameras placed in the lab by the same axis points
  (target <= 1.05), the shape ratio, and the wand score against the score the 0.5 px pixel noise
  predicts through the true cameras (``predicted_length_sd``).
"""

from __future__ import annotations

import argparse
import sys
import time
import warnings
from pathlib import Path

import numpy as np

# bench/ scripts must not shadow modules when run as scripts: drop bench/ from sys.path.
sys.path[:] = [p for p in sys.path if Path(p or ".").resolve() != Path(__file__).resolve().parent]
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from mocap.camera.bundle import Wand, bundle_adjust  # noqa: E402
from mocap.camera.calibration import calibrate_cameras  # noqa: E402
from mocap.synth import make_session  # noqa: E402

LEVELS = {"none": 0.0, "mild": -0.1, "strong": 0.5}


def true_cameras(s):
    return s.cameras.camera_set()


def errors_mm(cams, trial):
    """(raw RMS, RMS after the best similarity onto the truth), mm."""
    X = cams.triangulate(trial.uv_px).points_m.reshape(-1, 3)
    Y = trial.tool.positions_m[:, :2].reshape(-1, 3)
    ok = np.isfinite(X).all(axis=1)
    X, Y = X[ok], Y[ok]
    raw = np.sqrt(np.mean(np.sum((X - Y) ** 2, axis=1)))
    mx, my = X.mean(axis=0), Y.mean(axis=0)
    U, S, Vt = np.linalg.svd((Y - my).T @ (X - mx))
    D = np.diag([1.0, 1.0, np.sign(np.linalg.det(U @ Vt))])
    s = np.trace(np.diag(S) @ D) / np.sum((X - mx) ** 2)
    Z = s * (X - mx) @ (U @ D @ Vt).T + my
    return 1e3 * raw, 1e3 * np.sqrt(np.mean(np.sum((Z - Y) ** 2, axis=1)))


def _similarity(p, X):
    from scipy.spatial.transform import Rotation

    return np.exp(p[6]) * X @ Rotation.from_rotvec(p[:3]).as_matrix().T + p[3:6]


def frame_bound_mm(s, sigma_px, n_frames):
    """Cramér-Rao RMS displacement (mm) over the tool positions of the lab frame the cube can fix.

    The true cameras are held fixed; the unknown is the similarity (rotation, translation,
    log scale) that maps the cube into their frame, fitted to the cube's pixels.
    """
    from scipy.optimize import least_squares

    cams, X = true_cameras(s), s.object_points_m
    sol = least_squares(lambda p: (cams.project(_similarity(p, X)) - s.calib_uv_true_px).ravel(), np.zeros(7))
    cov = sigma_px**2 / n_frames * np.linalg.inv(sol.jac.T @ sol.jac)
    Y = s.trials[0].tool.positions_m[:, :2].reshape(-1, 3)
    h = 1e-7
    G = np.stack([(_similarity(h * e, Y) - _similarity(-h * e, Y)) / (2 * h) for e in np.eye(7)], axis=-1)
    return 1e3 * np.sqrt(np.mean(np.einsum("nij,jk,nik->n", G, cov, G)))


def registered_true_cameras_error_mm(s, trial):
    """Raw 3D RMS error (mm) of the true cameras registered on this session's noisy cube
    pixels: the ML similarity of the cube into the true cameras' frame, fitted to the
    digitised corners, defines the lab frame. No calibration from these corners can place
    the lab frame better on average; this is the error a perfect relative geometry leaves."""
    from scipy.optimize import least_squares
    from scipy.spatial.transform import Rotation

    cams, X = true_cameras(s), s.object_points_m
    p = least_squares(lambda p: (cams.project(_similarity(p, X)) - s.calib_uv_px).ravel(), np.zeros(7)).x
    Y = cams.triangulate(trial.uv_px).points_m.reshape(-1, 3)
    R = Rotation.from_rotvec(p[:3]).as_matrix()
    lab = np.exp(-p[6]) * (Y - p[3:6]) @ R           # the inverse similarity, row vectors
    truth = trial.tool.positions_m[:, :2].reshape(-1, 3)
    ok = np.isfinite(lab).all(axis=1)
    return 1e3 * np.sqrt(np.mean(np.sum((lab[ok] - truth[ok]) ** 2, axis=1)))


def _projective(p, X):
    """The 3D projective map with ``H = [[p0..p3], [p4..p7], [p8..p11], [p12, p13, p14, 1]]`` (15 dof)."""
    H = np.append(p, 1.0).reshape(4, 4) + np.diag([1.0, 1.0, 1.0, 0.0])
    Xh = np.column_stack([X, np.ones(len(X))]) @ H.T
    return Xh[:, :3] / Xh[:, 3:4]


def registered_true_cameras_projective_error_mm(s, trial):
    """As :func:`registered_true_cameras_error_mm` with a 3D projective map (15 dof) in place of
    the similarity: the true cameras registered on the noisy cube pixels the way an uncalibrated
    11-parameter DLT set can be (a DLT camera set is defined up to a projective map of space)."""
    from scipy.optimize import least_squares

    cams, X = true_cameras(s), s.object_points_m
    p = least_squares(lambda p: (cams.project(_projective(p, X)) - s.calib_uv_px).ravel(), np.zeros(15)).x
    H = np.append(p, 1.0).reshape(4, 4) + np.diag([1.0, 1.0, 1.0, 0.0])
    Y = cams.triangulate(trial.uv_px).points_m.reshape(-1, 3)
    Yh = np.column_stack([Y, np.ones(len(Y))]) @ np.linalg.inv(H).T
    lab = Yh[:, :3] / Yh[:, 3:4]
    truth = trial.tool.positions_m[:, :2].reshape(-1, 3)
    ok = np.isfinite(lab).all(axis=1)
    return 1e3 * np.sqrt(np.mean(np.sum((lab[ok] - truth[ok]) ** 2, axis=1)))


def criterion(rows, calib_frames):
    """Issue 15's criterion, as decided in issue 25, on the rows of one accuracy table.

    Per session: (a) the wand DLT within 1.05 x the true cameras registered on the same cube
    pixels by a projective map, the wand Brown within 1.05 x them registered by a similarity;
    (b) each wand model not worse than the cube-only DLT beyond the draw-to-draw spread of the
    bench (the SD over the sessions of one distortion level of the cube-only error as a ratio
    to the true cameras'); (c) with ten or more cube frames, within 1.05 x the raw true cameras.
    """
    print(f"\ncriterion ({calib_frames} cube frame(s)): ratio / bound, 'ok' or 'MISSED'")
    verdict = {"dlt": [], "brown": []}
    for level in LEVELS:
        lv = [r for r in rows if r["level"] == level]
        spread = float(np.std([r["cube"] / r["true"] for r in lv], ddof=1)) if len(lv) > 1 else 0.0
        for r in lv:
            cells = []
            for model, reg in (("dlt", r["reg_proj"]), ("brown", r["reg_sim"])):
                a = r[model] / reg
                b = (r[model] - r["cube"]) / r["true"]
                ok = a <= 1.05 and b <= spread
                text = f"{model}: {a:.3f}/1.05 reg, {b:+.3f}/{spread:.3f} vs cube"
                if calib_frames >= 10:
                    c = r[model] / r["true"]
                    ok = ok and c <= 1.05
                    text += f", {c:.3f}/1.05 true"
                verdict[model].append(ok)
                cells.append(text + (" ok" if ok else " MISSED"))
            print(f"{r['seed']:>4} {level:>7} | " + " | ".join(cells))
    for model, v in verdict.items():
        print(f"  wand {model}: criterion met on {sum(v)} of {len(v)} sessions")
    return verdict


def cube(s, loo=False):
    return calibrate_cameras(s.object_points_m, s.calib_uv_px, camera_names=s.cameras.names,
                             marker_names=s.object_names, leave_one_out=loo)


def timed(fn):
    w, c = time.perf_counter(), time.process_time()
    out = fn()
    return out, time.perf_counter() - w, time.process_time() - c


def timing():
    s = make_session(seed=1, duration_s=60.0)
    trial = s.trials[0]
    print(f"timing: 4 cameras x 2 markers x {trial.n_frames} frames (60 s at 100 Hz)")
    base, bw, bc = timed(lambda: cube(s, loo=True))
    print(f"  baseline, cube-only DLT with leave-one-out: {bw:.3f} s wall, {bc:.3f} s CPU")
    for model in ("dlt", "brown"):
        res, w, c = timed(lambda: bundle_adjust(base.cameras, s.object_points_m, s.calib_uv_px,
                                                [Wand(trial.name, trial.uv_px)], model=model))
        print(f"  wand {model:5s}: {w:6.2f} s wall, {c:6.2f} s CPU ({c / bc:.0f} x baseline CPU), "
              f"{res.extra['n_frames']} frames, {res.nfev} evaluations; target <= 30 s: "
              f"{'met' if w <= 30 else 'MISSED'}")
    res, w, c = timed(lambda: bundle_adjust(base.cameras, s.object_points_m, s.calib_uv_px,
                                            [Wand(trial.name, trial.uv_px)], model="brown", leave_one_out=True))
    print(f"  wand brown with leave-one-out: {w:6.2f} s wall, {c:6.2f} s CPU")


def accuracy(seeds, calib_frames=1):
    head = (f"{'seed':>4} {'distortion':>10} | {'cube DLT':>13} | {'wand DLT':>14} | {'wand brown':>13} | "
            f"{'true':>13} | ratios to true: cube, wand DLT, wand brown | lab frame mm: brown, CRB | "
            "length SD / predicted: DLT, brown | DLT cube check p | registered true mm, brown / it | "
            "true registered by a projective map mm, wand DLT / it | brown terms kept (Wald test)")
    print(f"\naccuracy ({calib_frames} digitised cube frame(s)): tool markers 3D RMS error, mm, raw / shape "
          "(after the best similarity)")
    print(head)
    rows = []
    for seed in seeds:
        for level, k1 in LEVELS.items():
            s = make_session(seed=seed, duration_s=20.0, distortion_k1=k1, calib_frames=calib_frames)
            trial = s.trials[0]
            c0 = cube(s).cameras
            wand = [Wand(trial.name, trial.uv_px)]
            n = np.full(s.calib_uv_px.shape[:2], calib_frames)
            e, flags, sd, p_dlt = [errors_mm(c0, trial)], [], [], None
            for model in ("dlt", "brown"):
                res = bundle_adjust(c0, s.object_points_m, s.calib_uv_px, wand, model=model, object_frames=n)
                e.append(errors_mm(res.cameras, trial))
                flags.append("*" if res.extra.get("rejected") else " ")
                w = res.wands[0]
                sd.append(w.length_sd_after_m / w.length_sd_predicted_m)
                p_dlt = res.extra["cube_check"]["p_value"] if model == "dlt" else p_dlt
                terms = res.extra.get("distortion_terms", []) if model == "brown" else None
            e.append(errors_mm(true_cameras(s), trial))
            t = e[-1][0]
            reg = registered_true_cameras_error_mm(s, trial)
            reg_p = registered_true_cameras_projective_error_mm(s, trial)
            cells = [f"{r:6.3f}/{sh:6.3f}" for r, sh in e]
            cells[1] += flags[0]
            frame = np.sqrt(max(e[2][0] ** 2 - e[2][1] ** 2, 0.0))
            print(f"{seed:>4} {level + f' {k1:+.1f}':>10} | {' | '.join(cells)} | "
                  f"{e[0][0] / t:.3f}, {e[1][0] / t:.3f}{flags[0]}, {e[2][0] / t:.3f} | "
                  f"{frame:.3f}, {frame_bound_mm(s, 0.5, calib_frames):.3f} | {sd[0]:.3f}, {sd[1]:.3f} | {p_dlt:.2g} | "
                  f"{reg:.3f}, {e[2][0] / reg:.3f} | projective {reg_p:.3f}, wand DLT / it {e[1][0] / reg_p:.3f} | "
                  f"brown terms {','.join(terms) or '-'}", flush=True)
            rows.append({"seed": seed, "level": level, "cube": e[0][0], "dlt": e[1][0], "brown": e[2][0],
                         "true": t, "reg_sim": reg, "reg_proj": reg_p, "brown_terms": terms})
    criterion(rows, calib_frames)
    return rows


def _wand_only(s, w, **kw):
    from mocap.camera.wand_init import parse_axes, wand_only_calibrate

    return wand_only_calibrate(w.uv_px, [w.image_size_px] * s.cameras.n_cameras, w.length_m,
                               axis_uv=w.axis_uv_px.mean(axis=1), axes=parse_axes(w.axes),
                               origin_m=w.axis_points_m[0], **kw)


def truth_on_axis_points(s, w):
    """The true cameras placed in the lab by their own triangulation of the axis pixels (the same
    rigid frame the wand-only calibration takes from them; the true cameras' scale is exact)."""
    from mocap.camera.wand_init import _reframed, axis_frame, parse_axes

    tc = true_cameras(s)
    P = tc.triangulate(w.axis_uv_px.mean(axis=1)[:, :, None]).points_m[:, 0]
    Rl, o = axis_frame(P, parse_axes(w.axes))
    return _reframed(tc, Rl, o - Rl @ w.axis_points_m[0])


def wand_only_timing(n_frames=500):
    """Four cameras x ``n_frames`` wand frames, wand-only Brown calibration, against the cube-only
    calibration (leave-one-out) of the same session in the same run; target <= 30 s."""
    from mocap.synth.wand import make_wand_calibration

    s = make_session(seed=1, duration_s=2.0)
    w = make_wand_calibration(s.cameras, seed=1, n_frames=n_frames)
    _, bw, bc = timed(lambda: cube(s, loo=True))
    res, ww, wc = timed(lambda: _wand_only(s, w, model="brown"))
    kept = ",".join(res.distortion_terms) or "none"
    print(f"\nwand only: 4 cameras x {n_frames} wand frames, Brown (k1 asked, kept: {kept}; the distortion test "
          f"and any redo included), {res.extra['nfev']} evaluations: "
          f"{ww:.2f} s wall, {wc:.2f} s CPU; baseline cube-only DLT with leave-one-out {bw:.3f} s wall, "
          f"{bc:.3f} s CPU ({ww / bw:.0f} x baseline wall, {wc / bc:.0f} x CPU); target <= 30 s: "
          f"{'met' if ww <= 30 else 'MISSED'}")


def wand_only_accuracy(seeds, n_frames=500, k1=0.0):
    """Wand-only Brown calibration against the true cameras registered on the same axis points."""
    from mocap.camera.bundle import predicted_length_sd
    from mocap.synth.wand import make_wand_calibration

    print(f"\nwand only, {n_frames} wand frames, k1 {k1:+.1f}: tool markers 3D RMS error, mm, raw / shape; "
          "ratio raw to the true cameras on the axis points (target <= 1.05); wand score, and what the "
          "0.5 px noise predicts through the true cameras")
    print(f"{'seed':>4} | {'wand brown':>13} | {'true on axes':>13} | ratio | shape ratio | score | predicted | "
          "ratio | dropped | terms | s wall")
    for seed in seeds:
        s = make_session(seed=seed, duration_s=10.0, distortion_k1=k1)
        w = make_wand_calibration(s.cameras, seed=seed, n_frames=n_frames)
        res, ww, _ = timed(lambda: _wand_only(s, w, model="brown"))
        trial = s.trials[0]
        ew, et = errors_mm(res.cameras, trial), errors_mm(truth_on_axis_points(s, w), trial)
        tc = true_cameras(s)
        ok = np.isfinite(res.lengths_m)
        X = tc.triangulate(np.where(ok[None, :, None, None], w.uv_px, np.nan)).points_m[ok]
        pred = 100.0 * predicted_length_sd(tc, X, w.uv_px[:, ok], w.pixel_noise_px) / w.length_m
        print(f"{seed:>4} | {ew[0]:6.3f}/{ew[1]:6.3f} | {et[0]:6.3f}/{et[1]:6.3f} | {ew[0] / et[0]:.3f} | "
              f"{ew[1] / et[1]:.3f} | {res.wand_score:.4f} | {pred:.4f} | {res.wand_score / pred:.3f} | "
              f"{len(res.dropped_frames)} | {','.join(res.distortion_terms) or '-':>5} | {ww:.1f}", flush=True)


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", default="1", help="comma-separated session seeds (default 1)")
    ap.add_argument("--calib-frames", default="1", help="comma-separated numbers of digitised cube frames "
                    "(default 1)")
    ap.add_argument("--no-timing", action="store_true")
    ap.add_argument("--wand-only", default="500", help="comma-separated wand frame counts of the wand-only "
                    "accuracy table (default 500; '' to leave it out)")
    ap.add_argument("--no-cube", action="store_true", help="leave out the cube + tool tables")
    args = ap.parse_args()
    warnings.simplefilter("ignore")
    if not args.no_timing:
        if not args.no_cube:
            timing()
        wand_only_timing()
    for n in [int(x) for x in args.wand_only.split(",") if x.strip()]:
        wand_only_accuracy([int(x) for x in args.seeds.split(",")], n)
    if args.no_cube:
        return
    for k in args.calib_frames.split(","):
        accuracy([int(x) for x in args.seeds.split(",")], int(k))


if __name__ == "__main__":
    main()
