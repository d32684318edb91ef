"""Publication leaves out/ holding this run's outputs and the inputs it read (issue 23, item 2).

Files that an earlier run (or a standalone command it recorded) wrote and this run does not
are set aside in out/previous/, with one line naming them; a user's own files stay; the
report reads only the files of this run.
"""

import html
import json
import re
from pathlib import Path

import pytest
from helpers import CONDITIONING_STAGES, invoke, pipeline_toml, run_ok

from mocap.pipeline.runner import load_pipeline, run_trial

REPO = Path(__file__).resolve().parents[2]
SAR_FORCES = REPO / "pipelines" / "sar-forces.toml"
KINEMATICS = REPO / "pipelines" / "kinematics.toml"

#: What kinematics.toml reads from out/ on a trial with 2D data only: the 3D data of the
#: earlier triangulation and that triangulation's record.
READ_FROM_OUT = {"markers3d.csv", "triangulation.json"}


def _files(folder: Path) -> dict:
    """{path relative to folder: bytes} of every file under folder."""
    return {p.relative_to(folder).as_posix(): p.read_bytes() for p in sorted(folder.rglob("*")) if p.is_file()}


def _in_out(trial) -> dict:
    """The files of out/ outside out/previous/."""
    return {k: v for k, v in _files(trial / "out").items() if not k.startswith("previous/")}


def _quality(trial):
    return json.loads((trial / "out" / "quality.json").read_text())


def _listed(quality) -> set:
    return {Path(o).relative_to("out").as_posix() for o in quality["outputs"]}


def _files_row(page: str) -> list:
    """The names of the report's "files in out/" row."""
    m = re.search(r"<t[hd]>files in out/</t[hd]>\s*<td>([^<]*)</td>", page)
    assert m, "the summary lists the files in out/"
    return [n.strip() for n in m.group(1).split(",") if n.strip()]


def _assert_no_dynamics(page: str) -> None:
    """A page that shows no joints, no SAR and no dynamics: no figure, table or file of them;
    the only mention of torques is the reason the dynamics figure is left out."""
    page = html.unescape(page)
    for fig in ("joints", "dynamics", "sar"):
        assert f"id='fig-{fig}'" not in page, fig
    assert "No joints.csv" in page
    files = _files_row(page)
    assert not {"torques.csv", "motors.csv", "joints.csv", "sar_forces.csv", "sar_joints.csv"} & set(files), files
    reason = "no torques.csv (this trial's pipeline has no dynamics stage)"
    assert reason in page
    assert "torque" not in page.replace(reason, "").lower()


@pytest.fixture
def after_sar_forces(copy_trial):
    """A trial run through sar-forces.toml: (trial, its out/ files, its quality.json)."""
    trial = copy_trial()
    run_ok(SAR_FORCES, trial)
    return trial, _files(trial / "out"), _quality(trial)


@pytest.mark.slow
def test_kinematics_after_sar_forces_leaves_only_this_run_in_out(after_sar_forces):
    trial, earlier, earlier_quality = after_sar_forces
    assert {"joints.csv", "torques.csv", "motors.csv", "sar_forces.csv"} <= set(earlier)
    res = run_ok(KINEMATICS, trial)
    q = _quality(trial)
    out = _in_out(trial)
    # out/ holds what this run wrote and what it read, nothing else
    assert set(out) == _listed(q) | READ_FROM_OUT
    assert q["read_from_out"] == sorted(f"out/{n}" for n in READ_FROM_OUT)
    for name in READ_FROM_OUT:                       # inputs are never modified
        assert out[name] == earlier[name]
    # every other file of the earlier run is in out/previous/, byte for byte, with its record
    stale = sorted(set(earlier) - set(out) - {"quality.json"})
    assert {"joints.csv", "torques.csv", "motors.csv", "report/dynamics.png"} <= set(stale)
    previous = _files(trial / "out" / "previous")
    assert set(previous) == set(stale) | {"quality.json"}
    assert all(previous[n] == earlier[n] for n in stale)
    assert json.loads(previous["quality.json"]) == earlier_quality
    assert res.moved == stale
    # the report is of this run: no joints, SAR or dynamics of the earlier one
    _assert_no_dynamics((trial / "out" / "report" / "report.html").read_text(encoding="utf-8"))
    assert "markers3d.csv" in _files_row((trial / "out" / "report" / "report.html").read_text(encoding="utf-8"))


