"""Every parameter a file may set goes through one check by its declared kind.

A value of the wrong type, in a pipeline file or in trial.toml, is one line on stderr
naming the file and the field, exit status 2, never an internal error or a silent pass
(audit s5 #7: ``idle_threshold_m_s = "0.01"`` gave a TypeError, ``max_gap_s = "0.2"``
passed in a pipeline file and was refused in trial.toml).
"""

from __future__ import annotations

import inspect
import json

import pytest
from helpers import invoke, pipeline_toml

from mocap.core.params import STEP_PARAMETERS
from mocap.pipeline.registry import STEPS
from mocap.pipeline.runner import TRIAL_OVERRIDES, TRIAL_TABLES

ALL_PARAMETERS = [(stage, key) for stage, params in STEP_PARAMETERS.items() for key in params]


def _wrong_values(kind):
    """TOML values of the wrong type for a kind: a number written as a string (or, where any
    string is fine, a number), and ``true`` unless the kind takes it."""
    wrong = ["1.5" if kind == "str" else '"0.2"']
    if "true" not in kind and "bool" not in kind:
        wrong.append("true")
    return wrong


CASES = [(stage, key, value) for stage, key in ALL_PARAMETERS for value in _wrong_values(STEP_PARAMETERS[stage][key])]


def _error_line(result):
    assert result.exit_code == 2, result.stdout + result.stderr
    lines = [ln for ln in result.stderr.splitlines() if ln.strip()]
    assert len(lines) == 1 and lines[0].startswith("error: "), result.stderr
    return lines[0]


def test_every_step_parameter_is_declared():
    assert set(STEP_PARAMETERS) == set(STEPS)
    for stage, step in STEPS.items():
        keyword = {p.name for p in inspect.signature(step).parameters.values() if p.kind is p.KEYWORD_ONLY}
        assert set(STEP_PARAMETERS[stage]) == keyword, stage


@pytest.mark.parametrize("stage, key, value", CASES)
def test_wrong_type_in_a_pipeline_file_is_one_line(tmp_path, stage, key, value):
    pipe = tmp_path / "bad.toml"
    pipe.write_text(pipeline_toml("bad", "derivatives", stage) + f"{key} = {value}\n")
    (tmp_path / "trial").mkdir()
    line = _error_line(invoke(["run", pipe, tmp_path / "trial"]))
    assert "bad.toml" in line and f"field 'stages[1].{key}'" in line and "expected" in line
    assert "internal error" not in line


#: trial.toml tables and keys that set step parameters: [sar], [dynamics], [metrics] (every
#: parameter of those stages) and the overrides [gaps] max_gap_s, [lowpass] cutoff_hz, order.
TRIAL_CASES = ([(stage, key, stage, key) for stage in TRIAL_TABLES for key in STEP_PARAMETERS[stage]]
               + [(stage, key, table, tkey) for (stage, key), (table, tkey, _) in TRIAL_OVERRIDES.items()])


@pytest.mark.parametrize("stage, key, table, tkey, value",
                         [(*c, v) for c in TRIAL_CASES for v in _wrong_values(STEP_PARAMETERS[c[0]][c[1]])])
def test_wrong_type_in_trial_toml_is_one_line(tmp_path, stage, key, table, tkey, value):
    pipe = tmp_path / "all.toml"
    pipe.write_text(pipeline_toml("all", *STEPS))
    trial = tmp_path / "trial"
    trial.mkdir()
    (trial / "trial.toml").write_text(f"[{table}]\n{tkey} = {value}\n")
    line = _error_line(invoke(["run", pipe, trial]))
    assert "trial.toml" in line and f"field '{table}.{tkey}'" in line and "expected" in line
    assert "internal error" not in line


def test_trial_toml_takes_what_the_pipeline_file_takes(tmp_path):
    """[lowpass] cutoff_hz = "auto" is accepted in trial.toml as in a pipeline file."""
    from mocap.io.trial import read_trial

    (tmp_path / "trial.toml").write_text('[lowpass]\ncutoff_hz = "auto"\norder = 2\n[gaps]\nmax_gap_s = 0\n')
    cfg = read_trial(tmp_path)
    assert (cfg.cutoff_hz, cfg.filter_order, cfg.max_gap_s) == ("auto", 2, 0.0)


