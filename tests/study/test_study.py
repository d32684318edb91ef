"""mocap study: envelopes, percentiles and drive sizing against values computed here from the
trials' own joints.csv / torques.csv, and the files, errors and options of the command."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from helpers import invoke

from mocap.core.robots import Drive, DriveCandidate, MotorParams, Ratings

RATE = 100.0
JOINTS = (("phi1", "rad", "nm", "tau_phi1"), ("phi2", "rad", "nm", "tau_phi2"), ("s3", "m", "n", "f_s3"))
LIMITS = {"phi1": (-1.3962634, 1.3962634), "phi2": (-1.2217305, 1.2217305), "s3": (-0.05, 0.30)}


def _signal(rng, t, scale, offset=0.0):
    f = rng.uniform(0.2, 1.5, 3)
    p = rng.uniform(0, 2 * np.pi, 3)
    a = rng.uniform(0.3, 1.0, 3)
    x = offset + scale * sum(ai * np.sin(2 * np.pi * fi * t + pi) for ai, fi, pi in zip(a, f, p))
    v = scale * sum(ai * 2 * np.pi * fi * np.cos(2 * np.pi * fi * t + pi) for ai, fi, pi in zip(a, f, p))
    acc = -scale * sum(ai * (2 * np.pi * fi) ** 2 * np.sin(2 * np.pi * fi * t + pi) for ai, fi, pi in zip(a, f, p))
    return x, v, acc


def write_trial(root: Path, name: str, *, seed: int, n: int, verdict="ok", study=None, sd=False):
    """A trial folder with out/quality.json, joints.csv and torques.csv as mocap run writes them
    (measured, filled and missing rows; torques from frame 1 to n − 2)."""
    rng = np.random.default_rng(seed)
    folder = root / name
    (folder / "out").mkdir(parents=True)
    if study:
        (folder / "trial.toml").write_text("[study]\n" + "".join(f'{k} = "{v}"\n' for k, v in study.items()))
    t = np.arange(n) / RATE
    status = np.array(["measured"] * n, dtype=object)
    for _ in range(3):
        a = rng.integers(2, n - 20)
        status[a:a + rng.integers(3, 12)] = rng.choice(["filled", "missing"])
    jd = {"frame": np.arange(n), "time_s": t}
    scale = {"phi1": 0.3, "phi2": 0.2, "s3": 0.03}
    offs = {"phi1": 0.0, "phi2": 0.1, "s3": 0.12}
    for j, u, _, _ in JOINTS:
        x, v, a = _signal(rng, t, scale[j], offs[j])
        jd[f"{j}_{u}"], jd[f"{j}_{u}_s"], jd[f"{j}_{u}_s2"] = x, v, a
    for j, u, _, _ in JOINTS:
        v = jd[f"{j}_{u}_s"].copy()
        v[[0, -1]] = np.nan
        jd[f"{j}_{u}_s"] = v
        a = jd[f"{j}_{u}_s2"].copy()
        a[[0, -1]] = np.nan
        jd[f"{j}_{u}_s2"] = a
    if sd:
        for j, u, _, _ in JOINTS:
            jd[f"{j}_sd_{u}_s"] = np.full(n, 0.01)
            jd[f"{j}_sd_{u}_s2"] = np.full(n, 0.2)
    jd["status"] = status
    jdf = pd.DataFrame(jd)
    jdf.to_csv(folder / "out" / "joints.csv", index=False, float_format="%.9g")
    tor = {"frame": np.arange(1, n - 1), "time_s": t[1:-1]}
    for k, (j, u, _, col) in enumerate(JOINTS):
        tor[f"{col}_{'nm' if u == 'rad' else 'n'}"] = (1.5 + k) * np.sin(2 * np.pi * 0.7 * t[1:-1] + seed + k) \
            + 0.3 * jd[f"{j}_{u}_s2"][1:-1]
    if sd:
        for j, u, f, col in JOINTS:
            tor[f"{col}_sd_{f}"] = rng.uniform(0.01, 0.05, n - 2)
    tor["status"] = status[1:-1]
    tor["bridged"] = 0
    pd.DataFrame(tor).to_csv(folder / "out" / "torques.csv", index=False, float_format="%.9g")
    q = {"format": "mocap.quality/1", "rate_hz": RATE, "verdict": verdict,
         "verdict_reasons": [] if verdict == "ok" else ["a made-up reason"],
         "rcm": {"frame_rotation": [[1, 0, 0], [0, -1, 0], [0, 0, -1]], "frame_source": "session"},
         "dynamics": {"robot": "rcm", "robot_config": None}}
    (folder / "out" / "quality.json").write_text(json.dumps(q))
    return folder


@pytest.fixture(scope="module")
def trials(tmp_path_factory):
    root = tmp_path_factory.mktemp("study")
    out = [write_trial(root, "t1", seed=1, n=300, study={"surgeon": "A"}, sd=True),
           write_trial(root, "t2", seed=2, n=420, study={"surgeon": "B"}),
           write_trial(root, "t3", seed=3, n=250, study={"surgeon": "A", "procedure": "suturing"}),
           write_trial(root, "t4", seed=4, n=330),
           write_trial(root, "bad", seed=5, n=300, verdict="doubtful", study={"surgeon": "B"})]
    return out


def _measured(folders):
    """Per joint and quantity, the measured values of the trials (computed from the CSVs here)."""
    vals = {}
    for f in folders:
        jd = pd.read_csv(f / "out" / "joints.csv")
        td = pd.read_csv(f / "out" / "torques.csv")
        jm = jd[jd.status == "measured"]
        tm = td[td.status == "measured"].merge(jd.drop(columns="status"), on=["frame", "time_s"])
        for j, u, fu, col in JOINTS:
            d = vals.setdefault(j, {q: [] for q in ("position", "velocity", "acceleration", "load", "power")})
            d["position"].append(jm[f"{j}_{u}"].dropna().to_numpy())
            d["velocity"].append(jm[f"{j}_{u}_s"].dropna().abs().to_numpy())
            d["acceleration"].append(jm[f"{j}_{u}_s2"].dropna().abs().to_numpy())
            d["load"].append(tm[f"{col}_{fu}"].abs().to_numpy())
            d["power"].append((tm[f"{col}_{fu}"] * tm[f"{j}_{u}_s"]).dropna().abs().to_numpy())
    return {j: {q: np.concatenate(v) for q, v in d.items()} for j, d in vals.items()}


def _run(trials, out, **kw):
    from mocap.pipeline.study import run_study

    return run_study(trials, out, **kw), json.loads((Path(out) / "study.json").read_text())


def test_percentiles_and_maxima_equal_those_of_the_measured_samples(trials, tmp_path):
    run, body = _run(trials, tmp_path / "s")
    ok = trials[:4]
    assert run.included == [str(t) for t in ok]
    assert [e["trial"] for e in run.excluded] == [str(trials[4])]
    expect = _measured(ok)
    for j, qs in expect.items():
        for q, v in qs.items():
            got = body["joints"][j][q]
            assert [got["p50"], got["p95"], got["p99"]] == list(np.percentile(v, [50, 95, 99])), (j, q)
            assert got["max"] == v.max() and got["n_samples"] == v.size, (j, q)
        assert body["joints"][j]["position"]["min"] == qs["position"].min()


def test_the_trial_and_time_of_each_maximum(trials, tmp_path):
    _, body = _run(trials, tmp_path / "s")
    for j, u, fu, col in JOINTS:
        best = None
        for f in trials[:4]:
            td = pd.read_csv(f / "out" / "torques.csv")
            td = td[td.status == "measured"]
            k = td[f"{col}_{fu}"].abs().idxmax()
            cand = (abs(td[f"{col}_{fu}"][k]), str(f), td.time_s[k])
            best = cand if best is None or cand[0] > best[0] else best
        got = body["joints"][j]["load"]
        assert (got["max"], got["max_trial"], got["max_time_s"]) == best


def test_groups_are_the_same_figures_over_their_trials(trials, tmp_path):
    _, body = _run(trials, tmp_path / "s", group_by="surgeon")
    assert set(body["groups"]) == {"A", "B", "(unset)"}
    assert body["groups"]["A"]["trials"] == [str(trials[0]), str(trials[2])]
    exp = _measured([trials[0], trials[2]])
    for j in exp:
        for q in exp[j]:
            g = body["groups"]["A"]["joints"][j][q]
            assert [g["p50"], g["p95"], g["p99"], g["max"]] == [*np.percentile(exp[j][q], [50, 95, 99]), exp[j][q].max()]
    assert body["groups"]["B"]["trials"] == [str(trials[1])]        # the doubtful B trial is left out
    _, body = _run(trials, tmp_path / "s2", group_by="surgeon", include_doubtful=True)
    assert body["groups"]["B"]["trials"] == [str(trials[1]), str(trials[4])]


def test_doubtful_trials_are_taken_with_include_doubtful(trials, tmp_path):
    run, body = _run(trials, tmp_path / "s", include_doubtful=True)
    assert run.included == [str(t) for t in trials] and not body["excluded"]
    exp = _measured(trials)
    assert body["joints"]["phi1"]["velocity"]["max"] == exp["phi1"]["velocity"].max()


def test_peaks_carry_their_sd_only_with_sd_columns(trials, tmp_path):
    _, body = _run(trials[:1], tmp_path / "a")
    td = pd.read_csv(trials[0] / "out" / "torques.csv")
    td = td[td.status == "measured"]
    k = td["tau_phi1_nm"].abs().idxmax()
    assert body["joints"]["phi1"]["load"]["max_sd"] == td["tau_phi1_sd_nm"][k]
    jd = pd.read_csv(trials[0] / "out" / "joints.csv")
    assert body["joints"]["phi1"]["velocity"]["max_sd"] == 0.01
    _, body = _run(trials[1:2], tmp_path / "b")
    assert "max_sd" not in body["joints"]["phi1"]["load"] and "max_sd" not in body["joints"]["phi1"]["velocity"]
    assert len(jd) == 300


def _window_rms_brute(values, frames, w):
    """Largest RMS over windows of w frames that hold at least w/2 of the samples (a plain loop)."""
    lookup = dict(zip(frames.tolist(), values.tolist()))
    f0, f1 = int(frames[0]), int(frames[-1])
    if w >= f1 - f0 + 1:
        return math.sqrt(np.mean(values ** 2))
    best = -1.0
    for s in range(f0, f1 - w + 2):
        inside = [lookup[f] for f in range(s, s + w) if f in lookup]
        if len(inside) >= w / 2:
            best = max(best, sum(x * x for x in inside) / len(inside))
    return math.sqrt(best)


def _figures_here(folders, joint, col, unit, drive, window_s):
    """A drive's study figures computed here from the CSVs with the equations of the issue."""
    N, eta, m = drive.gear_ratio, drive.efficiency, drive.motor
    peak = rms = wrms = speed = volt = 0.0
    for f in folders:
        jd = pd.read_csv(f / "out" / "joints.csv").drop(columns="status")
        td = pd.read_csv(f / "out" / "torques.csv")
        d = td[td.status == "measured"].merge(jd, on=["frame", "time_s"]).dropna(subset=[f"{joint}_{unit}_s"])
        omega = N * d[f"{joint}_{unit}_s"].to_numpy()
        tau = d[col].to_numpy() / (N * eta) + m.rotor_inertia_kgm2 * N * d[f"{joint}_{unit}_s2"].to_numpy()
        i = (tau + m.viscous_friction_nms_rad * omega) / m.torque_constant_nm_a
        U = m.resistance_ohm * i + m.torque_constant_nm_a * omega
        peak = max(peak, np.abs(tau).max())
        rms = max(rms, math.sqrt(np.mean(tau ** 2)))
        wrms = max(wrms, _window_rms_brute(tau, d.frame.to_numpy(), int(round(window_s * RATE))))
        speed = max(speed, np.abs(omega).max())
        volt = max(volt, np.abs(U).max())
    return {"peak_torque": peak, "rms_torque": rms, "window_rms_torque": wrms, "speed": speed, "voltage": volt}