@pytest.mark.slow
def test_a_second_identical_run_sets_nothing_of_its_own_aside(after_sar_forces):
    trial, earlier, _ = after_sar_forces
    run_ok(KINEMATICS, trial)
    previous = _files(trial / "out" / "previous")
    res = run_trial(load_pipeline(KINEMATICS), trial)
    assert res.status == "up-to-date", res.reason          # the batch check still holds
    res = run_ok(KINEMATICS, trial, force=True)
    assert res.moved == []
    assert _files(trial / "out" / "previous") == previous   # only the earlier run's files
    q = _quality(trial)
    assert set(_in_out(trial)) == _listed(q) | READ_FROM_OUT
    assert not _listed(q) & {k for k in previous if k != "quality.json"}


@pytest.mark.slow
def test_mocap_run_names_the_files_set_aside_in_one_line(after_sar_forces):
    trial, earlier, _ = after_sar_forces
    r = invoke(["run", KINEMATICS, trial])
    assert r.exit_code == 0, r.stdout + r.stderr
    notes = [ln for ln in r.stderr.splitlines() if "out/previous/" in ln]
    assert len(notes) == 1, r.stderr
    assert notes[0].startswith(f"note: {trial}: moved ")
    for name in ("joints.csv", "torques.csv", "motors.csv", "report/dynamics.png"):
        assert name in notes[0]


@pytest.mark.slow
def test_standalone_report_reads_only_the_recorded_run(after_sar_forces):
    """`mocap report` after the kinematics run: a file out/ holds that the run did not record
    (a user's copy of the earlier torques.csv and joints.csv) is not read."""
    trial, earlier, _ = after_sar_forces
    run_ok(KINEMATICS, trial)
    out = trial / "out"
    for name in ("torques.csv", "joints.csv"):
        (out / name).write_bytes(earlier[name])
    r = invoke(["report", trial])
    assert r.exit_code == 0, r.stdout + r.stderr
    page = (out / "report" / "report.html").read_text(encoding="utf-8")
    for fig in ("joints", "dynamics", "sar"):
        assert f"id='fig-{fig}'" not in page, fig
    assert not (out / "report" / "joints.png").exists()


@pytest.mark.slow
def test_a_users_own_files_stay_and_are_not_read(copy_trial):
    """Files in out/ that no run recorded are left where they are, and the pipeline's report
    does not take them for outputs of the run."""
    trial = copy_trial()
    run_ok(SAR_FORCES, trial)
    out = trial / "out"
    joints = (out / "joints.csv").read_bytes()
    (trial / "kept.csv").write_bytes(joints)
    p = trial.parent / "to-kin.toml"
    p.write_text(pipeline_toml("to-kin", *CONDITIONING_STAGES, "report"))
    run_ok(p, trial)               # joints.csv of sar-forces set aside
    assert not (out / "joints.csv").exists()
    (out / "joints.csv").write_bytes(joints)        # the user's own, recorded by no run
    (out / "notes.txt").write_text("mine\n")
    res = run_ok(p, trial, force=True)
    assert res.moved == []
    assert (out / "joints.csv").read_bytes() == joints and (out / "notes.txt").read_text() == "mine\n"
    page = (out / "report" / "report.html").read_text(encoding="utf-8")
    assert "id='fig-joints'" not in page and "No joints.csv" in page


