"""Shared test fixtures.

Real data sets live outside the repository, in ``../shared/data/real/`` beside the
checkout; tests that need them are skipped when the folder is absent.
"""

from __future__ import annotations

import os
import shutil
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


def _client_absent(reason: str):
    """Skip with the reason, or fail in CI (.ci/run sets MOCAP_REQUIRE_CLIENTS=1), where
    every client is installed and a skipped client test would hide a broken install."""
    if os.environ.get("MOCAP_REQUIRE_CLIENTS"):
        pytest.fail(f"MOCAP_REQUIRE_CLIENTS is set but {reason}", pytrace=False)
    pytest.skip(reason)


def client_module(name: str, install: str):
    """Import a Python client (``opensim``, ``c3d``) or skip: "<name> is not installed (<install>)"."""
    import importlib

    try:
        return importlib.import_module(name)
    except ImportError:
        _client_absent(f"the Python package {name!r} is not installed ({install})")


def client_program(names, install: str) -> str:
    """Path of the first of ``names`` on PATH (``octave-cli``, ``chromium``) or skip."""
    for name in names:
        path = shutil.which(name)
        if path:
            return path
    _client_absent(f"{' / '.join(names)} not on PATH ({install})")


@pytest.fixture
def real_data():
    """``real_data("vaila-dlt3d-8cam")`` -> Path, skipping when absent."""
    return real_data_path


@pytest.fixture(scope="session")
def calibrated_session(tmp_path_factory):
    """A synthetic session (2 trials of 12 s, seed 7) written to disk and calibrated.

    Tests must not modify it: copy a trial first (``copy_trial``) to change inputs.
    """
    from helpers import make_calibrated_session

    root = tmp_path_factory.mktemp("session") / "s"
    make_calibrated_session(root, seed=7, duration_s=12.0, n_trials=2)
    return root


@pytest.fixture
def copy_trial(calibrated_session, tmp_path):
    """Copy a trial of the calibrated session (with calib/ beside it) to a scratch folder."""
    from helpers import copy_trial_to

    def copy(name="trial_01"):
        return copy_trial_to(calibrated_session, tmp_path / "session", name)

    return copy


@pytest.fixture(scope="session")
def rcm_cfg():
    """The shipped RCM robot configuration (mocap/data/rcm_robot.toml)."""
    from mocap.io.robot import load_robot_config

    return load_robot_config("rcm")


@pytest.fixture(scope="session")
def sar_cfg():
    """The shipped SAR robot configuration (mocap/data/sar_robot.toml)."""
    from mocap.io.robot import load_robot_config

    return load_robot_config("sar")
