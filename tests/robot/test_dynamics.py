"""Tests of mocap.dynamics and mocap.io.robot (robot models and inverse dynamics, equations.md §h.3).

Expected values come from independent routes: Pinocchio's CRBA + nonlinear effects vs RNEA,
finite differences of the potential energy (Pinocchio's and one written here from the
joint conventions of §f.1), the SAR model built programmatically by mocap.sar, and the
closed-form RCM forward kinematics of mocap.rcm.
"""

from __future__ import annotations

import re
import warnings

import numpy as np
import pytest

from mocap.robot import dynamics as dyn
from mocap.core.errors import InputFileError, MocapValueError
from mocap.io.robot import load_robot_config, shipped_robot_path
from helpers import rx, ry

G = 9.81
rng_seed = 20240611




def random_states(cfg, n, seed):
    """Joint states inside 90% of the limits, velocities and accelerations O(1)."""
    rng = np.random.default_rng(seed)
    lo = np.array([j.limits[0] for j in cfg.joints])
    hi = np.array([j.limits[1] for j in cfg.joints])
    mid, half = (lo + hi) / 2, 0.45 * (hi - lo)
    q = mid + half * rng.uniform(-1, 1, (n, len(lo)))
    return q, rng.normal(0, 1.0, q.shape), rng.normal(0, 2.0, q.shape)


def edit_config(tmp_path, name, old, new, *, count=1):
    """Copy a shipped TOML with one textual edit; returns the new path."""
    text = shipped_robot_path(name).read_text()
    assert text.count(old) >= count, f"fixture text {old!r} not in the shipped {name} TOML"
    text = text.replace(old, new, count)
    p = tmp_path / f"{name}_edited.toml"
    p.write_text(text)
    return p


# --------------------------------------------------------------------------------------
# shipped models
# --------------------------------------------------------------------------------------
def test_shipped_configurations_load(rcm_cfg, sar_cfg):
    assert rcm_cfg.joint_names == ["phi1", "phi2", "s3"]
    assert [j.kind for j in rcm_cfg.joints] == ["revolute", "revolute", "prismatic"]
    np.testing.assert_allclose(rcm_cfg.gravity_m_s2, [0, 0, G])
    assert rcm_cfg.joint("phi1").drive.gear_ratio == 100.0
    assert rcm_cfg.joint("s3").drive.gear_ratio == pytest.approx(2 * np.pi / 0.004)
    assert rcm_cfg.joint("s3").drive.efficiency == 0.8  # joint value overrides [defaults.drive]
    assert rcm_cfg.joint("phi1").drive.efficiency == 0.9
    assert [ln.mass_kg for ln in rcm_cfg.links] == [2.0, 1.0, 0.3]  # §h.3
    m = rcm_cfg.joint("phi1").drive.motor
    assert (m.torque_constant_nm_a, m.resistance_ohm, m.inductance_h, m.rotor_inertia_kgm2,
            m.viscous_friction_nms_rad) == (0.06, 0.8, 1.2e-3, 4e-5, 1e-5)
    p = rcm_cfg.joint("phi2").drive.pid
    assert (p.kp_v_rad, p.ti_s, p.td_s) == (8.0, 0.08, 0.004)
    assert sar_cfg.joint_names == ["q1", "q2", "q3", "q4", "q5"]
    assert [j.actuated for j in sar_cfg.joints] == [True, True, True, False, False]
    np.testing.assert_allclose(sar_cfg.gravity_m_s2, [0, -G, 0])


@pytest.mark.parametrize("name", ["rcm", "sar"])
def test_urdf_inertials_equal_the_toml_defaults(name):
    """The shipped URDF stays usable on its own: its <inertial> values are the TOML's."""
    import pinocchio as pin

    cfg = load_robot_config(name)
    raw = pin.buildModelFromXML(cfg.urdf_xml)
    built = dyn.build_robot(cfg).model
    for jid in range(1, raw.njoints):
        np.testing.assert_allclose(raw.inertias[jid].toDynamicParameters(),
                                   built.inertias[jid].toDynamicParameters(), atol=1e-12)
    np.testing.assert_allclose(raw.lowerPositionLimit, built.lowerPositionLimit, atol=1e-6)
    np.testing.assert_allclose(raw.upperPositionLimit, built.upperPositionLimit, atol=1e-6)


def test_toml_values_override_the_urdf(tmp_path, rcm_cfg):
    """Doubling every link mass in the TOML doubles the gravity torques (URDF unchanged)."""
    text = shipped_robot_path("rcm").read_text()
    text = text.replace("mass_kg = 2.0", "mass_kg = 4.0").replace("mass_kg = 1.0", "mass_kg = 2.0")
    text = text.replace("mass_kg = 0.3", "mass_kg = 0.6").replace('urdf = "rcm_robot.urdf"',
                                                                  f'urdf = "{shipped_robot_path("rcm").parent / "rcm_robot.urdf"}"')
    p = tmp_path / "heavy.toml"
    p.write_text(text)
    heavy = dyn.build_robot(load_robot_config(p))
    base = dyn.build_robot(rcm_cfg)
    q = np.array([0.3, -0.2, 0.12])
    g0 = base.gravity_torques(q)
    assert np.all(np.abs(g0) > 1e-3)
    np.testing.assert_allclose(heavy.gravity_torques(q), 2 * g0, rtol=1e-12)
    limits = heavy.model.upperPositionLimit
    np.testing.assert_allclose(limits, [j.limits[1] for j in rcm_cfg.joints])