def _drive(ratio, ratings):
    motor = MotorParams(torque_constant_nm_a=0.03, resistance_ohm=1.2, inductance_h=2e-4, rotor_inertia_kgm2=3e-6,
                        viscous_friction_nms_rad=2e-6)
    return Drive(gear_ratio=ratio, efficiency=0.8, motor=motor, ratings=Ratings(**ratings))


def _motors_toml(path, joint, cands):
    lines = ['format = "mocap.motors/1"']
    for c in cands:
        d, m, r = c.drive, c.drive.motor, c.drive.ratings
        lines += [f"[[joints.{joint}.candidates]]", f'name = "{c.name}"', f"mass_kg = {c.mass_kg!r}",
                  f"drive = {{ gear_ratio = {d.gear_ratio!r}, efficiency = {d.efficiency!r} }}",
                  f"motor = {{ torque_constant_nm_a = {m.torque_constant_nm_a!r}, resistance_ohm = {m.resistance_ohm!r}, "
                  f"inductance_h = {m.inductance_h!r}, rotor_inertia_kgm2 = {m.rotor_inertia_kgm2!r}, "
                  f"viscous_friction_nms_rad = {m.viscous_friction_nms_rad!r} }}",
                  f"ratings = {{ voltage_v = {r.voltage_v!r}, continuous_torque_nm = {r.continuous_torque_nm!r}, "
                  f"peak_torque_nm = {r.peak_torque_nm!r}, max_speed_rad_s = {r.max_speed_rad_s!r} }}"]
    path.write_text("\n".join(lines) + "\n")


