"""docs/formats.md names every column of every CSV file mocap writes, and only those.

The convention (formats.md, "Conventions"): a column table is a Markdown table whose header's
first cell is ``column``; it belongs to the file named (backticked, ``*.csv``) in the nearest
heading above it; every backticked name in a row's cells but the last (the meaning) is a
column of that file. ``<joint>`` is the one placeholder (a joint of a robot file of one's own);
the shipped robots' columns are spelled out beside it.

The fast tests check the page against the column-name builders of mocap/core/vocabulary.py and
the headers the io writers write from tiny synthetic objects. The slow test writes every file
(``mocap synth``, ``calibrate``, ``run`` of the sar-forces pipeline with ``--table``, ``study``,
``dynamics --robot sar``, ``sar tip-force``, the digitizer's points2d writer) from a 3 s synthetic trial
and compares each file's header with its table, both ways, and the order of the columns.
"""

from __future__ import annotations

import json
import re
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from helpers import invoke

from mocap.core import vocabulary as voc

REPO = Path(__file__).resolve().parents[1]
FORMATS = REPO / "docs" / "formats.md"
PLACEHOLDERS = {"<joint>": "[a-z][a-z0-9]*"}
#: Files whose columns are not written in the order of their table (formats.md says so):
#: motors.csv is written joint after joint, its table is quantity after quantity.
UNORDERED = {"motors.csv"}


def _cells(line: str) -> list[str]:
    line = line.strip().replace("\\|", "\0")
    return [c.strip().replace("\0", "|") for c in line.strip("|").split("|")]


def documented_columns(text: str) -> dict[str, list[str]]:
    """File name -> the columns of its column tables, in the page's order."""
    files: dict[str, list[str]] = {}
    lines = text.splitlines()
    heading, in_code, i = None, False, 0
    while i < len(lines):
        line = lines[i]
        if line.startswith("```"):
            in_code = not in_code
        elif not in_code and line.startswith("#"):
            m = re.search(r"`([^`\s]+\.csv)`", line)
            heading = m.group(1) if m else None
        elif (not in_code and line.startswith("|") and _cells(line)[0] == "column" and i + 1 < len(lines)
              and set(lines[i + 1].replace("|", "").strip()) <= set("-: ")):
            assert heading is not None, f"formats.md line {i + 1}: a column table under a heading naming no CSV file"
            names = files.setdefault(heading, [])
            i += 2
            while i < len(lines) and lines[i].startswith("|"):
                for cell in _cells(lines[i])[:-1]:
                    names += re.findall(r"`([^`]+)`", cell)
                i += 1
            continue
        i += 1
    return files


def _pattern(name: str):
    """A regex for a documented name with a placeholder, else None."""
    if "<" not in name:
        return None
    rx = re.escape(name)
    for ph, sub in PLACEHOLDERS.items():
        rx = rx.replace(re.escape(ph), sub)
    return re.compile(rx + r"\Z")


@pytest.fixture(scope="module")
def doc():
    return documented_columns(FORMATS.read_text(encoding="utf-8"))


def _literal(doc, key):
    return [c for c in doc.get(key, []) if "<" not in c]


# ----------------------------------------------------------------------------- fast


def test_the_parser_reads_the_convention():
    """A test of the test: the file of the nearest heading, every cell but the meaning,
    escaped pipes, tables of other kinds and code blocks ignored."""
    text = "\n".join([
        "### `a.csv` and more", "", "| column | meaning |", "| --- | --- |", "| `x_m`, `y_m` | a `note` |",
        "| `n` | \\|AB\\| with `z` |", "", "| file | holds |", "| --- | --- |", "| `q_m` | `r` |",
        "#### `b.csv`", "```", "| column | meaning |", "| --- | --- |", "| `no` | x |", "```",
        "| column | robot | meaning |", "|---|---|---|", "| `<joint>_v` | `p_v`, `s_v` | `not` |"])
    assert documented_columns(text) == {"a.csv": ["x_m", "y_m", "n"], "b.csv": ["<joint>_v", "p_v", "s_v"]}
    assert _pattern("<joint>_v").match("phi1_v") and not _pattern("<joint>_v").match("phi1_v_x")


def test_the_column_tables_follow_the_convention(doc):
    """Every table names a file; no column twice in a file; no placeholder but <joint>."""
    assert doc, "no column table found in formats.md"
    for key, names in doc.items():
        dup = sorted({c for c in names if names.count(c) > 1})
        assert not dup, f"{key}: listed twice in formats.md: {dup}"
        for c in names:
            assert re.fullmatch(r"[A-Za-z0-9_%<>]+", c), f"{key}: {c!r} is not a column name"
            assert set(re.findall(r"<[^>]*>", c)) <= set(PLACEHOLDERS), f"{key}: unknown placeholder in {c!r}"


