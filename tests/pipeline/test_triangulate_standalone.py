"""`mocap triangulate` on its own writes the files of the pipeline's triangulate stage
(docs/formats.md, `markers3d.csv`): the same bytes, SD columns included, and without them
with `--no-uncertainty` as with the stage's `uncertainty = false`."""

from __future__ import annotations

import json
import shutil

import pytest
from helpers import invoke, make_calibrated_session, pipeline_toml

from mocap.core.vocabulary import MARKERS3D_COLUMNS, MARKERS3D_SD_COLUMNS


@pytest.fixture(scope="module")
def trial(tmp_path_factory):
    root = tmp_path_factory.mktemp("standalone") / "s"
    make_calibrated_session(root, seed=11, duration_s=2.0)
    return root / "trial_01"


def _outputs(trial):
    out = trial / "out"
    files = ((out / "markers3d.csv").read_bytes(), json.loads((out / "triangulation.json").read_text()))
    shutil.rmtree(out)
    return files


def _standalone(trial, *options):
    r = invoke(["triangulate", trial, *options])
    assert r.exit_code == 0, r.stdout + r.stderr
    return _outputs(trial)


def _pipeline(trial, tmp_path, **params):
    spec = tmp_path / "tri.toml"
    spec.write_text(pipeline_toml("tri", ("triangulate", params) if params else "triangulate"))
    r = invoke(["run", spec, trial])
    assert r.exit_code == 0, r.stdout + r.stderr
    return _outputs(trial)


@pytest.mark.slow
@pytest.mark.parametrize("uncertainty", [True, False])
def test_standalone_triangulate_writes_the_pipeline_stages_files(trial, tmp_path, uncertainty):
    """Same trial folder, one after the other (both files name the calibration by its path):
    markers3d.csv byte-equal, triangulation.json equal."""
    alone = _standalone(trial, *([] if uncertainty else ["--no-uncertainty"]))
    staged = _pipeline(trial, tmp_path, **({} if uncertainty else {"uncertainty": False}))
    header = alone[0].split(b"\n", 1)[0].decode().split(",")
    assert header == list(MARKERS3D_COLUMNS) + (list(MARKERS3D_SD_COLUMNS) if uncertainty else [])
    assert alone[0] == staged[0]
    assert alone[1] == staged[1]
    assert ("uncertainty" in alone[1]) == uncertainty
