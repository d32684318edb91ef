"""`mocap sar identify`, `mocap sar tip-force` and the sar pipeline stage."""

import json
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from typer.testing import CliRunner

from mocap.cli import app
from mocap.pipeline.runner import load_pipeline, run_trial
from mocap.robot.sar import forward_kinematics, static_forces

REPO = Path(__file__).resolve().parents[1]
runner = CliRunner()
MASS, COM, L = 1.611, 0.115, 0.40
B = np.array([0.0, 0.0, 0.30])


def _poses(n=12, rng=None, horizontal=True, ab_max=0.33):
    rng = rng or np.random.default_rng(0)
    ab = np.linspace(0.12, ab_max, n)
    if horizontal:
        u = np.tile([0.0, 0.0, 1.0], (n, 1))
    else:
        tilt = rng.uniform(-0.25, 0.25, (n, 2))
        u = np.column_stack([np.sin(tilt[:, 0]), np.sin(tilt[:, 1]), np.ones(n)])
        u /= np.linalg.norm(u, axis=1, keepdims=True)
    A = B - ab[:, None] * u
    return A


def _samples_csv(path, A, F):
    df = pd.DataFrame(np.column_stack([A, np.tile(B, (len(A), 1)), F]),
                      columns=["ax_m", "ay_m", "az_m", "bx_m", "by_m", "bz_m", "fx_n", "fy_n", "fz_n"])
    df.to_csv(path, index=False)


def test_identify_round_trip(tmp_path):
    for horizontal, method in ((True, "regression"), (False, "lstsq")):
        A = _poses(horizontal=horizontal)
        F = static_forces(A, B, mass_kg=MASS, com_m=COM, L=L).sensor_force_n
        _samples_csv(tmp_path / "s.csv", A, F)
        r = runner.invoke(app, ["sar", "identify", str(tmp_path / "s.csv"), "--method", method])
        assert r.exit_code == 0, r.stderr
        out = json.loads(r.stdout)
        assert out["mass_kg"] == pytest.approx(MASS, rel=1e-10)
        assert out["com_m"] == pytest.approx(COM, rel=1e-10)
        assert out["sign_ok"] is True and out["residual_rms_n"] < 1e-9


def test_identify_propagates_a_given_sensor_noise(tmp_path):
    """--sensor-sd-n gives the SEs of the API's force_cov_n2 (sensor_noise_cov of that
    mounting), which on noise-free samples are finite although the residuals are zero."""
    from mocap.robot.sar import identify_inertial, sensor_noise_cov

    A = _poses(horizontal=False)
    F = static_forces(A, B, mass_kg=MASS, com_m=COM, L=L).sensor_force_n
    _samples_csv(tmp_path / "s.csv", A, F)
    for mount in ("Zhoriz", "Zvert"):
        r = runner.invoke(app, ["sar", "identify", str(tmp_path / "s.csv"), "--sensor-sd-n", "0.2,0.2,0.8",
                                "--sensor-mount", mount])
        assert r.exit_code == 0, r.stderr
        out = json.loads(r.stdout)
        want = identify_inertial(A, B, F, force_cov_n2=sensor_noise_cov(R_0S=mount, sigma_n=(0.2, 0.2, 0.8)))
        assert out["se_source"] == "force_cov" and out["mass_se_kg"] == pytest.approx(want.mass_se_kg, rel=1e-12)
        assert out["mass_se_kg"] > 1e-4
    for bad in (["--sensor-sd-n", "0.2,x"], ["--sensor-sd-n", "-1"], ["--sensor-sd-n", "1", "--sensor-mount", "up"]):
        r = runner.invoke(app, ["sar", "identify", str(tmp_path / "s.csv"), *bad])
        assert r.exit_code == 2 and "--sensor" in r.stderr and "Traceback" not in r.stderr


@pytest.mark.parametrize("case, fragment", [
    ("wrong_sign", "sign"),
    ("one_distance", "distance"),
    ("too_few", "pose"),
    ("vertical", "vertical"),
])
def test_identify_bad_inputs(tmp_path, case, fragment):
    A = _poses()
    F = static_forces(A, B, mass_kg=MASS, com_m=COM, L=L).sensor_force_n
    if case == "wrong_sign":
        F = -F
    elif case == "one_distance":
        A = np.tile(A[3], (len(A), 1))
        F = np.tile(F[3], (len(A), 1))
    elif case == "too_few":
        A, F = A[:1], F[:1]
    elif case == "vertical":
        A = A.copy()
        A[0] = B - [0.0, -0.2, 0.0]          # the stick stands vertical in pose 0
    _samples_csv(tmp_path / "s.csv", A, F)
    r = runner.invoke(app, ["sar", "identify", str(tmp_path / "s.csv")])
    assert r.exit_code == 2, r.stdout
    line = r.stderr.strip().splitlines()[-1]
    assert line.startswith("error: ") and "s.csv" in line and fragment in line.lower(), line


def test_identify_reports_missing_column(tmp_path):
    (tmp_path / "s.csv").write_text("ax_m,ay_m,az_m,bx_m,by_m,bz_m,fx_n,fy_n\n0,0,0,0,0,1,0,1\n")
    r = runner.invoke(app, ["sar", "identify", str(tmp_path / "s.csv")])
    assert r.exit_code == 2 and "field 'fz_n'" in r.stderr