def test_urdf_found_beside_the_toml_or_shipped(tmp_path):
    """A TOML copied elsewhere still finds the shipped URDF; a local URDF takes precedence."""
    p = tmp_path / "robot.toml"
    p.write_text(shipped_robot_path("rcm").read_text())
    assert load_robot_config(p).urdf_path == shipped_robot_path("rcm").parent / "rcm_robot.urdf"
    (tmp_path / "rcm_robot.urdf").write_text((shipped_robot_path("rcm").parent / "rcm_robot.urdf").read_text())
    assert load_robot_config(p).urdf_path == tmp_path / "rcm_robot.urdf"


# --------------------------------------------------------------------------------------
# rigid-body identities
# --------------------------------------------------------------------------------------
@pytest.mark.parametrize("name", ["rcm", "sar"])
def test_rnea_equals_mass_matrix_times_a_plus_nle(name):
    cfg = load_robot_config(name)
    robot = dyn.build_robot(cfg)
    q, v, a = random_states(cfg, 25, rng_seed)
    tau = robot.inverse_dynamics(q, v, a)
    for k in range(q.shape[0]):
        M = robot.mass_matrix(q[k])
        np.testing.assert_allclose(M, M.T, atol=1e-14)
        assert np.linalg.eigvalsh(M)[0] > 0
        expect = M @ a[k] + robot.nonlinear_effects(q[k], v[k])
        np.testing.assert_allclose(tau[k], expect, rtol=1e-11, atol=1e-11 * np.abs(expect).max())
    # and the forward dynamics inverts it
    np.testing.assert_allclose(robot.forward_dynamics(q[0], v[0], tau[0]), a[0], rtol=1e-9, atol=1e-9)


@pytest.mark.parametrize("name", ["rcm", "sar"])
def test_gravity_torques_are_the_gradient_of_potential_energy(name):
    cfg = load_robot_config(name)
    robot = dyn.build_robot(cfg)
    q, _, _ = random_states(cfg, 10, rng_seed + 1)
    g = robot.gravity_torques(q)
    h = 1e-6
    assert np.abs(g).max() > 0.1  # the test must see real torques
    for k in range(q.shape[0]):
        grad = np.empty(q.shape[1])
        for c in range(q.shape[1]):
            dq = np.zeros(q.shape[1])
            dq[c] = h
            grad[c] = (robot.potential_energy(q[k] + dq) - robot.potential_energy(q[k] - dq)) / (2 * h)
        # central difference: truncation O(h²) ~ 1e-12, round-off ~ eps·V/h ~ 1e-9
        np.testing.assert_allclose(g[k], grad, atol=1e-7)
        np.testing.assert_allclose(robot.inverse_dynamics(q[k], 0 * q[k], 0 * q[k]), g[k], atol=1e-12)


def test_rcm_axes_and_gravity_follow_the_rcm_convention(rcm_cfg):
    """Gravity torques equal the gradient of a potential written from §f.1 by hand.

    Yoke turns by Rx(φ1), carriage by Rx(φ1) Ry(φ2), the shaft origin is the tip s3 u;
    z_C points down, so V = -Σ m g e_z · p.
    """
    robot = dyn.build_robot(rcm_cfg)
    links = {ln.name: ln for ln in rcm_cfg.links}

    def potential(q):
        p1, p2, s3 = q
        R1, R2 = rx(p1), rx(p1) @ ry(p2)
        u = R2 @ [0, 0, 1]
        pts = {"yoke": R1 @ links["yoke"].com_m, "carriage": R2 @ links["carriage"].com_m,
               "shaft": s3 * u + R2 @ links["shaft"].com_m}
        return -sum(links[n].mass_kg * G * p[2] for n, p in pts.items())

    q, _, _ = random_states(rcm_cfg, 8, rng_seed + 2)
    h = 1e-6
    for qk in q:
        grad = [(potential(qk + h * e) - potential(qk - h * e)) / (2 * h) for e in np.eye(3)]
        np.testing.assert_allclose(robot.gravity_torques(qk), grad, atol=1e-7)
        assert robot.potential_energy(qk) == pytest.approx(potential(qk) - potential(np.zeros(3)) +
                                                           robot.potential_energy(np.zeros(3)), abs=1e-10)