def test_exactly_the_expected_candidates_pass(trials, tmp_path):
    window_s = 0.5
    ok = trials[:4]
    # five drives of different gears; each one's ratings are set here from its own figures
    # (computed above from the CSVs): 40 % headroom, except the one rating meant to fail
    plan = [("fails peak torque", 0.10, 40.0, "peak"), ("fails RMS", 0.12, 60.0, "rms"),
            ("fails speed", 0.15, 80.0, "speed"), ("fails voltage", 0.2, 100.0, "voltage"),
            ("passes heavy", 0.9, 120.0, None), ("passes", 0.5, 140.0, None)]
    cands, expected = [], {}
    for name, mass, ratio, fail in plan:
        figs = _figures_here(ok, "phi1", "tau_phi1_nm", "rad", _drive(ratio, {}), window_s)
        cont = 1.4 * max(figs["rms_torque"], figs["window_rms_torque"])
        ratings = {"voltage_v": 1.4 * figs["voltage"], "continuous_torque_nm": cont,
                   "peak_torque_nm": 1.4 * figs["peak_torque"], "max_speed_rad_s": 1.4 * figs["speed"]}
        if fail == "peak":
            ratings["peak_torque_nm"] = 0.95 * figs["peak_torque"]
        elif fail == "rms":
            ratings["continuous_torque_nm"] = 0.9 * min(figs["rms_torque"], figs["window_rms_torque"])
        elif fail == "speed":
            ratings["max_speed_rad_s"] = 0.95 * figs["speed"]
        elif fail == "voltage":
            ratings["voltage_v"] = 0.95 * figs["voltage"]
        c = DriveCandidate(name=name, mass_kg=mass, drive=_drive(ratio, {k: float(v) for k, v in ratings.items()}))
        cands.append(c)
        expected[name] = ([k for k in ("peak_torque", "rms_torque", "window_rms_torque", "speed", "voltage")
                           if figs[k] > getattr(c.drive.ratings, {"peak_torque": "peak_torque_nm",
                                                                   "rms_torque": "continuous_torque_nm",
                                                                   "window_rms_torque": "continuous_torque_nm",
                                                                   "speed": "max_speed_rad_s",
                                                                   "voltage": "voltage_v"}[k])], figs)
    motors = tmp_path / "MOTORS.toml"
    _motors_toml(motors, "phi1", cands)
    _, body = _run(trials, tmp_path / "s", motors=motors, window_s=window_s)
    got = {c["name"]: c for c in body["sizing"]["phi1"]["candidates"]}
    assert [n for n, (f, _) in expected.items() if not f] == ["passes heavy", "passes"]
    assert expected["fails peak torque"][0] == ["peak_torque"]
    assert expected["fails RMS"][0] == ["rms_torque", "window_rms_torque"]
    assert expected["fails speed"][0] == ["speed"] and expected["fails voltage"][0] == ["voltage"]
    for name, (fails, figs) in expected.items():
        assert got[name]["fails"] == fails and got[name]["pass"] == (not fails), name
        for k, v in figs.items():
            assert got[name]["figures"][k]["value"] == pytest.approx(v, rel=1e-9), (name, k)
            rating = got[name]["figures"][k]["rating"]
            assert got[name]["margins"][k] == pytest.approx(1 - v / rating, rel=1e-9)
    assert body["sizing"]["phi1"]["lightest_passing"] == "passes"
    assert body["window_s"] == window_s


