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
    assert cmds["triangulate"].endswith("triangulate.py")                      # 10^5 and 10^6 points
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
    import json

    record = json.loads((tmp_path / "r.json").read_text())                   # the record beside the log
    assert record["format"] == "mocap-bench-1" and record["profile"] == "full"
    assert set(record["machine"]) >= {"cpu", "cpus", "cores", "memory", "os", "python", "numpy", "packages"}
    assert [(s["name"], s["rc"]) for s in record["steps"]] == [("hello", 0), ("fails", 3)]
    assert record["steps"][0]["output"][0].startswith("hi from ") and record["steps"][0]["wall_s"] > 0
    md = (tmp_path / "r.md").read_text()
    assert md.startswith("# mocap benchmarks, ") and "## fails: FAILED (exit 3)" in md
    assert not list(tmp_path.glob("*.partial"))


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


# --- the record, its Markdown, and the documents' bench blocks ----------------------------------

TRI_LINES = ["  100,000 points, 4 cameras: vectorised   2.06 M points/s (depth-weighted, 3 solves:  1.43 M/s); "
             "lstsq loop   34.2 k points/s; ratio     60x (   42x weighted)",
             "10-minute trial (60,000 frames x 2 markers x 4 cameras, 465,504 observations): read 0.07 s, "
             "solve 0.11 s, write 0.11 s; whole `mocap triangulate` command 2.90 s"]
DYN_LINES = ["robot rcm: 3 joints (3 driven), trial 60 s at 100 Hz (6001 frames)",
             "stage                                wall s  trial s  RT factor      nfev    peak err  peak |i| A",
             "inverse dynamics (rnea + gravity)     0.002       60       3106",
             "drives decoupled servo                 0.40       60      150.0     60001   79.44 arcsec      0.2574",
             "drives coupled LSODA                   4.00       60       15.0     15878   79.51 arcsec      0.2601",
             "(peak err: tracking error of joint phi1; RT factor = trial duration / wall time)"]
MACHINE = {"cpu": "Test CPU 9000", "cpus": 4, "cores": 2, "topology": "1 socket(s) x 2 core(s) x 2 thread(s)",
           "memory": "8.0 GiB", "os": "Linux-test", "python": "3.11.7", "numpy": "2.4.6",
           "packages": {"numpy": "2.4.6", "scipy": "1.17.1"}, "environment": {}}


def make_record(run_all, outputs, rcs=None, profile="full"):
    """A record as bench/run_all.py writes it, from hand-written step outputs (nothing is run)."""
    import datetime as dt

    steps = {s.name: s for s in run_all.profile_steps(profile)}
    ran = []
    for name, lines in outputs.items():
        s = steps[name]
        s.result = {"rc": (rcs or {}).get(name, 0), "wall": 12.34, "cpu": 10.0, "lines": lines, "summary": [],
                    "load_before": "0.10 0.20 0.30", "started": "10:00:00"}
        ran.append(s)
    start = dt.datetime(2026, 12, 25, 10, 0, 0, tzinfo=dt.timezone.utc)
    return run_all.build_record(ran, profile, "", start, start + dt.timedelta(minutes=21), MACHINE,
                                ("abc1234", "main", []), "0.1 0.1 0.1", "0.2 0.2 0.2")


def test_aligned_table_splits_at_two_spaces(run_all):
    md = run_all.aligned_table(DYN_LINES[1:5])
    assert md.splitlines() == [
        "| stage | wall s | trial s | RT factor | nfev | peak err | peak \\|i\\| A |",
        "| --- | --- | --- | --- | --- | --- | --- |",
        "| inverse dynamics (rnea + gravity) | 0.002 | 60 | 3106 |  |  |  |",        # padded at the end
        "| drives decoupled servo | 0.40 | 60 | 150.0 | 60001 | 79.44 arcsec | 0.2574 |",
        "| drives coupled LSODA | 4.00 | 60 | 15.0 | 15878 | 79.51 arcsec | 0.2601 |"]
    indented = ["                          CPU (s)  / report stage", "report stage       1.90            1.00"]
    assert run_all.aligned_table(indented).splitlines()[0] == "|  | CPU (s) | / report stage |"
    assert run_all.aligned_table(["a  b", "1  2  3"]) is None                  # more cells than the heading
    assert run_all.aligned_table(["a  b"]) is None


def test_extract_selects_the_part(run_all):
    F = run_all.Figures
    lines = ["x", "== 6,000", "ours  ms", "a  1", "", "== 60,000", "ours  ms", "b  2", "note alone", "c  3"]
    assert run_all.extract(lines, F("k", "", r"^ours")) == ["ours  ms", "a  1"]                  # to a blank line
    assert run_all.extract(lines, F("k", "", r"^ours", nth=1)) == ["ours  ms", "b  2", "note alone", "c  3"]
    assert run_all.extract(lines, F("k", "", r"^ours", nth=1, table=True)) == ["ours  ms", "b  2"]  # one-cell line
    assert run_all.extract(lines, F("k", "", r"^== ", every=True)) == ["== 6,000", "== 60,000"]
    assert run_all.extract(lines, F("k", "", r"^== ", stop=2)) == ["== 6,000", "ours  ms"]
    assert run_all.extract(lines, F("k", "", r"^x", stop="end")) == lines
    assert run_all.extract(lines, F("k", "", r"^absent")) == []
    assert "no `k` figures" in run_all.render_figures(lines, F("k", "", r"^absent"))