def test_rcm_shaft_frame_is_the_tool_tip(rcm_cfg):
    """The URDF's shaft link sits at the tip P = C + s3 u of mocap.rcm's forward kinematics."""
    import pinocchio as pin

    from mocap import robot as rcm
    robot = dyn.build_robot(rcm_cfg)
    model, data = robot.model, robot.data
    fid = model.getFrameId("shaft", pin.FrameType.BODY)
    q, _, _ = random_states(rcm_cfg, 6, rng_seed + 3)
    tip, u = rcm.forward_kinematics(q[:, 0], q[:, 1], q[:, 2], trocar_m=np.zeros(3), R_lab_rcm=np.eye(3))
    for k, qk in enumerate(q):
        pin.framesForwardKinematics(model, data, qk)
        M = data.oMf[fid]
        np.testing.assert_allclose(M.translation, tip[k], atol=1e-14)
        np.testing.assert_allclose(M.rotation[:, 2], u[k], atol=1e-14)


def _write_sar_stick_only(folder):
    """``folder/sar_stick_only.toml``: the shipped SAR with massless, inertia-free carriages and
    yoke (only the stick keeps its mass); returns the path."""
    text = shipped_robot_path("sar").read_text()
    for m in ("4.0", "2.5", "1.5", "0.2"):
        text = text.replace(f"mass_kg = {m}", "mass_kg = 0.0")
    for inertia in ("[0.02, 0.02, 0.02]", "[0.01, 0.01, 0.01]", "[0.005, 0.005, 0.005]", "[0.0001, 0.0001, 0.0001]"):
        text = text.replace(f"inertia_kgm2 = {inertia}", "inertia_kgm2 = [0.0, 0.0, 0.0]")
    p = folder / "sar_stick_only.toml"
    p.write_text(text)
    return p


def test_sar_urdf_matches_the_programmatic_sar_model(tmp_path):
    """With massless carriages, the SAR URDF reproduces mocap.sar.build_pinocchio_model."""
    from mocap.robot import sar
    cfg = load_robot_config(_write_sar_stick_only(tmp_path))
    assert [ln.mass_kg for ln in cfg.links] == [0.0, 0.0, 0.0, 0.0, 1.611]
    robot = dyn.build_robot(cfg)
    stick = cfg.links[-1]
    ref = sar.build_pinocchio_model(L=0.40, mass_kg=stick.mass_kg, com_m=stick.com_m[0],
                                    inertia_com_kgm2=stick.inertia_kgm2, g=G)
    import pinocchio as pin

    rdata = ref.createData()
    q, v, a = random_states(cfg, 15, rng_seed + 4)
    tau = robot.inverse_dynamics(q, v, a)
    for k in range(q.shape[0]):
        np.testing.assert_allclose(tau[k], pin.rnea(ref, rdata, q[k], v[k], a[k]), atol=1e-12)
    # frame conventions: the manipulator link origin is A and its x axis the stick (§b.2)
    fk = sar.forward_kinematics(q, L=0.40)
    fid = robot.model.getFrameId("manipulator", pin.FrameType.BODY)
    for k in range(q.shape[0]):
        pin.framesForwardKinematics(robot.model, robot.data, q[k])
        M = robot.data.oMf[fid]
        np.testing.assert_allclose(M.translation, fk.point_a_m[k], atol=1e-14)
        np.testing.assert_allclose(M.rotation[:, 0], fk.tool_axis[k], atol=1e-14)


# --------------------------------------------------------------------------------------
# run_dynamics
# --------------------------------------------------------------------------------------
def rcm_trajectory(duration=2.0, rate=100.0):
    t = np.arange(0, duration + 1e-9, 1 / rate)
    w = 2 * np.pi * 0.5
    cols = {"frame": np.arange(t.size) + 10, "time_s": t}
    amps = {"phi1_rad": 0.3, "phi2_rad": -0.2, "s3_m": 0.03}
    for name, amp in amps.items():
        off = 0.1 if name == "s3_m" else 0.0
        cols[name] = off + amp * np.sin(w * t)
        cols[name + "_s"] = amp * w * np.cos(w * t)
        cols[name + "_s2"] = -amp * w * w * np.sin(w * t)
    cols["status"] = np.array(["measured"] * t.size)
    return cols