def test_window_rms_against_a_plain_loop():
    from mocap.study.sizing import window_rms

    rng = np.random.default_rng(3)
    frames = np.sort(rng.choice(np.arange(5, 400), 300, replace=False))
    v = rng.standard_normal(300) * np.linspace(0.5, 2, 300)
    for w_s in (0.05, 0.3, 1.0, 10.0):
        got, _ = window_rms(v, frames, RATE, w_s)
        assert got == pytest.approx(_window_rms_brute(v, frames, max(1, int(round(w_s * RATE)))), rel=1e-12)


@pytest.mark.parametrize("cap", [3, 64, 1 << 16])
def test_exact_quantiles_equal_numpy(cap):
    from mocap.study.quantiles import ExactQuantiles, run_passes

    rng = np.random.default_rng(cap)
    chunks = [rng.standard_normal(rng.integers(1, 400)) * 10.0 ** rng.uniform(-4, 4) for _ in range(30)]
    chunks += [np.zeros(50), np.full(9, -0.0), np.full(20, 1.25), np.array([np.finfo(float).max, -1e-300])]
    levels = (0, 1, 37.5, 50, 95, 99, 100)
    q = ExactQuantiles(levels, cap=cap)
    for c in chunks:
        q.add(c)
    passes = run_passes([q], lambda: ((0, c) for c in chunks[::-1]))
    assert q.percentiles() == list(np.percentile(np.concatenate(chunks), levels))
    assert passes >= (2 if cap == 3 else 1)