def test_the_vocabulary_columns_are_in_their_tables(doc):
    """The column-name builders of mocap.core.vocabulary and of the robot joints, file by file."""
    from mocap.io.robot import SHIPPED_ROBOTS, load_robot_config

    joints = [c + s for s in ("", "_s", "_s2") for c in voc.JOINT_COLUMNS]
    tip = [f"tip_{a}_m" for a in voc.XYZ]
    expected = {
        "markers3d.csv": [*voc.MARKERS3D_COLUMNS, *voc.MARKERS3D_SD_COLUMNS],
        "kinematics.csv": [c for cols in voc.POSITION_COLUMNS.values() for c in cols]
                          + [c for cols in voc.SD_POSITION_COLUMNS.values() for c in cols],
        "joints.csv": joints + tip + [voc.sd_column(c) for c in joints + tip],
        "truth/joints.csv": joints + tip,
        "torques.csv": [*voc.SUPPORT_COLUMNS, *voc.SUPPORT_GRAVITY_COLUMNS],
        "motors.csv": [],
    }
    for robot in SHIPPED_ROBOTS:
        cfg = load_robot_config(robot)
        expected["torques.csv"] += [c for j in cfg.joints for c in (j.torque_column, j.gravity_column)]
        expected["motors.csv"] += [f"{j.name}_{q}" for j in cfg.actuated
                                   for q in ("voltage_v", "current_a", "torque_nm", "speed_rad_s", "error",
                                             f"error_{j.unit}", "saturated")]
    for key, cols in expected.items():
        missing = [c for c in cols if c not in _literal(doc, key)]
        assert not missing, f"docs/formats.md, {key}: columns not named: {missing}"


def test_the_io_writers_headers_are_in_their_tables(doc, tmp_path):
    """markers3d.csv, kinematics.csv (with every SD column) and points2d.csv written by mocap.io
    from tiny synthetic objects: every header column is in its table, in its order."""
    from mocap.core.types import Kinematics, Markers3D, Observations2D
    from mocap.io.kinematics import write_kinematics
    from mocap.io.markers3d import write_markers3d
    from mocap.io.points2d import write_points2d

    T, M = 3, 2
    rng = np.random.default_rng(0)
    arr = lambda: rng.normal(size=(T, M, 3))  # noqa: E731
    frames, time = np.arange(T), np.arange(T) / 100.0
    cov = np.zeros((T, M, 3, 3))
    cov[..., [0, 1, 2], [0, 1, 2]] = 1e-6
    write_markers3d(tmp_path / "m.csv", Markers3D(frames, time, ("A", "B"), arr(), np.ones((T, M)),
                                                  np.full((T, M), 3), covariance_m2=cov))
    status = np.zeros((T, M), np.int8)
    write_kinematics(tmp_path / "k.csv", Kinematics(frames, time, ("A", "B"), arr(), arr(), arr(), arr(), arr(),
                                                    status, status, status, status, position_sd_m=abs(arr()),
                                                    velocity_sd_m_s=abs(arr()), acceleration_sd_m_s2=abs(arr()),
                                                    jerk_sd_m_s3=abs(arr())))
    write_points2d(Observations2D(("c1", "c2"), ("A", "B"), frames, rng.normal(size=(2, T, M, 2))),
                   tmp_path / "p.csv")
    for name, key in (("m.csv", "markers3d.csv"), ("k.csv", "kinematics.csv"), ("p.csv", "points2d.csv")):
        header = list(pd.read_csv(tmp_path / name, nrows=0).columns)
        _check_header(doc, key, header, name)


def _check_header(doc, key, header, where):
    assert key in doc, f"docs/formats.md has no column table for {key} ({where} writes {header})"
    listed = _literal(doc, key)
    missing = [c for c in header if c not in listed]
    assert not missing, f"docs/formats.md, {key}: columns written ({where}) but not named: {missing}"
    assert len(set(header)) == len(header), f"{where}: a column written twice"
    if key not in UNORDERED:
        assert [c for c in listed if c in header] == header, f"{where}: not in the order of formats.md's table"


# ----------------------------------------------------------------------------- slow: every writer


def _header(path):
    return list(pd.read_csv(path, nrows=0).columns)


