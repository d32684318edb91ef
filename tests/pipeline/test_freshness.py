"""A trial is "up-to-date" only when out/ is what the pipeline makes of the current inputs
(audit #3): inputs read from out/ are fingerprinted, and the standalone commands that
rewrite outputs (`mocap triangulate`, `mocap dynamics`) mark quality.json so that the next
`mocap run` redoes the trial and `mocap report` describes the files beside it."""

import json

import numpy as np
import pandas as pd
import pytest
from helpers import invoke, pipeline_toml

from mocap.pipeline.runner import load_pipeline, run_trial

#: No triangulate stage: the 3D data come from out/markers3d.csv (an earlier `mocap triangulate`).
FROM_OUT = pipeline_toml("from-out", "fill", "lowpass", "derivatives", "write_kinematics")

#: Through the RCM to the dynamics (with drives), no report.
TO_DYNAMICS = pipeline_toml("to-dynamics", "triangulate", "fill", "lowpass", "derivatives", "write_kinematics",
                            "rcm", "export", "dynamics")


def _ok(result):
    assert result.exit_code == 0, result.stdout + result.stderr
    return result


def _quality(trial):
    return json.loads((trial / "out" / "quality.json").read_text())


@pytest.fixture
def from_out(tmp_path):
    path = tmp_path / "from-out.toml"
    path.write_text(FROM_OUT)
    return load_pipeline(path)


def test_out_markers3d_read_as_input_is_fingerprinted(copy_trial, from_out):
    trial = copy_trial()
    _ok(invoke(["triangulate", trial]))
    assert run_trial(from_out, trial).status == "ok"
    assert run_trial(from_out, trial).status == "up-to-date"
    m3 = trial / "out" / "markers3d.csv"
    table = pd.read_csv(m3)
    table["x_m"] += 0.01                      # other 3D data in the file the pipeline reads
    table.to_csv(m3, index=False)
    res = run_trial(from_out, trial)
    assert res.status == "ok", res.reason
    # the kinematics are those of the file as it is now: measured samples are its positions
    k = pd.read_csv(trial / "out" / "kinematics.csv")
    k = k[k.status == "measured"].merge(table, on=["frame", "marker"], suffixes=("", "_3d"))
    assert len(k) > 100
    np.testing.assert_allclose(k.x_filled_m, k.x_m_3d, atol=1e-9)
    assert run_trial(from_out, trial).status == "up-to-date"


def test_triangulate_again_makes_the_trial_stale(copy_trial, from_out):
    """The audit's case: `mocap triangulate T --gross-error-px 1` after a run."""
    trial = copy_trial()
    _ok(invoke(["triangulate", trial]))
    assert run_trial(from_out, trial).status == "ok"
    r = _ok(invoke(["triangulate", trial, "--gross-error-px", "1"]))
    assert "quality.json" in r.stdout and "runs this trial again" in r.stdout
    q = _quality(trial)
    assert q["fingerprint"] is None
    assert q["changed_after_run"] == [{"command": "mocap triangulate", "options": {"gross_error_px": 1.0},
                                       "files": ["out/markers3d.csv", "out/triangulation.json"]}]
    # the triangulation section now describes the triangulation.json beside it
    assert q["triangulation"] == json.loads((trial / "out" / "triangulation.json").read_text())
    assert run_trial(from_out, trial).status == "ok"
    assert "changed_after_run" not in _quality(trial)


@pytest.mark.slow
def test_standalone_dynamics_makes_the_trial_stale_and_the_report_honest(copy_trial, tmp_path):
    trial = copy_trial()
    (tmp_path / "dyn.toml").write_text(TO_DYNAMICS)
    spec = load_pipeline(tmp_path / "dyn.toml")
    assert run_trial(spec, trial).status == "ok"
    out = trial / "out"
    torques_run = (out / "torques.csv").read_bytes()
    assert (out / "motors.csv").is_file()
    r = _ok(invoke(["dynamics", trial, "--no-simulate", "--reference", "smoothed"]))
    assert "removed" in r.stdout and "motors.csv" in r.stdout
    assert not (out / "motors.csv").exists()             # drives of the run would not match torques.csv
    q = _quality(trial)
    assert q["fingerprint"] is None
    assert q["changed_after_run"][-1]["command"] == "mocap dynamics"
    assert q["changed_after_run"][-1]["options"] == {"simulate": False, "reference": "smoothed"}
    assert "out/torques.csv" in q["changed_after_run"][-1]["files"]
    # the dynamics table of quality.json (what the report shows) is that of torques.csv now
    torques = pd.read_csv(out / "torques.csv")
    for joint, t in q["dynamics"]["torques"].items():
        col, peak = (f"tau_{joint}_nm", t["peak_nm"]) if "peak_nm" in t else (f"f_{joint}_n", t["peak_n"])
        assert peak == pytest.approx(np.nanmax(np.abs(torques[col])), rel=1e-6), joint
    assert not q["dynamics"].get("drives")
    r = _ok(invoke(["report", trial, "--html-only"]))
    page = (out / "report" / "report.html").read_text(encoding="utf-8")
    assert "Changed after the pipeline run: `mocap dynamics --no-simulate --reference smoothed`" in page
    # the next run is not "up-to-date": it redoes the trial and out/ is the pipeline's again
    res = run_trial(spec, trial)
    assert res.status == "ok", res.reason
    assert (out / "torques.csv").read_bytes() == torques_run and (out / "motors.csv").is_file()
    assert "changed_after_run" not in _quality(trial)
    assert run_trial(spec, trial).status == "up-to-date"


def test_report_html_only_removes_figure_pngs_of_an_earlier_report(copy_trial, from_out):
    from mocap.report import FIGURES, write_report

    trial = copy_trial()
    _ok(invoke(["triangulate", trial]))
    assert run_trial(from_out, trial).status == "ok"
    report = trial / "out" / "report"
    drawn = write_report(trial)
    assert len(drawn) > 2
    (report / "notes.txt").write_text("the user's own file\n")
    r = _ok(invoke(["report", trial, "--html-only"]))
    assert "removed" in r.stdout
    assert sorted(p.name for p in report.iterdir()) == ["notes.txt", "report.html"]
    page = (report / "report.html").read_text(encoding="utf-8")
    assert not any(f'src="{n}.png"' in page for n in FIGURES)    # the page needs no PNG file
    assert page.count('src="data:image/png;base64,') == len(drawn) - 1


def test_a_pipeline_report_without_png_removes_the_figures_of_an_earlier_run(copy_trial, tmp_path):
    """The report is published whole: a run whose report stage writes the page alone leaves
    no figure PNG of the earlier run beside it; a run that draws them keeps every one."""
    from helpers import CONDITIONING_STAGES, run_ok

    trial = copy_trial()
    pipes = {}
    for formats in (["png", "html"], ["html"]):
        path = tmp_path / f"report-{len(formats)}.toml"
        path.write_text(pipeline_toml("r", *CONDITIONING_STAGES, ("report", {"formats": formats})))
        pipes[len(formats)] = path
    run_ok(pipes[2], trial)
    drawn = sorted(p.name for p in (trial / "out" / "report").glob("*.png"))
    assert len(drawn) >= 4
    run_ok(pipes[2], trial, force=True)
    assert sorted(p.name for p in (trial / "out" / "report").glob("*.png")) == drawn
    run_ok(pipes[1], trial)
    assert list((trial / "out" / "report").glob("*.png")) == []
    assert (trial / "out" / "report" / "report.html").is_file()