@pytest.mark.parametrize("cap", [3, 64, 1 << 16])
def test_exact_quantiles_from_sorted_chunks_equal_numpy(cap):
    """The later passes on sorted chunks (the study's cache) give what the unsorted ones give."""
    from mocap.study.quantiles import ExactQuantiles

    rng = np.random.default_rng(cap + 1)
    chunks = [rng.standard_normal(rng.integers(1, 400)) * 10.0 ** rng.uniform(-4, 4) for _ in range(30)]
    chunks += [np.zeros(50), np.full(9, -0.0), np.concatenate([np.full(5, -0.0), np.zeros(5)]), np.full(20, 1.25),
               np.array([np.finfo(float).max, -np.finfo(float).max, -1e-300, 5e-324])]
    levels = (0, 1, 37.5, 50, 95, 99, 100)
    q = ExactQuantiles(levels, cap=cap)
    for c in chunks:
        q.add(c)
    passes = 0
    while q.needs_pass:
        q.begin_pass()
        for c in chunks[::-1]:
            q.feed_sorted(c[np.argsort(c, kind="stable")])     # np.sort may drop the sign of -0.0
        q.end_pass()
        passes += 1
    assert q.percentiles() == list(np.percentile(np.concatenate(chunks), levels))
    assert passes >= (2 if cap == 3 else 1)


def test_one_line_per_unreadable_trial_and_the_others_go_on(trials, tmp_path):
    empty = tmp_path / "empty"
    empty.mkdir()
    no_torques = tmp_path / "nt"
    (no_torques / "out").mkdir(parents=True)
    (no_torques / "out" / "quality.json").write_text((trials[0] / "out" / "quality.json").read_text())
    (no_torques / "out" / "joints.csv").write_text((trials[0] / "out" / "joints.csv").read_text())
    r = invoke(["study", trials[0], empty, no_torques, trials[1], "--out", tmp_path / "s"])
    assert r.exit_code == 1, r.output
    errors = [l for l in r.stderr.splitlines() if l.startswith("error:")]
    assert len(errors) == 2
    assert str(empty) in errors[0] and "out/" in errors[0]
    assert "torques.csv" in errors[1] and str(no_torques) in errors[1]
    body = json.loads((tmp_path / "s" / "study.json").read_text())
    assert [t["trial"] for t in body["trials"]] == [str(trials[0]), str(trials[1])]
    assert len(body["unreadable"]) == 2