def test_run_dynamics_inverse_dynamics_tables(rcm_cfg):
    import pandas as pd

    J = pd.DataFrame(rcm_trajectory())
    torques, motors, summary = dyn.run_dynamics(J, rcm_cfg, simulate=False)
    assert list(torques.columns) == ["frame", "time_s", "tau_phi1_nm", "tau_phi2_nm", "f_s3_n",
                                     "tau_phi1_gravity_nm", "tau_phi2_gravity_nm", "f_s3_gravity_n", "status"]
    assert list(motors.columns) == ["frame", "time_s"]
    np.testing.assert_array_equal(torques.status, J.status)  # the frame's status is carried
    np.testing.assert_array_equal(torques.frame, J.frame)
    robot = dyn.build_robot(rcm_cfg)
    k = 57
    q = J.loc[k, ["phi1_rad", "phi2_rad", "s3_m"]].to_numpy(float)
    v = J.loc[k, ["phi1_rad_s", "phi2_rad_s", "s3_m_s"]].to_numpy(float)
    a = J.loc[k, ["phi1_rad_s2", "phi2_rad_s2", "s3_m_s2"]].to_numpy(float)
    np.testing.assert_allclose(torques.loc[k, ["tau_phi1_nm", "tau_phi2_nm", "f_s3_n"]].to_numpy(float),
                               robot.mass_matrix(q) @ a + robot.nonlinear_effects(q, v), rtol=1e-10)
    np.testing.assert_allclose(torques.loc[k, ["tau_phi1_gravity_nm", "tau_phi2_gravity_nm", "f_s3_gravity_n"]].to_numpy(float),
                               robot.gravity_torques(q), rtol=1e-12)
    s3 = summary["torques"]["s3"]
    f = torques.f_s3_n.to_numpy()
    assert s3["peak_n"] == pytest.approx(np.abs(f).max())
    assert s3["rms_n"] == pytest.approx(np.sqrt(np.mean(f**2)))
    assert summary["torques"]["phi1"]["rms_gravity_nm"] == pytest.approx(np.sqrt(np.mean(torques.tau_phi1_gravity_nm**2)))
    # the shaft's weight along the tool axis: f_gravity = -m g cos φ1 cos φ2 (z_C down, s3 into the patient)
    expect = -0.3 * G * np.cos(J.phi1_rad) * np.cos(J.phi2_rad)
    np.testing.assert_allclose(torques.f_s3_gravity_n, expect, rtol=1e-12)


def test_gravity_override_in_the_rcm_frame(rcm_cfg):
    J = rcm_trajectory(0.5)
    up = dyn.run_dynamics(J, rcm_cfg, simulate=False, gravity_m_s2=[0, 0, -G])[0]
    down = dyn.run_dynamics(J, rcm_cfg, simulate=False)[0]
    np.testing.assert_allclose(up.tau_phi1_gravity_nm, -down.tau_phi1_gravity_nm, rtol=1e-12)


def test_trajectory_outside_the_joint_limits_is_named(rcm_cfg):
    J = rcm_trajectory()
    J["phi2_rad"] = J["phi2_rad"].copy()
    J["phi2_rad"][120:125] = 1.4  # limit ±1.2217 rad
    with pytest.raises(MocapValueError) as exc:
        dyn.run_dynamics(J, rcm_cfg, simulate=False)
    msg = str(exc.value)
    assert "joint phi2" in msg and "frame 130" in msg and "t = 1.2000 s" in msg, msg
    assert "upper limit 1.22173" in msg and "5 frame(s)" in msg and "joints.phi2.limits_rad" in msg, msg


def test_gaps_and_missing_columns_are_named(rcm_cfg):
    J = rcm_trajectory()
    J["s3_m_s2"] = J["s3_m_s2"].copy()
    J["s3_m_s2"][33] = np.nan
    with pytest.raises(MocapValueError, match=r"s3_m_s2 \(joint s3\).*frame 43 \(t = 0\.3300 s\)"):
        dyn.run_dynamics(J, rcm_cfg, simulate=False)
    J = rcm_trajectory()
    J["phi1_rads"] = J.pop("phi1_rad_s")
    with pytest.raises(MocapValueError, match=r"no column 'phi1_rad_s'.*misspelt.*needs time_s and, per joint, phi1_rad, "):
        dyn.run_dynamics(J, rcm_cfg, simulate=False)


def test_run_dynamics_motor_table_columns(rcm_cfg):
    J = rcm_trajectory(1.0)
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # a well-sized drive gives no warning
        torques, motors, summary = dyn.run_dynamics(J, rcm_cfg, method="LSODA")
    expected = ["frame", "time_s"]
    for j, u in (("phi1", "rad"), ("phi2", "rad"), ("s3", "m")):
        expected += [f"{j}_voltage_v", f"{j}_current_a", f"{j}_torque_nm", f"{j}_speed_rad_s", f"{j}_error",
                     f"{j}_error_{u}", f"{j}_saturated"]                 # formats.md's order, then ours
    assert list(motors.columns) == expected + ["status"]
    np.testing.assert_array_equal(motors.s3_error, motors.s3_error_m)
    assert summary["ok"] and summary["saturated"] == [] and summary["exceeded"] == []
    assert set(summary["drives"]) == {"phi1", "phi2", "s3"}
    # motor speed is N times the joint rate, up to the tracking error
    np.testing.assert_allclose(motors.phi1_speed_rad_s, 100 * np.asarray(J["phi1_rad_s"]), atol=0.05 * 100 * 0.3 * np.pi)
    import json

    json.dumps(summary)  # serialisable for the CLI / quality report