def test_tip_force_round_trip(tmp_path):
    A = _poses(40, horizontal=False, ab_max=0.38)
    FD = np.tile([0.5, -7.0, 1.0], (len(A), 1))
    F = static_forces(A, B, mass_kg=MASS, com_m=COM, L=L, tip_force_n=FD).sensor_force_n
    _samples_csv(tmp_path / "traj.csv", A, F)
    (tmp_path / "id.json").write_text(json.dumps({"mass_kg": MASS, "com_m": COM}))
    for method in ("lstsq", "closed-form"):
        r = runner.invoke(app, ["sar", "tip-force", str(tmp_path / "traj.csv"), "--identification",
                                str(tmp_path / "id.json"), "--length-m", str(L), "--method", method])
        assert r.exit_code == 0, r.stderr
        out = pd.read_csv(tmp_path / "traj_tipforce.csv")
        ok = out.valid == 1
        # The last poses put the tip within the 5 cm margin of the support: flagged, not solved.
        near = L - np.linalg.norm(B - A, axis=1) < 0.05
        assert near.sum() >= 3 and np.array_equal(~ok, near) and ok.sum() > 20
        np.testing.assert_allclose(out.loc[ok, ["fdx_n", "fdy_n", "fdz_n"]], FD[ok], atol=1e-9)
        assert set(out.reason[~ok]) == {"tip_near_support"}


@pytest.mark.slow
def test_sar_stage_on_a_trial(copy_trial, tmp_path):
    trial = copy_trial()
    # the reconstruct stage off, so that the trial keeps a gap (frames without a pose, below)
    text = (REPO / "pipelines" / "sar-forces.toml").read_text()
    assert text.count("enabled = true") == 1
    (tmp_path / "sar-forces.toml").write_text(text.replace("enabled = true", "enabled = false"))
    res = run_trial(load_pipeline(tmp_path / "sar-forces.toml"), trial)
    assert res.status == "ok", res.reason
    j = pd.read_csv(trial / "out" / "sar_joints.csv")
    f = pd.read_csv(trial / "out" / "sar_forces.csv")
    q = json.loads((trial / "out" / "quality.json").read_text())
    ok = j.status != "missing"
    qs = j.loc[ok, ["q1_m", "q2_m", "q3_m", "q4_rad", "q5_rad"]].to_numpy()
    fk = forward_kinematics(qs, L=0.40, p_home=np.array(q["sar"]["p_home_m"]))
    # The SAR's joints put its U-joint at A and its tip at D, with the support on the stick.
    np.testing.assert_allclose(fk.point_a_m, j.loc[ok, ["ax_m", "ay_m", "az_m"]], atol=1e-9)
    np.testing.assert_allclose(fk.point_d_m, j.loc[ok, ["dx_m", "dy_m", "dz_m"]], atol=1e-9)
    Bsar = np.array(q["sar"]["support_m"])
    u = fk.tool_axis
    off = (Bsar - fk.point_a_m) - np.sum((Bsar - fk.point_a_m) * u, axis=1, keepdims=True) * u
    assert np.abs(off).max() < 1e-7                    # CSV values carry 9 significant digits
    # Static equilibrium: F_A + F_B + weight = 0 (no tip force), F_B perpendicular to the stick.
    fa = f.loc[ok, ["fa_x_n", "fa_y_n", "fa_z_n"]].to_numpy()
    fb = f.loc[ok, ["fb_x_n", "fb_y_n", "fb_z_n"]].to_numpy()
    np.testing.assert_allclose(fa + fb + [0.0, -1.611 * 9.81, 0.0], 0.0, atol=1e-6)
    assert np.abs(np.sum(fb * u, axis=1)).max() < 1e-6
    assert q["sar"]["mass_kg"] == 1.611
    # quasi_static is judged only where the inertial ratio was computed: 0 or 1 there, empty
    # elsewhere (frames without a pose or without an acceleration), never 1 by default.
    known = f.inertial_ratio.notna()
    assert f.quasi_static[known].isin([0, 1]).all() and f.quasi_static[~known].isna().all()
    assert (f.quasi_static[known] == (f.inertial_ratio[known] <= 0.1)).all()
    no_pose = f.fa_x_n.isna()
    assert no_pose.sum() > 0 and not known[no_pose].any()          # the synthetic trial has gaps
    assert q["sar"]["frames_quasi_static_unknown"] == int((~known).sum())


@pytest.mark.slow
def test_sar_stage_needs_its_parameters(copy_trial, tmp_path):
    trial = copy_trial()
    text = (REPO / "pipelines" / "sar-forces.toml").read_text().replace("mass_kg = 1.611\n", "")
    (tmp_path / "p.toml").write_text(text)
    res = run_trial(load_pipeline(tmp_path / "p.toml"), trial)
    assert res.status == "failed" and "mass_kg" in res.reason
    (trial / "trial.toml").write_text((trial / "trial.toml").read_text() + "\n[sar]\nmass_kg = 2.0\n")
    res = run_trial(load_pipeline(tmp_path / "p.toml"), trial)
    assert res.status == "ok", res.reason
    q = json.loads((trial / "out" / "quality.json").read_text())
    assert q["sar"]["mass_kg"] == 2.0