def test_the_command_writes_three_files_and_a_self_contained_page(trials, tmp_path):
    from mocap.pipeline.study import _csv_columns

    motors = Path(__file__).resolve().parents[2] / "mocap" / "data" / "motors_example.toml"
    r = invoke(["study", *trials, "--out", tmp_path / "s", "--motors", motors, "--group-by", "surgeon"])
    assert r.exit_code == 0, r.output
    assert "left out: " + str(trials[4]) in r.stdout
    page = (tmp_path / "s" / "report.html").read_text()
    assert page.count("data:image/png;base64,") >= 5        # 3 torque–speed clouds, distributions, ranges
    assert "src=\"http" not in page and "href=\"http" not in page
    table = pd.read_csv(tmp_path / "s" / "study.csv", keep_default_na=False)
    assert list(table.columns) == _csv_columns({"revolute", "prismatic"})
    assert len(table) == 4 * 3 and list(table.joint[:3]) == ["phi1", "phi2", "s3"]
    jd = pd.read_csv(trials[1] / "out" / "joints.csv")
    row = table[(table.trial == str(trials[1])) & (table.joint == "s3")].iloc[0]
    meas = jd[jd.status == "measured"]
    assert float(row.position_max_m) == meas.s3_m.max() and row.position_min_rad == ""
    assert float(row.velocity_max_m_s) == meas.s3_m_s.abs().max()
    assert not list((tmp_path / "s").glob(".staging-*"))


def test_a_bad_catalogue_is_one_line_naming_the_field(trials, tmp_path):
    bad = tmp_path / "m.toml"
    bad.write_text('format = "mocap.motors/1"\n[[joints.phi1.candidates]]\nname = "x"\nmass_kg = 1.0\n'
                   'drive = { gear_ratio = 100.0, efficiency = 0.8 }\n'
                   'motor = { torque_constant_nm_a = 0.03, resistance_ohm = 1.0, inductance_h = 1e-4, '
                   'rotor_inertia_kgm2 = 1e-6, viscous_friction_nms_rad = 0 }\n'
                   'ratings = { voltage_v = 24.0, continuous_torque_nm = 0.1, peak_torque_nm = "0.3", '
                   'max_speed_rad_s = 500.0 }\n')
    r = invoke(["study", trials[0], "--out", tmp_path / "s", "--motors", bad])
    assert r.exit_code == 2
    assert r.stderr.strip().splitlines() == [
        f"error: {bad}, field 'joints.phi1.candidates[1].ratings.peak_torque_nm': expected a number, got '0.3'"]
    bad.write_text('format = "mocap.motors/1"\n[[joints.phi3.candidates]]\nname = "x"\n')
    r = invoke(["study", trials[0], "--out", tmp_path / "s", "--motors", bad])
    assert r.exit_code == 2 and "did you mean 'phi2'" in r.stderr and len(r.stderr.strip().splitlines()) == 1


def test_the_shipped_example_catalogues_read(rcm_cfg, sar_cfg):
    from mocap.io.motors import read_motor_catalogue

    data = Path(__file__).resolve().parents[2] / "mocap" / "data"
    rcm = read_motor_catalogue(data / "motors_example.toml", joints=[j.name for j in rcm_cfg.actuated])
    sar = read_motor_catalogue(data / "motors_example_sar.toml", joints=[j.name for j in sar_cfg.actuated])
    assert set(rcm) == {"phi1", "phi2", "s3"} and set(sar) == {"q1", "q2", "q3"}
    assert "EXAMPLE" in (data / "motors_example.toml").read_text().splitlines()[0]


def test_study_table_in_trial_toml_leaves_the_fingerprint(tmp_path):
    from mocap.io.trial import read_trial
    from mocap.pipeline.runner import _fingerprint, load_pipeline

    pipe = load_pipeline(Path(__file__).resolve().parents[2] / "pipelines" / "joint-inputs.toml")
    trial = tmp_path / "t"
    trial.mkdir()
    (trial / "trial.toml").write_text("[lowpass]\ncutoff_hz = 5.0\n")
    before = _fingerprint(pipe, read_trial(trial))
    (trial / "trial.toml").write_text('[lowpass]\ncutoff_hz = 5.0\n\n[study]\nsurgeon = "A"\nprocedure = "suturing"\n')
    assert _fingerprint(pipe, read_trial(trial)) == before
    (trial / "trial.toml").write_text('[lowpass]\ncutoff_hz = 4.0\n\n[study]\nsurgeon = "A"\n')
    assert _fingerprint(pipe, read_trial(trial)) != before


def test_study_values_must_be_strings(tmp_path):
    from mocap.core.errors import InputFileError
    from mocap.io.trial import read_trial

    (tmp_path / "trial.toml").write_text("[study]\nsurgeon = 3\n")
    with pytest.raises(InputFileError, match=r"field 'study.surgeon': expected a string"):
        read_trial(tmp_path)


