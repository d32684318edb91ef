"""A trial's verdict from its quality figures: ``ok``, ``doubtful`` (with reasons) or ``failed``.

One pure function, :func:`trial_verdict`, reads the dict the runner writes as
``out/quality.json`` and says whether the trial's numbers can be used as they are. Each rule
looks at figures earlier stages already record; a rule whose figures are absent (a stage not
in the pipeline, 3D input without covariances) says nothing. ``failed`` is the runner's: the
trial raised an error. The thresholds are named below, each with the numbers it was set from
(clean synthetic sessions at 0.2-1 px of pixel noise, and the faults the rules are there to
catch: cam1's cube labels turned 90° about the cube, two corners swapped, ...).

Imports nothing of mocap: the report stage, the runner and the command line all call it.
"""

from __future__ import annotations

import math

OK, DOUBTFUL, FAILED = "ok", "doubtful", "failed"
VERDICTS = (OK, DOUBTFUL, FAILED)

# The numbers below: "clean" = 36 synthetic sessions (seeds 1-6; 0.2, 0.5 and 1 px of pixel
# noise; trials of 4 s and 8 s; four cameras), all ok; the faults are those of
# tests/pipeline/test_verdict.py on the 4 s trial of seed 1 (docs/formats.md, "The verdict").

#: A camera's median reprojection residual this many times the median of the other cameras'
#: medians is an outlier. Clean: largest ratio 1.71; cam1's cube labels turned 90° about the
#: cube: 11; two corners swapped for cam1: 3.6; cam1 at 4 px of noise among six cameras: 3.3
#: (among four, 2.5: least squares share one camera's error with the others).
CAMERA_MEDIAN_RATIO = 3.0
#: ... and only above this many pixels: a median below it is within digitising noise (clean
#: trials at 0.2, 0.5 and 1 px of noise: medians up to 0.34, 0.86 and 1.72 px), however it
#: compares with cameras that happen to be quieter.
CAMERA_MEDIAN_FLOOR_PX = 1.0
#: A camera whose share of observations dropped (gross errors, outlier rejection) exceeds the
#: median share of the other cameras by this much is an outlier. Clean trials drop none; the
#: 90° relabelling drops 59 % of cam1's observations (416 of 704); 12 % of cam1's
#: observations 60 px off: 13 %.
CAMERA_DROPPED_EXCESS = 0.05
#: A camera's calibration RMS this many times the median of the other cameras' is a bad
#: calibration of that camera. Eight cube corners leave 5 degrees of freedom, so the RMS of a
#: good camera varies by chance: clean largest ratio 1.84; two corners swapped for cam1: 490
#: (138.5 px against 0.28 px). The 90° relabelling fits exactly as well as the truth (1.17,
#: the clean calibration's): only the trial's data show it.
CALIBRATION_RMS_RATIO = 10.0
#: ... and only above this many pixels (the same floor as the trial's residuals).
CALIBRATION_RMS_FLOOR_PX = 1.0
#: Share of all observations dropped as gross errors above which the trial is doubtful. Clean
#: trials drop none; the 90° relabelling drops 14.8 % (418 of 2818), 3 % of every camera's
#: observations 60 px off 3.2 %, 0.3 % of them 0.3 % (ok). One per cent leaves room for the
#: occasional merged or mislabelled blob of a digitised video without letting a
#: systematically wrong camera pass (a quarter of its views among four cameras is 6 %).
GROSS_ERROR_SHARE_MAX = 0.01
#: The RMS distance of the trocar from the shaft lines this many times what the markers'
#: noise predicts (``rcm.miss_predicted_rms_m``). Clean: 1.10-1.79 (the low-pass's lag and
#: the calibration's error add a little to the noise); the tool carried ±6 mm at 0.5 Hz (a
#: moving trocar): 5.7; the 90° relabelling: 21; two corners swapped: 11.
TROCAR_MISS_RATIO = 3.0
#: The filtered shaft length's SD this many times what the markers' noise predicts
#: (``shaft.filtered.sd_predicted_m``). Clean: 1.06-1.60; T2 sliding ±3 mm along the shaft:
#: 6.5; the 90° relabelling: 8.0; two corners swapped: 6.7.
SHAFT_SD_RATIO = 3.0
#: Without a predicted SD (3D input without covariances): the papers' rigid-shaft check, the
#: filtered length within ±2 mm of its mean.
SHAFT_MAX_DEVIATION_M = 0.002
#: A drive figure (dynamics.json: voltage demand, peak and RMS torque, peak speed, currents)
#: above this many times its rating. Clean synthetic motions (peak tip speed 0.6 m/s, joints
#: right) reach 1.13 x a rating (peak motor speed; 8 of the 36 clean sessions exceed one): a
#: sizing finding, kept as a warning (``dynamics.exceeded``). Motors rated for a third of the
#: speed: 3.2.
RATING_RATIO_MAX = 1.25
#: A reconstruction (or one marker's) with fewer samples than this share is nearly empty. The
#: synthetic sessions reconstruct 90-96 % (3 % of the samples occluded per camera); three of
#: four cameras blind in 70 % of the frames: 24 %. A trial whose cameras see the tool in
#: fewer than half its frames cannot give a trustworthy trajectory or skill metric.
MIN_RECONSTRUCTED_SHARE = 0.5


