"""Every reader of every input format, fed mutated real files.

A mutated file (truncated, bytes changed or flipped, spans deleted or repeated, header
words changed, numbers made huge or not numbers, lines dropped or swapped; tests/fuzz/
fuzzkit.py) gives a result or a :class:`~mocap.core.errors.MocapValueError` (an
InputFileError is one) whose message is one line naming the file, within 2 s (the profile's
deadline); never another exception. Seeds: the committed corpus (tests/data/fuzz_corpus/,
README.md there says where each file comes from), the project's own pipeline and robot
files, and real files of others read in place from /work/shared/data/real/ when present.
"""

from __future__ import annotations

import pytest
from hypothesis import given

from fuzzkit import memory_cap  # noqa: F401  (autouse fixture)
from fuzzkit import FUZZ, REPO, check_reader, corpus, mutants, real, seeds

POINTS2D = seeds(corpus("points2d.csv"))
XYPTS = seeds(corpus("xypts.csv"))
OBJECT = seeds(corpus("object.csv", "object_mm.csv") + [REPO / "mocap" / "data" / "cube_1m.csv"])
MARKERS3D_CSV = seeds(corpus("markers3d.csv", "markers3d_sd.csv"))
C3D = seeds(corpus("markers3d.c3d", "int_analog.c3d", "dec.c3d", "mips_analog.c3d")
            + real("c3d-org-samples/Sample01_Eb015pi.c3d", "c3d-org-samples/Sample01_Eb015pr.c3d",
                   "c3d-org-samples/Sample02_pc_real.c3d", "c3d-org-samples/ezc3d_BTS.c3d",
                   "ktk-tennis-serve-gaps/kinematics_tennis_serve_nan.c3d",
                   "pyomeca-markers-analogs/markers_analogs.c3d"))
TRC = seeds(corpus("markers3d.trc") + real("pyomeca-markers-analogs/markers.trc"))
TRIAL = seeds(corpus("trial.toml", "trial_full.toml"))
SESSION = seeds(corpus("session.toml"))
PIPELINES = seeds(sorted((REPO / "pipelines").glob("*.toml")))
CALIBRATION = seeds(corpus("calibration.json"))
COEFS = seeds(corpus("coefs.csv"))
ROBOTS = seeds([REPO / "mocap" / "data" / "rcm_robot.toml", REPO / "mocap" / "data" / "sar_robot.toml"])


def _file(tmp_path, mutant, name=None):
    path = tmp_path / (name or mutant.name)
    path.write_bytes(mutant.data)
    return path


@FUZZ
@given(m=mutants(POINTS2D))
def test_points2d(tmp_path, m):
    from mocap.io.points2d import read_points2d

    path = _file(tmp_path, m)
    check_reader(lambda p: read_points2d(p, require_frame=True), path)
    check_reader(read_points2d, path)          # a calibration's points2d.csv (frame optional)


@FUZZ
@given(m=mutants(XYPTS))
def test_xypts(tmp_path, m):
    from mocap.io.points2d import read_points2d

    path = _file(tmp_path, m)
    check_reader(lambda p: read_points2d(p, image_height_px=480.0, marker_names=["T1", "T2", "tip"]), path)


@FUZZ
@given(m=mutants(OBJECT))
def test_object_csv(tmp_path, m):
    from mocap.io.calibration import read_object

    check_reader(read_object, _file(tmp_path, m, "object.csv"))


@FUZZ
@given(m=mutants(MARKERS3D_CSV))
def test_markers3d_csv(tmp_path, m):
    from mocap.io.markers3d import read_markers3d, read_markers3d_input

    path = _file(tmp_path, m, "markers3d.csv")
    check_reader(read_markers3d_input, path)
    check_reader(lambda p: read_markers3d(p, rate_hz=100.0), path)


@FUZZ
@given(m=mutants(C3D, binary=True))
def test_markers3d_c3d(tmp_path, m):
    from mocap.io.c3d import read_c3d

    check_reader(read_c3d, _file(tmp_path, m, "markers3d.c3d"))


@FUZZ
@given(m=mutants(TRC))
def test_markers3d_trc(tmp_path, m):
    from mocap.io.opensim import read_trc

    check_reader(read_trc, _file(tmp_path, m, "markers3d.trc"))