# --------------------------------------------------------------------------------------
# configuration errors
# --------------------------------------------------------------------------------------
BAD_CONFIGS = [
    # (robot, old text, new text, field, words in the message)
    ("rcm", "mass_kg = 0.3\n", "\n", "links.shaft.mass_kg", ["missing", "mass"]),
    ("rcm", "mass_kg = 0.3\n", "mass_kg = -0.3\n", "links.shaft.mass_kg", ["-0.3", ">= 0"]),
    ("rcm", "mass_kg = 2.0\n", 'mass_kg = "two"\n', "links.yoke.mass_kg", ["number"]),
    ("rcm", "resistance_ohm = 0.8 ", "resistance_ohm = 0.0 ", "defaults.motor.resistance_ohm", ["> 0"]),
    ("rcm", "inductance_h = 1.2e-3", "inductance_h = -1.2e-3", "defaults.motor.inductance_h", ["> 0"]),
    ("rcm", "torque_constant_nm_a = 0.06", "torque_constant_nm_a = 0", "defaults.motor.torque_constant_nm_a", ["> 0"]),
    ("rcm", "rotor_inertia_kgm2 = 4e-5", "# none", "joints.phi1.motor.rotor_inertia_kgm2", ["missing", "[defaults.motor]"]),
    ("rcm", "gear_ratio = 100.0                # motor rad per joint rad",
     "gear_ratio = 100.0\n[joints.phi1.motor]\nresistance_ohm = -1.0", "joints.phi1.motor.resistance_ohm", ["> 0"]),
    ("rcm", "efficiency = 0.9 ", "efficiency = 1.5 ", "defaults.drive.efficiency", ["(0, 1]"]),
    ("rcm", "lead_m = 0.004", "gear_ratio = -3.0", "joints.s3.drive.gear_ratio", ["> 0"]),
    ("rcm", "[joints.phi1.drive]\ngear_ratio = 100.0", "[joints.phi1.drive]\nlead_m = 0.004", "joints.phi1.drive.lead_m",
     ["prismatic", "gear_ratio"]),
    ("rcm", "limits_m = [-0.05, 0.30]", "limits_rad = [-0.05, 0.30]", "joints.s3.limits_rad", ["limits_m"]),
    ("rcm", "limits_rad = [-1.3962634, 1.3962634]", "limits_rad = [1.3962634, -1.3962634]", "joints.phi1.limits_rad",
     ["lower limit"]),
    ("rcm", "inertia_kgm2 = [0.02, 0.015, 0.008]", "inertia_kgm2 = [0.02, 0.005, 0.001]", "links.yoke.inertia_kgm2",
     ["triangle"]),
    ("rcm", "[links.shaft]", "[links.shaftt]", "links.shaftt", ["did you mean 'shaft'"]),
    ("rcm", "kp_v_rad = 8.0", "kp = 8.0", "defaults.pid.kp", ["unknown key", "kp_v_rad"]),
    ("rcm", "gravity_rcm_m_s2 = [0.0, 0.0, 9.81]", "gravity_rcm_m_s2 = [0.0, 9.81]", "gravity_rcm_m_s2", ["3 numbers"]),
    ("rcm", 'method = "servo"', 'method = "rk4"', "simulation.method", ["servo", "RK45", "Radau"]),
    ("rcm", 'mode = "decoupled"                # or "coupled"', 'mode = "coupled"', "simulation.method", ["servo", "continuous"]),
    ("sar", "[joints.q5]\n", "[joints.q6]\n", "joints.q6", ["no movable joint", "joints: q1, q2, q3, q4, q5"]),
]


@pytest.mark.parametrize("robot,old,new,field,words", BAD_CONFIGS, ids=[c[3] + ":" + c[4][0] for c in BAD_CONFIGS])
def test_bad_configuration_names_file_and_key(tmp_path, robot, old, new, field, words):
    p = edit_config(tmp_path, robot, old, new)
    with pytest.raises(InputFileError) as exc:
        load_robot_config(p)
    err = exc.value
    assert err.field == field, str(err)
    assert err.path == p
    msg = str(err)
    assert msg.startswith(str(p)) and f"field '{field}'" in msg
    for w in words:
        assert w in msg, msg


def test_missing_link_table_is_reported(tmp_path):
    text = shipped_robot_path("rcm").read_text()
    text = re.sub(r"^\[links\.carriage\].*?(?=^\[)", "", text, flags=re.S | re.M)
    assert "[links.carriage]" not in text and "[links.shaft]" in text
    p = tmp_path / "no_carriage.toml"
    p.write_text(text)
    with pytest.raises(InputFileError, match=r"field 'links.carriage'.*'carriage' moves.*mass_kg"):
        load_robot_config(p)


def test_invalid_toml_and_unknown_robot(tmp_path):
    p = tmp_path / "broken.toml"
    p.write_text("name = 'x\n")
    with pytest.raises(InputFileError, match="not valid TOML"):
        load_robot_config(p)
    with pytest.raises(InputFileError, match="not found"):
        load_robot_config(tmp_path / "absent.toml")


def test_programmatic_configuration_is_validated(rcm_cfg):
    with pytest.raises(MocapValueError, match="link yoke: mass_kg must be a finite number >= 0"):
        dyn.LinkParams("yoke", -1.0, [0, 0, 0], [1e-3, 1e-3, 1e-3])
    with pytest.raises(MocapValueError, match="actuated but has no drive"):
        dyn.JointParams("phi1", "revolute", (-1, 1), True, None)
    # a configuration without one of the URDF's moving links cannot be built
    from dataclasses import replace

    with pytest.raises(MocapValueError, match=r"moving link\(s\) \['shaft'\]"):
        dyn.build_robot(replace(rcm_cfg, links=rcm_cfg.links[:2]))