def _num(x) -> bool:
    return isinstance(x, (int, float)) and not isinstance(x, bool) and math.isfinite(x)


def _median(values):
    v = sorted(values)
    n = len(v)
    return None if n == 0 else (v[n // 2] if n % 2 else 0.5 * (v[n // 2 - 1] + v[n // 2]))


def _d(x) -> dict:
    return x if isinstance(x, dict) else {}


def _camera_outliers(values: dict, ratio: float, floor: float):
    """(camera, value, the others' median) for each camera far above the others (>= 3 cameras)."""
    values = {c: v for c, v in values.items() if _num(v)}
    out = []
    if len(values) < 3:
        return out
    for c, v in values.items():
        others = _median([w for k, w in values.items() if k != c])
        if v > floor and v > ratio * others:
            out.append((c, v, others))
    return out


def _times(v: float, others: float) -> str:
    """'12 x' (how many times the others' figure), or 'far above' when theirs is 0."""
    return f"{v / others:.0f} x" if others > 0 else "far above"


def _camera_rules(q) -> list:
    reasons = []
    tri = _d(q.get("triangulation"))
    cams = {c: _d(v) for c, v in _d(tri.get("cameras")).items()}
    for c, v, others in _camera_outliers({c: v.get("median_px") for c, v in cams.items()},
                                         CAMERA_MEDIAN_RATIO, CAMERA_MEDIAN_FLOOR_PX):
        reasons.append(f"{c}: median reprojection residual {v:.2f} px, {_times(v, others)} the other cameras' "
                       f"({others:.2f} px): a wrong calibration or wrong marker labels of {c}")
    shares = {}
    for c, v in cams.items():
        used, dropped = v.get("n_used"), v.get("n_rejected")
        if _num(used) and _num(dropped) and used + dropped > 0:
            shares[c] = (dropped / (used + dropped), int(dropped), int(used + dropped))
    if len(shares) >= 3:
        for c, (share, n, total) in shares.items():
            others = _median([s for k, (s, _, _) in shares.items() if k != c])
            if share - others > CAMERA_DROPPED_EXCESS:
                reasons.append(f"{c}: {n} of its {total} observations ({100 * share:.0f} %) dropped as gross errors "
                               f"or outliers, the other cameras {100 * others:.1f} %: check {c}'s calibration and "
                               f"marker labels")
    cal = _d(_d(q.get("calibration")).get("rms_px"))
    for c, v, others in _camera_outliers(cal, CALIBRATION_RMS_RATIO, CALIBRATION_RMS_FLOOR_PX):
        reasons.append(f"{c}: calibration RMS {v:.2f} px, {_times(v, others)} the other cameras' ({others:.2f} px): "
                       f"check {c}'s control-point labels")
    return reasons


def _reconstruction_rules(q) -> list:
    reasons = []
    tri = _d(q.get("triangulation"))
    share = tri.get("reconstructed_share")
    if _num(share) and share < MIN_RECONSTRUCTED_SHARE:
        reasons.append(f"only {100 * share:.1f} % of the samples triangulated (< {100 * MIN_RECONSTRUCTED_SHARE:.0f} %)")
    else:       # one marker nearly empty is as bad for the tool (its shaft needs both)
        for m, rec in _d(tri.get("markers")).items():
            s = _d(rec).get("reconstructed_share")
            if _num(s) and s < MIN_RECONSTRUCTED_SHARE:
                reasons.append(f"marker {m}: only {100 * s:.1f} % of its frames triangulated "
                               f"(< {100 * MIN_RECONSTRUCTED_SHARE:.0f} %)")
    gross = _d(tri.get("gross_errors"))
    n = gross.get("n_dropped")
    total = sum(_d(v).get("n_used", 0) + _d(v).get("n_rejected", 0) for v in _d(tri.get("cameras")).values()
                if _num(_d(v).get("n_used", 0)) and _num(_d(v).get("n_rejected", 0)))
    if _num(n) and total > 0 and n / total > GROSS_ERROR_SHARE_MAX:
        reasons.append(f"{int(n)} of {int(total)} observations ({100 * n / total:.1f} %) dropped as gross errors "
                       f"(> {100 * GROSS_ERROR_SHARE_MAX:g} %)")
    return reasons


def _tool_rules(q) -> list:
    reasons = []
    filt = _d(_d(q.get("shaft")).get("filtered"))
    sd, pred = filt.get("sd_m"), filt.get("sd_predicted_m")
    if _num(sd) and _num(pred) and pred > 0:
        if sd > SHAFT_SD_RATIO * pred:
            reasons.append(f"shaft rigidity: the filtered shaft length varies by {1e3 * sd:.2f} mm SD, {sd / pred:.1f} x "
                           f"what the pixel noise predicts ({1e3 * pred:.2f} mm)")
    elif _num(filt.get("max_abs_dev_m")) and filt["max_abs_dev_m"] > SHAFT_MAX_DEVIATION_M:
        reasons.append(f"shaft rigidity: the filtered shaft length strays {1e3 * filt['max_abs_dev_m']:.1f} mm from "
                       f"its mean (> ±{1e3 * SHAFT_MAX_DEVIATION_M:g} mm)")
    rcm = _d(q.get("rcm"))
    miss, pred = rcm.get("miss_rms_m"), rcm.get("miss_predicted_rms_m")
    if _num(miss) and _num(pred) and pred > 0 and miss > TROCAR_MISS_RATIO * pred:
        reasons.append(f"trocar miss {1e3 * miss:.2f} mm RMS, {miss / pred:.1f} x what the pixel noise predicts "
                       f"({1e3 * pred:.2f} mm): the shaft lines do not pass through one point")
    return reasons


#: (drive figure, rating) pairs of dynamics.json that the ratings rule compares.
RATED_FIGURES = (("peak_voltage_demand_v", "voltage_v", "voltage demand", "V"),
                 ("peak_torque_nm", "peak_torque_nm", "peak motor torque", "N·m"),
                 ("rms_torque_nm", "continuous_torque_nm", "RMS motor torque", "N·m"),
                 ("peak_speed_rad_s", "max_speed_rad_s", "peak motor speed", "rad/s"),
                 ("peak_current_a", "peak_current_a", "peak current", "A"),
                 ("rms_current_a", "continuous_current_a", "RMS current", "A"))


def _dynamics_rules(q) -> list:
    """Drive figures above their ratings by more than RATING_RATIO_MAX (the smaller excesses
    stay warnings: the sizing finding of a trial whose data are sound)."""
    dyn = _d(q.get("dynamics"))
    ratings = _d(dyn.get("ratings"))
    worst = []
    for joint, rec in _d(dyn.get("drives")).items():
        rated = _d(ratings.get(joint))
        for fig, key, what, unit in RATED_FIGURES:
            value, limit = _d(rec).get(fig), rated.get(key)
            if _num(value) and _num(limit) and limit > 0 and value > RATING_RATIO_MAX * limit:
                worst.append((value / limit, f"{joint} {what} {value:.3g} {unit}, {value / limit:.2f} x its rating "
                                             f"{key} = {limit:.3g} {unit}"))
    if not worst:
        return []
    worst.sort(key=lambda w: -w[0])
    more = f" (and {len(worst) - 1} more)" if len(worst) > 1 else ""
    return [f"drive ratings exceeded by more than {100 * (RATING_RATIO_MAX - 1):.0f} %: {worst[0][1]}{more}"]


def trial_verdict(quality: dict) -> tuple:
    """``(verdict, reasons)`` of a trial that ran: ``("ok", [])`` or ``("doubtful", [reason, ...])``.

    Parameters
    ----------
    quality : dict
        The trial's quality figures, as ``out/quality.json`` holds them (sections
        ``calibration``, ``triangulation``, ``shaft``, ``rcm``, ``dynamics``; absent ones are
        not judged).

    Returns
    -------
    verdict : str
        ``"ok"`` or ``"doubtful"``.
    reasons : list of str
        One sentence per rule broken, cameras first; empty when ok.

    Examples
    --------
    >>> trial_verdict({"triangulation": {"reconstructed_share": 0.97}})
    ('ok', [])
    >>> trial_verdict({"triangulation": {"reconstructed_share": 0.1}})[1]
    ['only 10.0 % of the samples triangulated (< 50 %)']
    """
    q = _d(quality)
    reasons = _camera_rules(q) + _reconstruction_rules(q) + _tool_rules(q) + _dynamics_rules(q)
    return (DOUBTFUL if reasons else OK), reasons