def test_triangulate_table_keeps_the_printed_figures(run_all):
    md = run_all.triangulate_table(TRI_LINES[:1])
    assert "| 100,000, 4 | eq 4 as printed | 2.06 M points/s | 60 × (loop 34.2 k points/s) |" in md
    assert "| 100,000, 4 | default, depth re-weighting (3 solves) | 1.43 M points/s | 42 × |" in md
    assert run_all.triangulate_table(["something else"]).startswith("```text")   # unknown layout: kept as text


def test_machine_info_names_cpu_cores_python_numpy(run_all):
    import os
    import platform

    import numpy

    info = run_all.machine_info()
    assert info["cpu"] and info["cpu"] != "unknown CPU"
    assert info["cpus"] == os.cpu_count() and 1 <= info["cores"] <= info["cpus"]
    assert info["python"] == platform.python_version()
    assert info["numpy"] == numpy.__version__ == info["packages"]["numpy"]
    assert re.fullmatch(r"[\d.]+ GiB", info["memory"])
    stamp = run_all.machine_stamp({"machine": info})
    assert stamp.startswith(info["cpu"]) and f"Python {info['python']}" in stamp and f"numpy {numpy.__version__}" in stamp


def test_markdown_rendering_of_a_record(run_all):
    record = make_record(run_all, {"triangulate": TRI_LINES, "dynamics-rcm": DYN_LINES}, rcs={"dynamics-rcm": 1})
    md = run_all.render_markdown(record, "bench/results/x.json")
    assert "| CPU | Test CPU 9000 |" in md and "| Python | 3.11.7 |" in md and "numpy 2.4.6" in md
    assert ("_Measured 2026-12-25 by `make bench` on Test CPU 9000, 2 cores (4 threads), 8.0 GiB, Python 3.11.7, "
            "numpy 2.4.6 (git abc1234; bench/results/x.json); step `triangulate`: `python bench/triangulate.py`, "
            "12 s wall._") in md
    assert "60 × (loop 34.2 k points/s)" in md and "whole `mocap triangulate` command 2.90 s" in md
    assert "## dynamics-rcm: FAILED (exit 1)" in md
    assert "| date | 2026-12-25 10:00:00 UTC, 21.0 min in all |" in md


def test_update_blocks_round_trip(run_all):
    doc = ("# Title\n\nprose before\n\n<!-- bench: triangulate.speed -->\nold table\n<!-- /bench -->\n\n"
           "between\n\n<!-- bench: triangulate.trial dynamics-rcm.drives -->\nold\ntext\n<!-- /bench -->\n\n"
           "<!-- bench: accuracy-summary -->\nnot run\n<!-- /bench -->\nafter\n")
    record = make_record(run_all, {"triangulate": TRI_LINES, "dynamics-rcm": DYN_LINES})
    new, done, kept = run_all.update_blocks(doc, record, "bench/results/x.json", "DOC.md")
    assert done == ["triangulate.speed", "triangulate.trial", "dynamics-rcm.drives"]
    assert kept == ["accuracy-summary"]                                       # not in the run: left as it was
    assert "<!-- bench: accuracy-summary -->\nnot run\n<!-- /bench -->" in new
    assert "old table" not in new and "old\ntext" not in new
    # outside the blocks nothing changes
    strip = lambda t: run_all.BLOCK.sub(lambda m: m.group("ref"), t)     # noqa: E731
    assert strip(new) == strip(doc)
    bodies = {m.group("ref"): m.group("body") for m in run_all.BLOCK.finditer(new)}
    assert bodies["triangulate.speed"].startswith("_Measured 2026-12-25 by `make bench` on Test CPU 9000")
    assert "| 100,000, 4 | eq 4 as printed | 2.06 M points/s |" in bodies["triangulate.speed"]
    both = bodies["triangulate.trial dynamics-rcm.drives"]
    assert both.count("_Measured 2026-12-25") == 2                            # one stamp per step
    assert "| drives coupled LSODA | 4.00 | 60 | 15.0 |" in both and "read 0.07 s" in both
    assert run_all.update_blocks(new, record, "bench/results/x.json", "DOC.md")[0] == new   # a second pass: same


def test_a_failed_step_keeps_its_block(run_all):
    doc = "<!-- bench: dynamics-rcm -->\nearlier figures\n<!-- /bench -->\n"
    record = make_record(run_all, {"dynamics-rcm": DYN_LINES}, rcs={"dynamics-rcm": 1})
    assert run_all.update_blocks(doc, record)[0] == doc