# --------------------------------------------------------------------------------------
# SAR: the frictionless support at B carries what the passive U-joint cannot
# --------------------------------------------------------------------------------------
SAR_CARRIAGES = {"carriage_z": 4.0, "carriage_y": 2.5, "carriage_x": 1.5, "ujoint_yoke": 0.2}


@pytest.fixture(scope="module")
def sar_stick_only(tmp_path_factory):
    """The shipped SAR with massless carriages and yoke: the joints then carry F_A alone."""
    return load_robot_config(_write_sar_stick_only(tmp_path_factory.mktemp("sar")))


def sar_poses(n, seed, *, support=(0.0, 0.0, 0.25)):
    """U-joint centres A around the robot zero and the stick through a fixed support B."""
    from mocap.robot import sar

    rng = np.random.default_rng(seed)
    B = np.asarray(support, float)
    A = rng.uniform([-0.06, -0.05, -0.12], [0.06, 0.05, 0.05], (n, 3))
    q4, q5 = sar.passive_joints(A, B)
    q = np.c_[A[:, 2], A[:, 1], A[:, 0], q4, q5]  # q1 along Z0, q2 along Y0, q3 along X0 (§b.1)
    return A, np.broadcast_to(B, A.shape), q, np.linalg.norm(B - A, axis=1)


def test_sar_quasi_static_loads_equal_the_static_model(sar_stick_only):
    """At rest the q1..q3 forces are F_A of the static model (§c-§d): the drive pushes on the
    carriage with F_A, i.e. it balances the load -F_A the manipulator puts on the robot."""
    from mocap.robot import sar

    stick = sar_stick_only.links[-1]
    A, B, q, ab = sar_poses(50, 11)
    robot = dyn.build_robot(sar_stick_only)
    z = np.zeros_like(q)
    tau, fb = robot.supported_inverse_dynamics(q, z, z, ab)
    st = sar.static_forces(A, B, mass_kg=stick.mass_kg, com_m=stick.com_m[0], L=0.40, g=G)
    FA = st.sensor_force_n
    np.testing.assert_allclose(tau[:, :3], np.c_[FA[:, 2], FA[:, 1], FA[:, 0]], atol=1e-9)
    np.testing.assert_allclose(fb, st.support_force_n, atol=1e-9)
    assert np.abs(tau[:, 3:]).max() < 1e-12  # the U-joint carries no moment
    # without the support the chain puts the whole weight on q2 and a moment on q4 (the bug)
    raw = robot.inverse_dynamics(q, z, z)
    assert np.all(raw[:, 1] == pytest.approx(stick.mass_kg * G, rel=1e-12))
    assert np.abs(raw[:, 3]).min() > 0.5


def test_sar_issue_pose_numbers():
    """Stick horizontal along Z0, |AB| = 0.25 m: F_Ay = m g (1 - |AC|/|AB|) (eq 27) = 8.53 N,
    not m g = 15.8 N; plus the carriages' own weight on q2 in the shipped robot."""
    cfg = load_robot_config("sar")
    robot = dyn.build_robot(cfg)
    q = np.zeros((1, 5))
    tau, fb = robot.supported_inverse_dynamics(q, q, q, [0.25])
    m, c = 1.611, 0.115
    carried = sum(SAR_CARRIAGES[k] for k in ("carriage_y", "carriage_x", "ujoint_yoke"))
    assert tau[0, 1] == pytest.approx(m * G * (1 - c / 0.25) + carried * G, rel=1e-12)
    assert m * G * (1 - c / 0.25) == pytest.approx(8.534, abs=1e-3)
    assert fb[0] == pytest.approx([0.0, m * G * c / 0.25, 0.0], abs=1e-12)
    assert np.abs(tau[0, [0, 2, 3, 4]]).max() < 1e-12


