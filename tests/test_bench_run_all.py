"""bench/run_all.py (``make bench``): its steps name real scripts and options, its summaries
compute what they say, and its result file carries the header the README's tables cite."""

from __future__ import annotations

import importlib.util
import re
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def run_all():
    spec = importlib.util.spec_from_file_location("bench_run_all", ROOT / "bench" / "run_all.py")
    module = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = module              # its dataclass looks its module up
    spec.loader.exec_module(module)
    yield module
    sys.modules.pop(spec.name, None)


@pytest.mark.parametrize("profile", ["full", "quick", "long"])
def test_steps_name_existing_scripts_and_their_options(run_all, profile):
    steps = run_all.profile_steps(profile)
    assert len({s.name for s in steps}) == len(steps)
    for step in steps:
        for cmd in step.commands:
            assert cmd[0] == "{py}"
            if cmd[1].startswith("bench/"):
                text = (ROOT / cmd[1]).read_text()
                for opt in (a for a in cmd[2:] if a.startswith("--")):
                    assert f'"{opt}"' in text, f"{step.name}: {cmd[1]} has no option {opt}"
        if step.name != "session" and any("{session}" in a for c in step.commands for a in c):
            assert "session" in [s.name for s in steps[: steps.index(step)]], f"{step.name} before its session"


def test_full_profile_runs_the_cited_configurations(run_all):
    """The configurations README.md and docs/ quote, verbatim."""
    cmds = {s.name: " ".join(a for c in s.commands for a in c) for s in run_all.profile_steps("full")}
    assert cmds["calibrate"].endswith("calibrate.py --seeds 1,2,3,4,5,6,7,8 --calib-frames 1,10")
    assert cmds["uncertainty"].endswith("uncertainty.py")                      # 40 seeds x 20 s, 300, 600 s
    assert cmds["batch"].endswith("--trials 20 --duration 10 --runs 1,2,cluster --rounds 2")
    assert cmds["pipeline"].endswith("--methods servo,RK45 --cli-runs 5")
    assert "--methods servo,servo-nounc --warm" in cmds["pipeline-warm"]
    assert [n for n in cmds if n.startswith("accuracy-seed")] == [f"accuracy-seed{s}" for s in range(1, 9)]


def test_gap_filling_summary_pools_by_samples(run_all):
    def step(rows, rc=0):
        s = run_all.Step("a", [], 1, tags=("accuracy-seeds",))
        lines = ["calibration: ...", "gap filling on the triangulated data (filled samples vs truth, mm RMS):"]
        lines += [f"  {name:28s} {rms:6.2f}  ({n} samples)" for name, rms, n in rows] + ["", "trocar estimate: x"]
        s.result = {"rc": rc, "lines": lines}
        return s

    steps = [step([("default (cubic LS over 8+8)", 1.0, 1), ("linear", 2.0, 1)]),
             step([("default (cubic LS over 8+8)", 3.0, 3), ("linear", 2.0, 3)]),
             step([("default (cubic LS over 8+8)", 99.0, 5), ("linear", 1.0, 5)], rc=1)]   # failed: left out
    out = "\n".join(run_all.summarise_gap_filling(steps))
    assert "over 2 seeds" in out
    default = re.search(r"default \(cubic LS over 8\+8\)\s+([\d.]+)\s+([\d.]+)", out)
    assert float(default.group(1)) == pytest.approx(7 ** 0.5, abs=0.005)      # sqrt((1*1 + 9*3) / 4)
    assert float(default.group(2)) == pytest.approx(2.0)                      # mean of 1 and 3
    assert "below linear on 1 of 2 seeds" in out


def test_import_summary_reads_importtime(run_all):
    lines = ["import time: self [us] | cumulative | imported package",
             "import time:       120 |     850000 |   scipy.signal",
             "import time:        50 |     300000 | pandas",
             "import time:        10 |         20 | pandas"]                      # a later line is ignored
    out = "\n".join(run_all.summarise_imports(lines))
    assert re.search(r"scipy\.signal\s+0\.85 s", out) and re.search(r"pandas\s+0\.30 s", out)
    assert re.search(r"pinocchio\s+\(not imported\)", out)


def test_result_file_header_steps_and_staging(run_all, tmp_path, monkeypatch, capsys):
    steps = [run_all.Step("hello", [["{py}", "-c", "import sys; print('hi from', sys.argv[1])", "{tmp}"]], 1),
             run_all.Step("fails", [["{py}", "-c", "import sys; sys.exit(3)"], ["{py}", "-c", "print('never')"]], 1)]
    monkeypatch.setattr(run_all, "profile_steps", lambda profile: steps)
    out = tmp_path / "r.txt"
    assert run_all.main(["--out", str(out)]) == 1                               # a step failed
    text = out.read_text()
    assert not (tmp_path / "r.txt.partial").exists()
    for pattern in (r"^date: \d{4}-\d\d-\d\d \d\d:\d\d:\d\d UTC$", r"^git: \w+ \(branch ", r"^cpu: ",
                    r"^cores: \d+ logical CPUs", r"^memory: [\d.]+ GiB$", rf"^python: {sys.version.split()[0]} ",
                    r"^packages: numpy \d", r"^load average at start", r"^   load average before: [\d.]+ [\d.]+ [\d.]+"):
        assert re.search(pattern, text, re.M), pattern
    assert re.search(r"^hi from \S*mocap-bench-all-", text, re.M)               # {tmp} substituted
    assert "never" not in text                                                 # commands stop at a failure
    assert re.search(r"^-- hello: exit 0, wall [\d.]+ s", text, re.M)
    assert re.search(r"^fails\s+3\s", text, re.M) and "FAILED: fails" in text
    assert "hi from" in capsys.readouterr().out                              # printed as it comes too


def test_coverage_summary_spreads_the_seed_rows(run_all):
    lines = ["Coverage of ±1.96σ on measured interior samples (20 s sessions)",
             "seed    position   velocity       phi1       phi2         s3   trocar d²",
             "   0      99.7%      93.8%      93.3%      95.3%      89.6%       3.39",
             "   1      94.5%      94.6%      95.1%      89.2%      96.3%       1.55",
             "  12      90.0%      95.0%      94.0%      90.0%      74.0%       9.00",
             "all       94.7%      94.5%      94.1%      91.5%      86.6%       67% inside"]
    out = "\n".join(run_all.summarise_coverage(lines))
    assert "over 3 seeds" in out
    assert re.search(r"position\s+90\.0- 99\.7 %\s+SD\s+4\.9 %", out)          # SD of 99.7, 94.5, 90.0
    assert re.search(r"s3\s+74\.0- 96\.3 %", out)
    assert "mean 4.65" in out and "in 2 of 3" in out