def test_a_standalone_commands_files_count_as_outputs_of_an_earlier_run(copy_trial, tmp_path):
    """`mocap triangulate` after a run rewrites markers3d.csv and triangulation.json and
    records them in quality.json: a later run that writes neither nor reads them sets them
    aside."""
    trial = copy_trial()
    (tmp_path / "tri.toml").write_text(pipeline_toml("tri", *CONDITIONING_STAGES))
    (tmp_path / "own3d.toml").write_text(pipeline_toml("own3d", *CONDITIONING_STAGES[1:]))
    run_ok(tmp_path / "tri.toml", trial)
    r = invoke(["triangulate", trial, "--gross-error-px", "1"])
    assert r.exit_code == 0, r.stdout + r.stderr
    out = trial / "out"
    rewritten = {n: (out / n).read_bytes() for n in ("markers3d.csv", "triangulation.json")}
    # the trial now holds 3D data of its own: the next run reads that, not out/markers3d.csv
    (trial / "markers3d.csv").write_bytes(rewritten["markers3d.csv"])
    (trial / "points2d.csv").rename(trial / "points2d.csv.off")
    res = run_ok(tmp_path / "own3d.toml", trial)
    assert res.moved == ["markers3d.csv", "triangulation.json"]
    assert {n: (out / "previous" / n).read_bytes() for n in rewritten} == rewritten
    assert "read_from_out" not in _quality(trial)


def test_previous_entries_of_the_same_name_are_replaced(tmp_path):
    """A file set aside replaces the out/previous/ file of the same name; other entries of
    out/previous/ stay; the earlier quality.json goes with the files; a user's file stays."""
    from mocap.pipeline.runner import _publish

    out = tmp_path / "t" / "out"
    (out / "previous" / "sub").mkdir(parents=True)
    (out / "previous" / "sub" / "old.csv").write_text("older\n")
    (out / "previous" / "b.csv").write_text("b of run 0\n")
    (out / "a.csv").write_text("a of run 1\n")
    (out / "b.csv").write_text("b of run 1\n")
    (out / "mine.txt").write_text("the user's\n")
    q1 = json.dumps({"outputs": ["out/a.csv", "out/b.csv", "out/quality.json"]})
    q2 = json.dumps({"outputs": ["out/a.csv", "out/quality.json"]})
    (out / "quality.json").write_text(q1)
    staging = out / ".staging-test"
    staging.mkdir()
    (staging / "a.csv").write_text("a of run 2\n")
    (staging / "quality.json").write_text(q2)
    assert _publish(staging, out) == ["b.csv"]
    assert _files(out) == {"a.csv": b"a of run 2\n", "mine.txt": b"the user's\n", "quality.json": q2.encode(),
                           "previous/b.csv": b"b of run 1\n", "previous/sub/old.csv": b"older\n",
                           "previous/quality.json": q1.encode()}
    assert not staging.exists()


def test_an_out_folder_without_a_record_sets_aside_mocaps_output_names_only(tmp_path):
    """No quality.json (only standalone commands wrote out/): files named as mocap's outputs
    (docs/formats.md) that this run does not write are an earlier run's; others stay."""
    from mocap.pipeline.runner import _publish

    out = tmp_path / "t" / "out"
    (out / "report").mkdir(parents=True)
    for name in ("markers3d.csv", "torques.csv", "notes.csv", "report/joints.png"):
        (out / name).write_text(f"{name} of before\n")
    staging = out / ".staging-test"
    staging.mkdir()
    (staging / "markers3d.csv").write_text("new\n")
    (staging / "quality.json").write_text("{}")
    assert _publish(staging, out) == ["report/joints.png", "torques.csv"]
    assert _files(out) == {"markers3d.csv": b"new\n", "notes.csv": b"notes.csv of before\n", "quality.json": b"{}",
                           "previous/torques.csv": b"torques.csv of before\n",
                           "previous/report/joints.png": b"report/joints.png of before\n"}


def test_nothing_stale_changes_nothing(copy_trial, tmp_path):
    """The default path: a run over an out/ of the same pipeline moves nothing and makes no
    out/previous/ (the demo's outputs stay byte-identical)."""
    trial = copy_trial()
    (tmp_path / "tri.toml").write_text(pipeline_toml("tri", *CONDITIONING_STAGES))
    assert run_ok(tmp_path / "tri.toml", trial).moved == []
    assert run_ok(tmp_path / "tri.toml", trial, force=True).moved == []
    assert not (trial / "out" / "previous").exists()
    assert "read_from_out" not in _quality(trial)