def test_sar_axial_motion_is_statics_plus_inertia():
    """Sliding the stick through B along its own axis (no rotation): the support reaction is
    the static one and every joint adds m·a of what it carries (shipped, massive carriages)."""
    from mocap.robot import sar

    cfg = load_robot_config("sar")
    robot = dyn.build_robot(cfg)
    B = np.array([0.0, 0.0, 0.25])
    u = np.array([0.2, -0.3, 1.0]) / np.linalg.norm([0.2, -0.3, 1.0])
    s, sd, sdd = np.array([0.14, 0.2, 0.27]), np.array([0.05, -0.1, 0.02]), np.array([0.8, -1.5, 2.0])
    A = B - s[:, None] * u
    aA = -sdd[:, None] * u
    q4, q5 = sar.passive_joints(A, B)
    q = np.c_[A[:, 2], A[:, 1], A[:, 0], q4, q5]
    v = np.c_[-sd[:, None] * u[[2, 1, 0]], np.zeros((3, 2))]
    a = np.c_[aA[:, [2, 1, 0]], np.zeros((3, 2))]
    tau, fb = robot.supported_inverse_dynamics(q, v, a, s)
    stick = cfg.links[-1]
    st = sar.static_forces(A, np.broadcast_to(B, A.shape), mass_kg=stick.mass_kg, com_m=stick.com_m[0], L=0.40, g=G)
    FA = st.sensor_force_n + stick.mass_kg * aA  # Newton on the stick; the moment balance is static
    gy = np.array([0.0, G, 0.0])
    mz, my, mx, myoke = (SAR_CARRIAGES[k] for k in ("carriage_z", "carriage_y", "carriage_x", "ujoint_yoke"))
    expect = np.c_[FA[:, 2] + (mz + my + mx + myoke) * aA[:, 2],
                   FA[:, 1] + (my + mx + myoke) * (aA[:, 1] + G),
                   FA[:, 0] + (mx + myoke) * (aA[:, 0] + gy[0])]
    np.testing.assert_allclose(tau[:, :3], expect, atol=1e-9)
    np.testing.assert_allclose(fb, st.support_force_n, atol=1e-9)
    assert np.abs(tau[:, 3:]).max() < 1e-12


def newton_euler_stick(q, v, a, ab, *, m, c, inertia):
    """Hand-written Newton-Euler of the stick alone (massless carriages), equations.md §b.2.

    Unknowns F_A (3), F_B ⊥ u (2) and the U-joint's constraint moment μ along n = X0 x z4
    (it transmits moments only perpendicular to both of its axes):
    ``F_A + F_B + m g = m a_C`` and, about C, ``r_CA x F_A + r_CB x F_B + μ n = I α + ω x I ω``.
    Returns the loads (F_Az, F_Ay, F_Ax) on q1, q2, q3 and F_B.
    """
    from mocap.robot import sar

    ex = np.array([1.0, 0.0, 0.0])
    out_q, out_b = [], []
    for k in range(q.shape[0]):
        q4, q5 = q[k, 3], q[k, 4]
        u, z4 = (x[0] for x in sar.tool_axes([q4], [q5]))
        y5 = np.cross(z4, u)
        Rl = np.c_[u, y5, z4]
        I = Rl @ np.diag(inertia) @ Rl.T
        w = v[k, 3] * ex + v[k, 4] * z4
        alpha = a[k, 3] * ex + a[k, 4] * z4 + v[k, 4] * v[k, 3] * np.cross(ex, z4)
        aA = a[k, [2, 1, 0]]
        rAC = c * u
        aC = aA + np.cross(alpha, rAC) + np.cross(w, np.cross(w, rAC))
        e = np.eye(3)[np.argmin(np.abs(u))]
        w1 = np.cross(u, e) / np.linalg.norm(np.cross(u, e))
        w2 = np.cross(u, w1)
        n = np.cross(ex, z4)
        rCA, rCB = -rAC, (ab[k] - c) * u
        K = np.zeros((6, 6))
        K[:3, :3] = np.eye(3)
        K[:3, 3], K[:3, 4] = w1, w2
        K[3:, :3] = np.array([np.cross(rCA, col) for col in np.eye(3)]).T
        K[3:, 3], K[3:, 4], K[3:, 5] = np.cross(rCB, w1), np.cross(rCB, w2), n
        rhs = np.r_[m * aC - m * np.array([0.0, -G, 0.0]), I @ alpha + np.cross(w, I @ w)]
        x = np.linalg.solve(K, rhs)
        out_q.append(x[[2, 1, 0]])
        out_b.append(x[3] * w1 + x[4] * w2)
    return np.array(out_q), np.array(out_b)


def test_sar_loads_in_motion_match_newton_euler(sar_stick_only):
    """General motion: the Pinocchio route (rnea minus J_Bᵀ F_B) equals a hand Newton-Euler."""
    A, B, q, ab = sar_poses(40, 12)
    rng = np.random.default_rng(13)
    v = rng.normal(0, 0.3, q.shape)
    a = rng.normal(0, 2.0, q.shape)
    robot = dyn.build_robot(sar_stick_only)
    tau, fb = robot.supported_inverse_dynamics(q, v, a, ab)
    stick = sar_stick_only.links[-1]
    ref_q, ref_b = newton_euler_stick(q, v, a, ab, m=stick.mass_kg, c=stick.com_m[0],
                                      inertia=np.diag(stick.inertia_kgm2))
    np.testing.assert_allclose(tau[:, :3], ref_q, atol=1e-9)
    np.testing.assert_allclose(fb, ref_b, atol=1e-9)
    assert np.abs(tau[:, 3:]).max() < 1e-12
    # and the motion really matters here: statics alone would be off by newtons
    z = np.zeros_like(q)
    static, _ = robot.supported_inverse_dynamics(q, z, z, ab)
    assert np.abs(static[:, :3] - tau[:, :3]).max() > 1.0


