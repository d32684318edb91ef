"""session.toml: the set-up every trial of a session inherits, overridden by trial.toml; the frame rule."""

import warnings

import numpy as np
import pytest
from helpers import rx, ry
from scipy.spatial.transform import Rotation

from mocap.core.errors import InputFileError, MocapWarning
from mocap.io.trial import read_trial
from mocap.pipeline.steps_robot import trial_rcm_frame
from mocap.robot import default_rcm_frame

R_SESSION = Rotation.from_euler("z", 30, degrees=True).as_matrix() @ default_rcm_frame()
R_TRIAL = Rotation.from_euler("z", -50, degrees=True).as_matrix() @ default_rcm_frame()


def _toml(R):
    return "[" + ", ".join("[" + ", ".join(repr(float(v)) for v in row) + "]" for row in R) + "]"


def _session(tmp_path, session_text=None, trial_text=None, name="trial_01"):
    trial = tmp_path / name
    trial.mkdir(parents=True, exist_ok=True)
    if session_text is not None:
        (tmp_path / "session.toml").write_text(session_text)
    if trial_text is not None:
        (trial / "trial.toml").write_text(trial_text)
    return trial


def test_without_session_toml_the_default_frame(tmp_path):
    cfg = read_trial(_session(tmp_path))
    assert cfg.frame_rotation is None and cfg.frame_from is None and cfg.session_file is None
    R, source, spread = trial_rcm_frame(cfg)
    assert source == "default" and spread is None
    np.testing.assert_array_equal(R, default_rcm_frame())
    assert cfg.trocar == "estimate" and cfg.trocar_from is None


def test_session_toml_is_inherited_and_trial_toml_overrides_it(tmp_path):
    session = f"[rcm]\nframe_rotation = {_toml(R_SESSION)}\ntrocar_m = [0.5, 0.5, 0.8]\n"
    plain = read_trial(_session(tmp_path, session, name="trial_01"))
    own = read_trial(_session(tmp_path, None, f"[rcm]\nframe_rotation = {_toml(R_TRIAL)}\n", name="trial_02"))
    est = read_trial(_session(tmp_path, None, '[rcm]\ntrocar_m = "estimate"\n', name="trial_03"))
    R1, s1, _ = trial_rcm_frame(plain)
    R2, s2, _ = trial_rcm_frame(own)
    assert (s1, s2) == ("session", "trial")
    np.testing.assert_allclose(R1, R_SESSION, atol=1e-15)
    np.testing.assert_allclose(R2, R_TRIAL, atol=1e-15)
    assert plain.session_file == tmp_path / "session.toml" and plain.setup_files[-1] == tmp_path / "session.toml"
    # the trocar likewise, key by key: trial_02 keeps the session's, trial_03 says estimate
    assert plain.trocar == own.trocar == (0.5, 0.5, 0.8) and own.trocar_from == "session"
    assert est.trocar == "estimate" and est.trocar_from == "trial"
    _, s3, _ = trial_rcm_frame(est)
    assert s3 == "session"
    # a frame given in the pipeline file wins over both
    R4, s4, _ = trial_rcm_frame(own, frame=np.eye(3).tolist())
    assert s4 == "pipeline" and np.array_equal(R4, np.eye(3))


@pytest.mark.parametrize("text, field, words", [
    ("[rcm]\nframe_rotaton = [[1,0,0],[0,1,0],[0,0,1]]\n", "rcm.frame_rotaton", "did you mean 'frame_rotation'"),
    ("[rcm]\nframe_rotation = [1, 0, 0]\n", "rcm.frame_rotation", "3 x 3"),
    ("[rcm]\ntrocar_m = [0.5, 0.5]\n", "rcm.trocar_m", "[x, y, z]"),
    ("[lowpass]\ncutoff_hz = 3\n", "lowpass", "takes: rcm"),
    ("rcm = 3\n", "rcm", "a table"),
])
def test_session_toml_keys_are_checked(tmp_path, text, field, words):
    trial = _session(tmp_path, text)
    with pytest.raises(InputFileError) as err:
        read_trial(trial)
    msg = str(err.value)
    assert "session.toml" in msg and f"'{field}'" in msg and words in msg, msg


def test_a_session_frame_that_is_no_rotation_names_session_toml(tmp_path):
    cfg = read_trial(_session(tmp_path, "[rcm]\nframe_rotation = [[1,0,0],[0,1,0],[0,0,-1]]\n"))
    with pytest.raises(Exception, match=r"session\.toml: field 'rcm.frame_rotation'.*reflection"):
        trial_rcm_frame(cfg)


def _directions(tilt_deg, amp_deg, seed, T=800):
    rng = np.random.default_rng(seed)
    base = Rotation.from_rotvec([np.radians(tilt_deg), 0, 0]).as_matrix()
    a, b = rng.uniform(-np.radians(amp_deg), np.radians(amp_deg), (2, T))
    return np.array([base @ rx(x) @ ry(y) @ [0, 0, -1.0] for x, y in zip(a, b)])


def test_the_data_frame_warns_when_poorly_determined(tmp_path):
    cfg = read_trial(_session(tmp_path))
    with pytest.warns(MocapWarning, match=r"poorly determined.*standard error over 8 blocks.*> 1 deg"):
        R, source, spread = trial_rcm_frame(cfg, frame="data", directions=_directions(3.0, 20.0, 1))
    assert source == "data" and spread["sd_deg"] > 5 and spread["tilt_deg"] < 5
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        R, source, spread = trial_rcm_frame(cfg, frame="data", directions=_directions(45.0, 1.0, 2))
    assert source == "data" and spread["sd_deg"] < 1.0
    with pytest.raises(Exception, match="needs the shaft directions"):
        trial_rcm_frame(cfg, frame="data")
    with pytest.raises(Exception, match="must be \"auto\", \"data\""):
        trial_rcm_frame(cfg, frame="mean")