@FUZZ
@given(m=mutants(TRIAL))
def test_trial_toml(tmp_path, m):
    from mocap.io.trial import read_trial

    folder = tmp_path / "trial_01"
    folder.mkdir(exist_ok=True)
    _file(folder, m, "trial.toml")
    check_reader(read_trial, folder, names=["trial.toml"])


@FUZZ
@given(m=mutants(SESSION))
def test_session_toml(tmp_path, m):
    from mocap.io.trial import read_session, read_trial

    path = _file(tmp_path, m, "session.toml")
    check_reader(read_session, path)
    folder = tmp_path / "trial_01"              # a trial inherits it
    folder.mkdir(exist_ok=True)
    check_reader(read_trial, folder, names=["session.toml"])


@FUZZ
@given(m=mutants(PIPELINES))
def test_pipeline_file(tmp_path, m):
    from mocap.pipeline.runner import load_pipeline

    check_reader(load_pipeline, _file(tmp_path, m))


@FUZZ
@given(m=mutants(CALIBRATION))
def test_calibration_json(tmp_path, m):
    from mocap.camera.cameraset import CameraSet

    check_reader(CameraSet.load, _file(tmp_path, m, "calibration.json"))


@FUZZ
@given(m=mutants(COEFS))
def test_dltdv_coefficients(tmp_path, m):
    from mocap.camera.cameraset import CameraSet

    path = _file(tmp_path, m, "coefs.csv")
    check_reader(lambda p: CameraSet.load(p, camera_names=["left", "right"], image_height_px=480.0), path)


@FUZZ
@given(m=mutants(ROBOTS))
def test_robot_toml(tmp_path, m):
    from mocap.io.robot import load_robot_config

    # the URDF named in the file is found beside it or, as here, among the shipped ones
    check_reader(load_robot_config, _file(tmp_path, m))


@pytest.mark.parametrize("group", ["POINTS2D", "XYPTS", "OBJECT", "MARKERS3D_CSV", "C3D", "TRC", "TRIAL", "SESSION",
                                   "PIPELINES", "CALIBRATION", "COEFS", "ROBOTS"])
def test_every_seed_reads(tmp_path, group):
    """The seeds themselves are valid files: each reader returns a result for every one, so
    the mutants start from files the reader accepts."""
    from mocap.camera.cameraset import CameraSet
    from mocap.io.c3d import read_c3d
    from mocap.io.calibration import read_object
    from mocap.io.markers3d import read_markers3d_input
    from mocap.io.opensim import read_trc
    from mocap.io.points2d import read_points2d
    from mocap.io.robot import load_robot_config
    from mocap.io.trial import read_session, read_trial
    from mocap.pipeline.runner import load_pipeline

    def trial(p):
        folder = p.parent / "t"
        folder.mkdir()
        (folder / "trial.toml").write_bytes(p.read_bytes())
        return read_trial(folder)

    readers = {"POINTS2D": read_points2d, "XYPTS": read_points2d, "OBJECT": read_object,
               "MARKERS3D_CSV": read_markers3d_input, "C3D": read_c3d, "TRC": read_trc, "TRIAL": trial,
               "SESSION": read_session, "PIPELINES": load_pipeline, "CALIBRATION": CameraSet.load,
               "COEFS": CameraSet.load, "ROBOTS": load_robot_config}
    named = globals()[group]
    assert named
    for i, (name, data) in enumerate(named):
        folder = tmp_path / str(i)
        folder.mkdir()
        path = folder / name
        path.write_bytes(data)
        assert readers[group](path) is not None, name


def test_corpus_is_small_and_documented():
    """Every seed file of tests/data/fuzz_corpus/ is under 50 kB and named in its README.md
    (which says where it comes from), and every file the README names is there."""
    import re

    from fuzzkit import CORPUS

    files = {p.name for p in CORPUS.iterdir() if p.is_file() and p.name not in ("README.md", "make_corpus.py")}
    readme = (CORPUS / "README.md").read_text(encoding="utf-8")
    listed = set(re.findall(r"^\| `([^`]+)` \|", readme, flags=re.M))
    assert files == listed, (files - listed, listed - files)
    for name in files:
        assert (CORPUS / name).stat().st_size < 50_000, name