def sar_table(duration=4.0, rate=100.0):
    """A slow SAR joints table (as sar_joints.csv): A circles about the zero, B fixed."""
    from mocap.robot import sar

    t = np.arange(0, duration + 1e-9, 1 / rate)
    A = np.c_[0.02 * np.sin(0.8 * t), 0.01 * np.sin(1.1 * t), -0.03 * (1 - np.cos(0.5 * t))]
    B = np.array([0.0, 0.0, 0.25])
    q4, q5 = sar.passive_joints(A, B)
    q = np.c_[A[:, 2], A[:, 1], A[:, 0], q4, q5]
    v = np.gradient(q, t, axis=0, edge_order=2)
    acc = np.gradient(v, t, axis=0, edge_order=2)
    cols = {"frame": np.arange(t.size), "time_s": t, "ab_m": np.linalg.norm(B - A, axis=1)}
    for c, name in enumerate(["q1_m", "q2_m", "q3_m", "q4_rad", "q5_rad"]):
        cols[name], cols[name + "_s"], cols[name + "_s2"] = q[:, c], v[:, c], acc[:, c]
    st = np.array(["measured"] * t.size, dtype=object)
    st[50:60] = "filled"
    cols["status"] = st
    return cols


def test_sar_run_dynamics_tables_carry_the_support(sar_cfg):
    import pandas as pd

    J = pd.DataFrame(sar_table(2.0))
    torques, motors, summary = dyn.run_dynamics(J, sar_cfg, method="servo")
    for col in ("fb_x_n", "fb_y_n", "fb_z_n", "fb_x_gravity_n", "status"):
        assert col in torques.columns
    assert np.abs(torques[["tau_q4_nm", "tau_q5_nm", "tau_q4_gravity_nm", "tau_q5_gravity_nm"]].to_numpy()).max() < 1e-12
    # the support pushes up (F_By > 0) and carries a share m g |AC|/|AB| of the weight (eq 27)
    share = 1.611 * G * 0.115 / J["ab_m"]
    np.testing.assert_allclose(torques.fb_y_gravity_n, share, rtol=0.02)  # the stick is within 8° of horizontal
    np.testing.assert_array_equal(torques.status, J.status)
    np.testing.assert_array_equal(motors.status, J.status)
    J2 = J.drop(columns="ab_m")
    with pytest.raises(MocapValueError, match="no column 'ab_m'"):
        dyn.run_dynamics(J2, sar_cfg, simulate=False)


def test_sar_coupled_drives_include_the_support(sar_cfg):
    """Coupled forward dynamics solve the support reaction with the accelerations: they agree
    with the decoupled drives (whose load has the reaction taken out) to 1 mA (measured
    0.03 mA); without the support the q2 current would be off by the supported weight share,
    m g |AC|/|AB| / (N k) ≈ 96 mA. Lossless screws (η = 1) isolate the coupling: with η < 1 the
    two switch between driving and back-driven losses a few ms apart at each reversal."""
    import dataclasses as dc

    import pandas as pd

    cfg = dc.replace(sar_cfg, joints=tuple(dc.replace(j, drive=dc.replace(j.drive, efficiency=1.0)) if j.drive else j
                                           for j in sar_cfg.joints))
    J = pd.DataFrame(sar_table(2.0))
    s = dyn.joint_samples(J, cfg)
    robot = dyn.build_robot(cfg)
    dec = dyn.simulate_robot_drives(robot, s.time_s, s.q, s.v, s.a, mode="decoupled", method="LSODA",
                                    support_distance_m=s.support_distance_m)
    cou = dyn.simulate_robot_drives(robot, s.time_s, s.q, s.v, s.a, mode="coupled", method="LSODA",
                                    support_distance_m=s.support_distance_m)
    N = cfg.joint("q2").drive.gear_ratio
    share_a = 1.611 * G * 0.115 / 0.25 / (N * 0.06)  # supported weight as motor current, ~0.1 A
    di = np.abs(dec.current_a - cou.current_a).max()
    assert di < 1e-3 and share_a > 0.09, (di, share_a)
    with pytest.raises(MocapValueError, match="support_distance_m"):
        dyn.simulate_robot_drives(robot, s.time_s, s.q, s.v, s.a)


def test_support_configuration_is_checked(tmp_path):
    p = edit_config(tmp_path, "sar", 'link = "manipulator"              # the link', 'link = "manipulatr"  # the link')
    with pytest.raises(InputFileError, match=r"support\.link.*did you mean 'manipulator'"):
        load_robot_config(p)
    p = edit_config(tmp_path, "sar", "[joints.q5]\nlimits_rad = [-1.3962634, 1.3962634]   # keep |q5| well below 90° (gimbal lock, §b.3)\nactuated = false",
                    "[joints.q5]\nlimits_rad = [-1.3962634, 1.3962634]\nactuated = true\n[joints.q5.drive]\ngear_ratio = 10.0")
    with pytest.raises(InputFileError, match="exactly two passive joints"):
        load_robot_config(p)