@pytest.fixture(scope="module")
def written(tmp_path_factory):
    """Doc key -> list of (where, header) for every CSV file the commands write on a 3 s trial."""
    root = tmp_path_factory.mktemp("contract")
    s = root / "s"
    trial = s / "trial_01"

    def ok(args):
        r = invoke(args)
        assert r.exit_code == 0, r.stdout + r.stderr
        return r

    ok(["synth", s, "--seed", "3", "--duration", "3"])
    ok(["calibrate", s / "calib"])
    ok(["run", REPO / "pipelines" / "sar-forces.toml", trial, "--table", root / "batch.csv"])
    out = trial / "out"
    paths = {f"out/{p.name}": (p, p.name) for p in out.glob("*.csv")}
    paths.update({f"truth/{p.name}": (p, f"truth/{p.name}") for p in (s / "truth").glob("*.csv")})
    paths.update({"calib/object.csv": (s / "calib" / "object.csv", "calib/object.csv"),
                  "calib/points2d.csv": (s / "calib" / "points2d.csv", "points2d.csv"),
                  "trial_01/points2d.csv": (trial / "points2d.csv", "points2d.csv"),
                  "--table batch.csv": (root / "batch.csv", "batch.csv")})
    found = {}
    for where, (path, key) in paths.items():
        found.setdefault(key, []).append((where, _header(path)))

    # `mocap study` over the trial (its RCM dynamics, before the SAR's replace them)
    ok(["study", trial, "--out", root / "study", "--include-doubtful"])
    found["study.csv"] = [("mocap study", _header(root / "study" / "study.csv"))]

    # the SAR robot's dynamics (torques.csv and motors.csv of `mocap dynamics --robot sar`)
    saved = {n: _header(out / n) for n in ("torques.csv", "motors.csv")}
    ok(["dynamics", trial, "--robot", "sar"])
    for n in ("torques.csv", "motors.csv"):
        assert _header(out / n) != saved[n]
        found[n].append((f"dynamics --robot sar: {n}", _header(out / n)))
    ok(["study", trial, "--out", root / "study_sar", "--robot", "sar", "--include-doubtful",
        "--motors", REPO / "mocap" / "data" / "motors_example_sar.toml"])
    found["study.csv"].append(("mocap study --robot sar", _header(root / "study_sar" / "study.csv")))

    # `mocap sar tip-force` on the trial's own SAR poses and sensor forces
    sj, sf = pd.read_csv(out / "sar_joints.csv"), pd.read_csv(out / "sar_forces.csv")
    support = json.loads((out / "quality.json").read_text())["sar"]["support_m"]
    traj = pd.DataFrame({"frame": sj["frame"], "time_s": sj["time_s"],
                         **{f"{a}_m": sj[f"{a}_m"] for a in ("ax", "ay", "az")},
                         **{f"b{a}_m": support[i] for i, a in enumerate("xyz")},
                         **{f"f{a}_n": sf[f"fa_{a}_n"] for a in "xyz"}}).dropna()
    traj.to_csv(root / "traj.csv", index=False)
    ok(["sar", "tip-force", root / "traj.csv", "--mass-kg", "1.611", "--com-m", "0.115", "--length-m", "0.40"])
    found["TRAJ_tipforce.csv"] = [("sar tip-force", _header(root / "traj_tipforce.csv"))]

    # the writer of `mocap digitize` (mocap.io.points2d.write_points2d)
    from mocap.io.points2d import read_points2d, write_points2d

    write_points2d(read_points2d(trial / "points2d.csv"), root / "digitized.csv")
    found["points2d.csv"].append(("write_points2d", _header(root / "digitized.csv")))
    return found


@pytest.mark.slow
def test_every_column_written_is_named_in_its_table(doc, written):
    for key, headers in written.items():
        for where, header in headers:
            _check_header(doc, key, header, where)


@pytest.mark.slow
def test_every_column_named_is_written(doc, written):
    """Each literal name of a table is in some header of that file; each placeholder name
    matches some column written; each table's file is written."""
    assert set(doc) <= set(written), f"tables for files nothing wrote: {sorted(set(doc) - set(written))}"
    for key, names in doc.items():
        seen = {c for _, header in written[key] for c in header}
        never = [c for c in names if "<" not in c and c not in seen]
        assert not never, f"docs/formats.md, {key}: named but never written: {never}"
        for c in names:
            rx = _pattern(c)
            if rx is not None:
                assert any(rx.match(w) for w in seen), f"docs/formats.md, {key}: {c!r} matches no column written"