def test_auto_cut_off_from_trial_toml_runs_winter(copy_trial, tmp_path):
    from helpers import CONDITIONING_STAGES, run_ok

    trial = copy_trial()
    text = (trial / "trial.toml").read_text()
    assert "cutoff_hz = 5.0" in text
    (trial / "trial.toml").write_text(text.replace("cutoff_hz = 5.0", 'cutoff_hz = "auto"'))
    pipe = tmp_path / "mini.toml"
    pipe.write_text(pipeline_toml("mini", *CONDITIONING_STAGES))
    run_ok(pipe, trial)
    lowpass = json.loads((trial / "out" / "quality.json").read_text())["lowpass"]
    assert lowpass["automatic"]["method"] == "Winter residual analysis"
    assert lowpass["cutoff_hz"] == lowpass["automatic"]["cutoff_hz"] != 5.0


@pytest.mark.parametrize("text", [
    'cutoff_hz = "auto"', "cutoff_hz = 6", 'short_segments = "keep"', "dual_pass_correction = true",
])
def test_good_values_still_load(tmp_path, text):
    from mocap.pipeline.runner import load_pipeline

    pipe = tmp_path / "ok.toml"
    pipe.write_text(pipeline_toml("ok", "lowpass") + text + "\n")
    load_pipeline(pipe)


@pytest.mark.parametrize("stage, text", [
    ("triangulate", "pixel_sd_px = [0.5, 0.6, 0.4, 0.5]"),    # one per camera (docs/uncertainty.md)
    ("lowpass", "order = 4.0"), ("fill", "order = 3.0"), ("fill", "neighbours = 8.0"),
    ("export", "formats = []"), ("export_markers", "formats = []"), ("metrics", "markers = []"),
])
def test_forms_the_stages_took_before_the_check_still_load(tmp_path, stage, text):
    """Values the stages accepted before the kinds were declared must keep loading (found in
    review: these were refused for a while)."""
    from mocap.pipeline.runner import load_pipeline

    pipe = tmp_path / "ok.toml"
    pipe.write_text(pipeline_toml("ok", stage) + text + "\n")
    load_pipeline(pipe)


def test_shipped_pipelines_pass_the_check():
    from pathlib import Path

    from mocap.pipeline.runner import load_pipeline

    files = sorted((Path(__file__).resolve().parents[2] / "pipelines").glob("*.toml"))
    assert files
    for f in files:
        load_pipeline(f)


def test_formats_md_lists_every_declared_parameter():
    from pathlib import Path

    text = (Path(__file__).resolve().parents[2] / "docs" / "formats.md").read_text(encoding="utf-8")
    rows = {ln.split("|")[1].strip(): ln for ln in text.splitlines() if ln.startswith("| ") and ln.count("|") == 3}
    for stage, params in STEP_PARAMETERS.items():
        if params:
            assert stage in rows, stage
            missing = [k for k in params if f"`{k}`" not in rows[stage]]
            assert not missing, (stage, missing)


def test_mocap_report_checks_metrics_markers_like_the_pipeline(copy_trial, tmp_path):
    from helpers import CONDITIONING_STAGES, run_ok

    trial = copy_trial()
    pipe = tmp_path / "mini.toml"
    pipe.write_text(pipeline_toml("mini", *CONDITIONING_STAGES))
    run_ok(pipe, trial)
    (trial / "out" / "metrics.json").unlink(missing_ok=True)
    with open(trial / "trial.toml", "a") as f:
        f.write('\n[metrics]\nmarkers = "T1"\n')
    line = _error_line(invoke(["report", trial]))
    assert "trial.toml" in line and "field 'metrics.markers'" in line and "list of names" in line


@pytest.mark.parametrize("value", ["-0.1", "-1e-9"])
def test_negative_tip_offset_is_refused_when_trial_toml_loads(tmp_path, value):
    """A tip behind the distal marker (issue 24: accepted, then an s3-limits failure in the
    dynamics stage that did not name trial.toml) is one line naming the file and the field,
    before any stage runs."""
    pipe = tmp_path / "all.toml"
    pipe.write_text(pipeline_toml("all", *STEPS))
    trial = tmp_path / "trial"
    trial.mkdir()
    (trial / "trial.toml").write_text(f'[tool]\nmarkers = ["T1", "T2"]\ntip_offset_m = {value}\n')
    line = _error_line(invoke(["run", pipe, trial]))
    assert "trial.toml" in line and "field 'tool.tip_offset_m'" in line and ">= 0" in line
    from mocap.core.errors import InputFileError
    from mocap.io.trial import read_trial

    with pytest.raises(InputFileError, match="tool.tip_offset_m"):
        read_trial(trial)
    (trial / "trial.toml").write_text('[tool]\ntip_offset_m = 0\n')      # the tip on the distal marker
    assert read_trial(trial).tip_offset_m == 0.0