def test_a_file_named_previous_is_a_clear_error(tmp_path):
    from mocap.core.errors import InputFileError
    from mocap.pipeline.runner import _publish

    out = tmp_path / "t" / "out"
    out.mkdir(parents=True)
    (out / "previous").write_text("a file of the user's\n")
    (out / "b.csv").write_text("b of run 1\n")
    (out / "quality.json").write_text(json.dumps({"outputs": ["out/b.csv", "out/quality.json"]}))
    staging = out / ".staging-test"
    staging.mkdir()
    (staging / "quality.json").write_text("{}")
    with pytest.raises(InputFileError, match=r"previous: .*not a folder"):
        _publish(staging, out)
    assert (out / "b.csv").is_file() and (out / "previous").read_text() == "a file of the user's\n"


def _earlier_out(out: Path) -> dict:
    """An out/ of an earlier run: files a.csv, b.csv, report/x.png (recorded), a user's file."""
    files = {"a.csv": b"a of run 1\n", "b.csv": b"b of run 1\n", "report/report.html": b"page of run 1\n",
             "mine.txt": b"the user's\n",
             "quality.json": json.dumps({"outputs": ["out/a.csv", "out/b.csv", "out/report/report.html",
                                                     "out/quality.json"]}).encode()}
    for rel, body in files.items():
        (out / rel).parent.mkdir(parents=True, exist_ok=True)
        (out / rel).write_bytes(body)
    return files


def _stage(out: Path) -> Path:
    staging = out / ".staging-test"
    (staging / "sub").mkdir(parents=True)
    (staging / "a.csv").write_bytes(b"a of run 2\n")
    (staging / "sub" / "c.csv").write_bytes(b"c of run 2\n")
    (staging / "quality.json").write_bytes(b'{"outputs": ["out/a.csv", "out/sub/c.csv", "out/quality.json"]}')
    return staging


def test_a_publication_cut_short_loses_no_file(tmp_path, monkeypatch):
    """Cut the publication at every rename in turn (a kill): each file of the earlier run is
    then in out/ or in out/previous/, byte for byte, out/quality.json is still the earlier
    record, and the next publication ends where an uncut one does."""
    import os

    from mocap.pipeline import runner

    done = tmp_path / "uncut" / "out"
    earlier = _earlier_out(done)
    runner._publish(_stage(done), done)
    expected = _files(done)
    assert expected["previous/b.csv"] == earlier["b.csv"] and "a.csv" not in {k[9:] for k in expected if
                                                                             k.startswith("previous/")}
    real = os.replace
    cut = 0
    while True:
        out = tmp_path / f"cut{cut}" / "out"
        _earlier_out(out)
        staging = _stage(out)
        calls = []

        def replace(src, dst, calls=calls, cut=cut):
            if len(calls) == cut:
                raise KeyboardInterrupt("killed")
            calls.append(dst)
            real(src, dst)

        monkeypatch.setattr(runner.os, "replace", replace)
        try:
            runner._publish(staging, out)
            finished = True
        except KeyboardInterrupt:
            finished = False
        monkeypatch.setattr(runner.os, "replace", real)
        if finished:
            break
        now = _files(out)
        assert now["quality.json"] == earlier["quality.json"], cut
        for rel, body in earlier.items():
            assert now.get(rel) == body or now.get(f"previous/{rel}") == body or rel == "a.csv", (cut, rel)
        import shutil

        shutil.rmtree(staging)                 # the sweep of a dead run's staging folder
        runner._publish(_stage(out), out)      # the next run
        assert _files(out) == expected, cut
        cut += 1
    assert cut >= 5                            # every rename of the publication was cut once


def test_the_output_names_are_those_of_the_formats_table():
    """Without a record, the files taken for an earlier run's are exactly the top-level files
    of docs/formats.md's table "Outputs of a trial" (the report folder named apart)."""
    from mocap.io.published import OUTPUT_NAMES

    text = (REPO / "docs" / "formats.md").read_text(encoding="utf-8")
    table = text[text.index("## Outputs of a trial"):text.index("#### What `out/` holds after a run")]
    names = set()
    for line in table.splitlines():
        if line.startswith("| `"):
            names |= set(re.findall(r"`([^`/]+\.[a-z0-9]+)`", line.split("|")[1]))
    assert names - {"quality.json"} == set(OUTPUT_NAMES)
