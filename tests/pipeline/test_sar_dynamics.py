"""The SAR through the pipeline: the dynamics stage's stick is the sar stage's stick."""

import numpy as np
import pandas as pd
import pytest

from helpers import CONDITIONING_STAGES, pipeline_toml, run_ok

G = 9.81


def _sar_pipeline(tmp_path):
    path = tmp_path / "sar-dynamics.toml"
    path.write_text(pipeline_toml("sar-dynamics", *CONDITIONING_STAGES, "rcm",
                                  ("sar", {"length_m": 0.40, "mass_kg": 1.611, "com_m": 0.115}),
                                  ("dynamics", {"robot": "sar", "method": "servo"})))
    return path


@pytest.mark.parametrize("stick", [None, (2.593, 0.103)], ids=["pipeline-stick", "trial-toml-stick"])
def test_sar_gravity_loads_are_the_statics_plus_the_carriages(copy_trial, tmp_path, stick):
    """torques.csv's gravity-only q1-q3 loads equal sar_forces.csv's F_A plus the weight of
    the carriages above each axis, also when trial.toml [sar] sets another stick than the
    robot file's (the case where the two tables used to disagree by up to 9.6 N)."""
    trial = copy_trial()
    if stick is not None:
        with open(trial / "trial.toml", "a") as f:
            f.write(f"\n[sar]\nmass_kg = {stick[0]}\ncom_m = {stick[1]}\n")
    run_ok(_sar_pipeline(tmp_path), trial)
    _assert_loads_match_statics(trial)
    if stick is not None:           # `mocap dynamics` on its own takes the stick of the run
        from helpers import invoke

        (trial / "out" / "torques.csv").unlink()
        result = invoke(["dynamics", trial, "--robot", "sar", "--no-simulate"])
        assert result.exit_code == 0, result.stdout + result.stderr
        _assert_loads_match_statics(trial)


def _assert_loads_match_statics(trial):
    from mocap.io.robot import load_robot_config

    out = trial / "out"
    torques, forces = pd.read_csv(out / "torques.csv"), pd.read_csv(out / "sar_forces.csv")
    both = torques.merge(forces, on="frame", suffixes=("", "_statics"))
    both = both[both.bridged == 0]
    assert len(both) > 0.9 * len(forces)
    masses = {link.name: link.mass_kg for link in load_robot_config("sar").links}
    # q2 lifts (Y0 up) its own carriage, the q3 carriage and the U-joint yoke; q1 and q3 are horizontal.
    lifted = (masses["carriage_y"] + masses["carriage_x"] + masses["ujoint_yoke"]) * G
    for load, statics, carriages in (("f_q1_gravity_n", "fa_z_n", 0.0), ("f_q2_gravity_n", "fa_y_n", lifted),
                                     ("f_q3_gravity_n", "fa_x_n", 0.0)):
        # sar_forces.csv holds 9 significant digits
        np.testing.assert_allclose(both[load] - carriages, both[statics], atol=1e-6, err_msg=load)
    for axis in "xyz":
        np.testing.assert_allclose(both[f"fb_{axis}_gravity_n"], both[f"fb_{axis}_n_statics"], atol=1e-6)
