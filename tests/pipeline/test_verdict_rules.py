"""mocap.pipeline.verdict.trial_verdict on hand-made quality dicts: the thresholds docs/formats.md
("The verdict") states, what a rule does without its figures, and the reasons' wording."""

from __future__ import annotations

import pytest

from mocap.pipeline.verdict import trial_verdict


def _cams(medians, dropped=None, used=1000):
    dropped = dropped or [0] * len(medians)
    return {"triangulation": {"cameras": {f"cam{i + 1}": {"median_px": m, "n_used": used - d, "n_rejected": d}
                                          for i, (m, d) in enumerate(zip(medians, dropped))}}}


def test_nothing_to_judge_is_ok():
    assert trial_verdict({}) == ("ok", [])
    assert trial_verdict({"triangulation": {"skipped": "the trial holds 3D data"}}) == ("ok", [])


@pytest.mark.parametrize("median, verdict", [(2.9, "ok"), (3.1, "doubtful")])
def test_camera_median_three_times_the_others(median, verdict):
    assert trial_verdict(_cams([median, 1.0, 1.0, 1.0]))[0] == verdict


def test_camera_median_under_one_pixel_is_noise():
    """0.9 px against 0.1 px (nine times) is within digitising noise."""
    assert trial_verdict(_cams([0.9, 0.1, 0.1, 0.1]))[0] == "ok"


def test_two_cameras_cannot_say_which_is_wrong():
    assert trial_verdict(_cams([30.0, 1.0], dropped=[0, 0]))[0] == "ok"


@pytest.mark.parametrize("n, verdict", [(40, "ok"), (60, "doubtful")])
def test_camera_dropped_share_five_points_above_the_others(n, verdict):
    """40 of cam1's 1000 observations (4 %) or 60 (6 %) dropped, none elsewhere (no gross_errors
    section: the camera rule alone)."""
    v, reasons = trial_verdict(_cams([1.0] * 4, dropped=[n, 0, 0, 0]))
    assert v == verdict
    assert [r[:6] for r in reasons] == (["cam1: "] if verdict == "doubtful" else [])


@pytest.mark.parametrize("n, verdict", [(40, "ok"), (41, "doubtful")])
def test_gross_error_share_one_per_cent(n, verdict):
    """40 of 4000 observations is 1 % (ok), 41 above it."""
    q = _cams([1.0] * 4, dropped=[10, 10, 10, 10])
    q["triangulation"]["gross_errors"] = {"n_dropped": n}
    v, reasons = trial_verdict(q)
    assert v == verdict, reasons


def test_calibration_rms_ten_times_the_others():
    assert trial_verdict({"calibration": {"rms_px": {"a": 9.0, "b": 1.0, "c": 1.0}}})[0] == "ok"
    v, reasons = trial_verdict({"calibration": {"rms_px": {"a": 11.0, "b": 1.0, "c": 1.0}}})
    assert v == "doubtful" and reasons[0].startswith("a: calibration RMS 11.00 px")


def test_nearly_empty_reconstruction_and_marker():
    assert trial_verdict({"triangulation": {"reconstructed_share": 0.5}})[0] == "ok"
    assert trial_verdict({"triangulation": {"reconstructed_share": 0.49}})[0] == "doubtful"
    q = {"triangulation": {"reconstructed_share": 0.6, "markers": {"T1": {"reconstructed_share": 0.9},
                                                                     "T2": {"reconstructed_share": 0.3}}}}
    assert trial_verdict(q)[1] == ["marker T2: only 30.0 % of its frames triangulated (< 50 %)"]


def test_shaft_and_trocar_against_their_prediction():
    ok = {"shaft": {"filtered": {"sd_m": 2.9e-4, "sd_predicted_m": 1e-4}},
          "rcm": {"miss_rms_m": 2.9e-4, "miss_predicted_rms_m": 1e-4}}
    assert trial_verdict(ok) == ("ok", [])
    bad = {"shaft": {"filtered": {"sd_m": 3.1e-4, "sd_predicted_m": 1e-4}},
           "rcm": {"miss_rms_m": 3.1e-4, "miss_predicted_rms_m": 1e-4}}
    reasons = trial_verdict(bad)[1]
    assert [r.split(":")[0] for r in reasons] == ["shaft rigidity", "trocar miss 0.31 mm RMS, 3.1 x what the pixel noise predicts (0.10 mm)"]


def test_shaft_without_a_prediction_uses_two_millimetres():
    assert trial_verdict({"shaft": {"filtered": {"sd_m": 1e-3, "max_abs_dev_m": 0.0019}}})[0] == "ok"
    assert trial_verdict({"shaft": {"filtered": {"sd_m": 1e-3, "max_abs_dev_m": 0.0021}}})[0] == "doubtful"


def test_ratings_a_quarter_over():
    rating = {"voltage_v": 24.0, "max_speed_rad_s": 100.0}
    q = {"dynamics": {"ratings": {"phi1": rating, "s3": rating},
                      "drives": {"phi1": {"peak_speed_rad_s": 124.0}, "s3": {"peak_voltage_demand_v": 20.0}}}}
    assert trial_verdict(q) == ("ok", [])
    q["dynamics"]["drives"]["phi1"]["peak_speed_rad_s"] = 200.0
    q["dynamics"]["drives"]["s3"]["peak_voltage_demand_v"] = 36.0
    v, reasons = trial_verdict(q)
    assert v == "doubtful" and len(reasons) == 1
    assert "phi1 peak motor speed 200 rad/s, 2.00 x its rating max_speed_rad_s = 100" in reasons[0]
    assert reasons[0].endswith("(and 1 more)")


def test_an_older_quality_json_gets_the_verdict_of_its_figures():
    """An up-to-date trial whose quality.json predates verdicts: the runner judges its figures."""
    from mocap.pipeline.runner import _recorded_verdict

    assert _recorded_verdict({"triangulation": {"reconstructed_share": 0.2}})[0] == "doubtful"
    assert _recorded_verdict({"verdict": "ok", "verdict_reasons": [],
                              "triangulation": {"reconstructed_share": 0.2}}) == ("ok", [])


def test_a_camera_above_others_at_zero_is_doubtful_not_a_crash():
    """The others' figure 0.0 (a hand-written calibration.json) once raised ZeroDivisionError
    in the reason's wording, failing a trial whose outputs were computed."""
    verdict, reasons = trial_verdict({"calibration": {"rms_px": {"cam1": 0.0, "cam2": 0.0, "cam3": 1.5}}})
    assert verdict == "doubtful" and "cam3" in reasons[0] and "far above" in reasons[0]
    verdict, reasons = trial_verdict(_cams([4.0, 0.0, 0.0, 0.0]))
    assert verdict == "doubtful" and "cam1" in reasons[0] and "far above" in reasons[0]