@pytest.mark.parametrize("doc, message", [
    ("a\n<!-- bench: triangulate -->\nno end\n", r"DOC\.md: 1 bench block openings and 0 closings .*near line 2"),
    ("<!-- bench: nosuchstep -->\nx\n<!-- /bench -->\n", r"DOC\.md, line 1: block names 'nosuchstep'"),
    ("\n\n<!-- bench: triangulate.nokey -->\nx\n<!-- /bench -->\n", r"DOC\.md, line 3: block names 'triangulate\.nokey'"),
])
def test_malformed_blocks_are_one_line_errors(run_all, doc, message):
    record = make_record(run_all, {"triangulate": TRI_LINES})
    with pytest.raises(ValueError, match=message):
        run_all.update_blocks(doc, record, None, "DOC.md")


def test_update_docs_cli_rewrites_from_a_full_record_only(run_all, tmp_path, capsys):
    import json

    doc = tmp_path / "README.md"
    doc.write_text("x\n<!-- bench: triangulate.speed -->\nold\n<!-- /bench -->\n")
    (tmp_path / "docs").mkdir()
    full = tmp_path / "full.json"
    full.write_text(json.dumps(make_record(run_all, {"triangulate": TRI_LINES})))
    assert run_all.update_docs(full, root=tmp_path) == ["README.md: 1 block(s) rewritten"]
    assert "2.06 M points/s" in doc.read_text() and "; full.json); step `triangulate`" in doc.read_text()
    assert not list(tmp_path.glob("*.partial"))

    quick = tmp_path / "quick.json"
    quick.write_text(json.dumps(make_record(run_all, {"triangulate": TRI_LINES}, profile="quick")))
    bad = tmp_path / "bad.json"
    bad.write_text("{not json")
    other = tmp_path / "other.json"
    other.write_text('{"format": "something"}')
    for path, message in ((quick, "field 'profile': expected a full run"), (bad, "line 1: not JSON"),
                          (other, "field 'format': expected 'mocap-bench-1'"), (tmp_path / "none.json", "cannot read")):
        assert run_all.main(["--update-docs", str(path)]) == 2
        err = capsys.readouterr().err
        assert err.startswith(f"error: {path}: ") and message in err and len(err.strip().splitlines()) == 1


def test_the_repository_documents_agree_with_the_steps(run_all):
    """Every README bench section holds a block of its step, every block names real figures, the map is current."""
    assert run_all.check_docs() == []
    readme = (ROOT / "README.md").read_text()
    refs = run_all.block_refs(readme)
    assert {"triangulate", "pipeline.wall", "batch", "digitize", "accuracy-summary"} <= set(refs)
    figs = run_all.figures_by_step()
    for ref in refs:
        name, _, key = ref.partition(".")
        assert name in figs and (not key or key in figs[name]), ref


def test_full_profile_fits_the_time_budget(run_all):
    """`make bench` is meant to take at most 30 minutes on an idle 2-core machine (the steps' estimates)."""
    assert sum(s.estimate_s for s in run_all.profile_steps("full")) <= 30 * 60
    assert run_all.main(["--quick", "--list"]) == 0


def test_check_docs_finds_a_section_without_its_block(run_all, tmp_path):
    import shutil

    for rel in ["README.md", "bench/README.md", *(p.relative_to(ROOT).as_posix() for p in (ROOT / "docs").glob("*.md"))]:
        (tmp_path / rel).parent.mkdir(parents=True, exist_ok=True)
        shutil.copy(ROOT / rel, tmp_path / rel)
    readme = (tmp_path / "README.md").read_text()
    block = re.search(r"<!-- bench: batch -->\n.*?<!-- /bench -->\n", readme, re.S).group(0)
    (tmp_path / "README.md").write_text(readme.replace(block, "").replace("<!-- bench: digitize -->",
                                                                          "<!-- bench: digitize.nokey -->"))
    problems = run_all.check_docs(tmp_path)
    assert any(p.startswith("README.md section 'Batch': no bench block") for p in problems), problems
    assert any("block 'digitize.nokey' names no step" in p for p in problems), problems
    # --strict: a block still holding the placeholder of a step `make bench` has not written
    placeholder = "<!-- bench: batch -->\n_Not yet re-measured by `make bench` (step `batch`)._\n<!-- /bench -->\n"
    (tmp_path / "README.md").write_text(readme.replace(block, placeholder))
    strict = run_all.check_docs(tmp_path, strict=True)
    assert any("block 'batch' not yet written by `make bench`" in p for p in strict), strict
    assert not any("not yet written" in p for p in run_all.check_docs(tmp_path))    # only with --strict


def test_latest_full_record_skips_quick_and_partial_runs(run_all, tmp_path):
    import json
    import os

    with pytest.raises(ValueError, match="no record of a full run"):
        run_all.latest_full_record(tmp_path)
    for i, (name, profile, only) in enumerate([("a.json", "full", ""), ("b.json", "full", ""),
                                               ("c.json", "quick", ""), ("d.json", "full", "triangulate")]):
        (tmp_path / name).write_text(json.dumps({"format": "mocap-bench-1", "profile": profile, "only": only}))
        os.utime(tmp_path / name, (1000 + i, 1000 + i))
    (tmp_path / "e.json").write_text("{broken")
    assert run_all.latest_full_record(tmp_path) == tmp_path / "b.json"
