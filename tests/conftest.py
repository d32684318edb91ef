"""Shared test fixtures.

Real data sets live outside the repository, in ``../shared/data/real/`` beside the
checkout; tests that need them are skipped when the folder is absent.
"""

from __future__ import annotations

from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
REAL_DATA = REPO.parent / "shared" / "data" / "real"


def real_data_path(name: str) -> Path:
    """Folder of one real data set, or skip the calling test when it is absent."""
    path = REAL_DATA / name
    if not path.is_dir():
        pytest.skip(f"real data set {name!r} not found at {path}")
    return path


@pytest.fixture
def real_data():
    """``real_data("vaila-dlt3d-8cam")`` -> Path, skipping when absent."""
    return real_data_path


@pytest.fixture(scope="session")
def calibrated_session(tmp_path_factory):
    """A synthetic session (2 trials of 12 s, seed 7) written to disk and calibrated.

    Tests must not modify it: copy a trial first (``copy_trial``) to change inputs.
    """
    from mocap.synth.session import write_session
    from mocap.pipeline.steps_camera import calibrate_folder
    from mocap.synth.lab import make_session

    root = tmp_path_factory.mktemp("session") / "s"
    write_session(make_session(seed=7, duration_s=12.0, n_trials=2), root)
    calibrate_folder(root / "calib")
    return root


@pytest.fixture
def copy_trial(calibrated_session, tmp_path):
    """Copy a trial of the calibrated session (with calib/ beside it) to a scratch folder."""
    import shutil

    def copy(name="trial_01"):
        dst = tmp_path / "session"
        if not (dst / "calib").exists():
            shutil.copytree(calibrated_session / "calib", dst / "calib")
        shutil.copytree(calibrated_session / name, dst / name)
        return dst / name

    return copy