def test_a_second_study_reads_the_cache_and_gives_the_same_file(trials, tmp_path):
    _run(trials, tmp_path / "s")
    first = (tmp_path / "s" / "study.json").read_text()
    assert len(list((tmp_path / "s" / "cache").glob("*.bin"))) == 4
    _run(trials, tmp_path / "s")
    assert (tmp_path / "s" / "study.json").read_text() == first


@pytest.mark.slow
def test_the_page_renders_in_headless_chromium(trials, tmp_path):
    """Every embedded figure decodes in a browser (the page's own script counts them) and the
    page draws more than a blank screen, as for the trial report."""
    import subprocess

    import matplotlib.image as mpimg
    from conftest import client_program

    browser = client_program(("chromium", "chromium-browser", "google-chrome", "google-chrome-stable"),
                             "Debian: apt-get install chromium")
    motors = Path(__file__).resolve().parents[2] / "mocap" / "data" / "motors_example.toml"
    _run(trials, tmp_path / "s", motors=motors, group_by="surgeon")
    page = tmp_path / "s" / "report.html"
    n_img = page.read_text().count("<img ")
    assert n_img == 5                  # three torque–speed clouds, the distributions, the ranges

    def run(*args):
        cmd = [browser, "--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
               "--disable-background-networking", "--disable-component-update", "--disable-sync",
               "--disable-dev-shm-usage", f"--user-data-dir={tmp_path / 'profile'}", *args]
        return subprocess.run(cmd, capture_output=True, text=True, timeout=90, check=False)

    dom = run("--run-all-compositor-stages-before-draw", "--virtual-time-budget=10000", "--dump-dom",
              page.resolve().as_uri())
    assert dom.returncode == 0, dom.stderr[-2000:]
    import re

    body = re.search(r"<body[^>]*>", dom.stdout)
    assert body, dom.stdout[:500]
    assert f'data-images-total="{n_img}"' in body.group(0)
    assert f'data-images-loaded="{n_img}"' in body.group(0)
    shot = tmp_path / "page.png"
    res = run(f"--screenshot={shot}", "--window-size=1400,3000", "--hide-scrollbars", page.resolve().as_uri())
    assert res.returncode == 0 and shot.is_file(), res.stderr[-2000:]
    img = mpimg.imread(shot)
    assert img.shape[:2] == (3000, 1400)
    q = np.round(img[..., :3] * 255).astype(np.uint32).reshape(-1, 3)
    assert np.unique(q[:, 0] << 16 | q[:, 1] << 8 | q[:, 2]).size > 100, "the screenshot is (nearly) one colour"


def test_the_cache_gives_back_the_samples_aligned_and_refuses_a_stale_stamp(tmp_path):
    from mocap.io.study import load_samples, save_samples

    rng = np.random.default_rng(7)
    samples = {"kin.frame": np.arange(5, 1005, dtype=np.int64), "phi1.position": rng.standard_normal(1000),
               "x": np.array([np.nan, -0.0, np.inf])}
    series = {"phi1.velocity": rng.random(333)}
    for stamp in ("a", "a-much-longer-stamp-" * 7):        # header lengths that do not fall on a boundary
        path = tmp_path / f"{len(stamp)}.bin"
        save_samples(path, samples, stamp, series)
        for part, want in (("samples", samples), ("series", series)):
            got = load_samples(path, stamp, part)
            assert list(got) == list(want)
            for k, v in want.items():
                assert got[k].dtype == v.dtype and got[k].flags.aligned
                np.testing.assert_array_equal(got[k], v)
        assert load_samples(path, stamp + "x") is None
    path.write_bytes(path.read_bytes()[:-8])                  # cut short: read again from the CSVs
    assert load_samples(path, stamp) is None


def test_top_digits_are_the_top_bits_of_the_order_keys():
    from mocap.study.quantiles import order_keys, top_digits

    rng = np.random.default_rng(11)
    tiny = np.nextafter(0.0, 1.0)
    v = np.concatenate([rng.standard_normal(5000) * 10.0 ** rng.uniform(-300, 300, 5000),
                        [0.0, -0.0, tiny, -tiny, np.finfo(float).max, -np.finfo(float).max, np.inf, -np.inf]])
    assert np.array_equal(top_digits(v), (order_keys(v) >> np.uint64(48)).astype(np.uint16))
    order = np.argsort(order_keys(v), kind="stable")
    assert np.all(np.diff(v[order]) >= 0)               # the keys sort the numbers


def test_a_group_by_key_no_trial_has_is_warned(trials, tmp_path):
    # a mistyped key would otherwise give one silent "(unset)" group
    _, body = _run(trials, tmp_path / "s", group_by="surgen")
    assert set(body["groups"]) == {"(unset)"}
    assert any("surgen" in w and "no trial" in w for w in body["warnings"])
    _, body = _run(trials, tmp_path / "s2", group_by="surgeon")
    assert not any("surgeon" in w for w in body["warnings"])


def test_a_trial_given_twice_is_counted_once(trials, tmp_path):
    # overlapping globs (trial_* trial_02) must not weigh a trial's samples twice
    again = trials[0].parent / ".." / trials[0].parent.name / trials[0].name    # another spelling
    run, body = _run([trials[0], trials[1], again], tmp_path / "s")
    assert run.included == [str(trials[0]), str(trials[1])]
    exp = _measured(trials[:2])
    v = body["joints"]["phi1"]["velocity"]
    assert [v["p50"], v["p95"], v["n_samples"]] == [*np.percentile(exp["phi1"]["velocity"], [50, 95]),
                                                    exp["phi1"]["velocity"].size]
    assert any("given twice" in w and str(again) in w for w in body["warnings"])


def test_a_misspelled_status_is_an_error_naming_its_row(trials, tmp_path):
    # an unknown status would silently drop the sample from every figure
    import shutil

    t = tmp_path / "t"
    shutil.copytree(trials[0], t)
    p = t / "out" / "joints.csv"
    jd = pd.read_csv(p)
    jd["status"] = jd["status"].astype(object)
    jd.loc[3, "status"] = "measurd"
    jd.to_csv(p, index=False)
    r = invoke(["study", str(t), str(trials[1]), "--out", str(tmp_path / "s")])
    line = [x for x in r.output.splitlines() if x.startswith("error:")]
    assert r.exit_code == 1 and len(line) == 1, r.output
    assert "joints.csv" in line[0] and "row 5" in line[0] and "'status'" in line[0] and "measurd" in line[0]


def test_an_out_that_is_a_file_is_one_line_naming_the_option(trials, tmp_path):
    f = tmp_path / "afile"
    f.write_text("x")
    r = invoke(["study", str(trials[0]), "--out", str(f)])
    line = [x for x in r.output.splitlines() if x.startswith("error:")]
    assert r.exit_code == 2 and len(line) == 1, r.output
    assert "--out" in line[0] and "not a folder" in line[0] and "Errno" not in line[0]
    assert f.read_text() == "x"


def test_the_cache_of_another_robots_study_is_not_taken(trials, tmp_path):
    # the cache held the first robot's joints: a study of the same folder with another
    # robot's joints took it and failed with a KeyError traceback
    out = tmp_path / "s"
    assert invoke(["study", str(trials[0]), "--out", str(out)]).exit_code == 0
    fresh = invoke(["study", str(trials[0]), "--out", str(tmp_path / "s2"), "--robot", "sar"])
    again = invoke(["study", str(trials[0]), "--out", str(out), "--robot", "sar"])
    assert fresh.exit_code == 2 and again.exit_code == 2, again.output
    assert again.exception is None or isinstance(again.exception, SystemExit)
    assert "Traceback" not in again.output and "q1" in again.output and "error:" in again.output


def test_a_trial_without_measured_samples_is_warned(trials, tmp_path):
    # it is aggregated (it adds nothing) but a designer must know it weighs nothing
    import shutil

    t = tmp_path / "t"
    shutil.copytree(trials[0], t)
    for name in ("joints.csv", "torques.csv"):
        p = t / "out" / name
        d = pd.read_csv(p)
        d["status"] = "filled"
        d.to_csv(p, index=False)
    _, body = _run([t, trials[1]], tmp_path / "s")
    assert [w for w in body["warnings"] if str(t) in w and "no measured sample" in w]
    _, body = _run([trials[0], trials[1]], tmp_path / "s2")
    assert not [w for w in body["warnings"] if "no measured sample" in w]
