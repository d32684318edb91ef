"""The command line matches its documentation (issue 27, item 4, and the CLI side of item 5).

The command tree of ``mocap/cli.py`` (``typer.main.get_command(app)``) is compared with
docs/cli.md (every option of every command in its command's table, and nothing else there),
with README's command table and with every ``mocap COMMAND --option`` that README and docs/
show. Then what ``--help`` prints (no ``<bool>``, the help texts as written, brackets
kept), ``mocap --version``, the progress lines of a batch whose output is not a terminal,
and option conflicts refused before any work.
"""

from __future__ import annotations

import os
import re
import subprocess
import sys
import time
from pathlib import Path

import pytest
import typer.main

from helpers import invoke, make_calibrated_session, mocap_argv, pipeline_toml
from mocap.cli import app

REPO = Path(__file__).resolve().parents[1]
CLI_MD = REPO / "docs" / "cli.md"
README = REPO / "README.md"
DOCS = [README, *sorted((REPO / "docs").glob("*.md"))]

#: A long option (``--force``, ``--no-force``) or a short one (``-o``) as a whole word.
LONG = re.compile(r"(?<![\w-])--[a-z][a-z0-9-]*")
ANY_OPTION = re.compile(r"(?<![\w-])(?:--[a-z][a-z0-9-]*|-[a-zA-Z])(?![\w-])")


def _tree() -> dict:
    """Command path ("" for ``mocap`` itself, "run", "sar identify") -> click command."""
    found = {}

    def walk(cmd, path):
        found[path] = cmd
        for name, sub in sorted(getattr(cmd, "commands", {}).items()):
            walk(sub, f"{path} {name}".strip())

    walk(typer.main.get_command(app), "")
    return found


TREE = _tree()
GROUPS = {p for p, c in TREE.items() if getattr(c, "commands", None)}
LEAVES = sorted(set(TREE) - GROUPS)


def _options(path) -> set:
    """Every option string ``mocap PATH`` takes (``--help`` included)."""
    names = {"--help"}
    for p in TREE[path].params:
        if p.param_type_name == "option" and not p.hidden:
            names.update(p.opts)
            names.update(p.secondary_opts)
    return names


def _command_of(mention: str) -> str:
    """The command path of ``mocap run ... --force`` ("run"); "" for ``mocap --version``."""
    path = ""
    for word in mention.split()[1:]:
        if f"{path} {word}".strip() not in TREE:
            break
        path = f"{path} {word}".strip()
    return path


def _mentions(text: str) -> list:
    """The ``mocap ...`` command lines of a Markdown text: inline code spans and the lines of
    fenced code blocks that start with ``mocap``."""
    spans = re.findall(r"`(mocap(?: [^`]*)?)`", text)
    for block in re.findall(r"^```[^\n]*\n(.*?)^```", text, flags=re.M | re.S):
        spans += [ln.strip() for ln in block.splitlines() if ln.strip().startswith("mocap ")]
    return spans


def _sections() -> dict:
    """docs/cli.md: command path -> the text of its section (headings ``## `mocap PATH```)."""
    parts = re.split(r"^## ", CLI_MD.read_text(encoding="utf-8"), flags=re.M)
    found = {}
    for part in parts[1:]:
        head, _, body = part.partition("\n")
        m = re.fullmatch(r"`mocap((?: [a-z-]+)*)`", head.strip())
        if m:
            found[m.group(1).strip()] = body
    return found


def _table_options(section: str) -> set:
    """The options named in the first column of a section's option table."""
    found = set()
    for line in section.splitlines():
        m = re.match(r"^\|([^|]*)\|", line)
        if m and "`-" in m.group(1):
            found.update(ANY_OPTION.findall(m.group(1)))
    return found


def _flat(text: str) -> str:
    """Text without any whitespace: what survives click's re-wrapping of help texts."""
    return "".join(text.split())


# ------------------------------------------------------------------ docs against the tree
def test_the_tree_has_the_commands_the_docs_describe():
    assert {"synth", "calibrate", "triangulate", "run", "dynamics", "digitize", "report",
            "sar identify", "sar tip-force"} <= set(LEAVES)


@pytest.mark.parametrize("path", ["", *LEAVES])
def test_every_option_is_in_docs_cli_md_under_its_command(path):
    sections = _sections()
    assert path in sections, f"docs/cli.md has no section '## `mocap {path}`'".replace("mocap `", "mocap`")
    documented = _table_options(sections[path])
    expected = _options(path) - ({"--help"} if path else set())
    assert documented == expected, (f"mocap {path}: options not in docs/cli.md: {sorted(expected - documented)}; "
                                    f"in docs/cli.md but not in the command: {sorted(documented - expected)}")
    for arg in (p for p in TREE[path].params if p.param_type_name == "argument"):
        assert arg.name.upper() in sections[path], f"mocap {path}: argument {arg.name.upper()} not in its usage line"


@pytest.mark.parametrize("path", ["", *LEAVES])
def test_every_option_a_cli_md_section_names_exists(path):
    """The prose of a command's section names only that command's options (another
    command's options only inside a ``mocap OTHER ...`` span, checked below)."""
    text = re.sub(r"`mocap [^`]*`", "", _sections()[path])
    unknown = sorted(set(LONG.findall(text)) - _options(path))
    assert not unknown, f"docs/cli.md, mocap {path}: {unknown} are not options of the command"


@pytest.mark.parametrize("doc", DOCS, ids=lambda p: str(p.relative_to(REPO)))
def test_every_option_shown_after_a_command_exists(doc):
    bad = []
    for mention in _mentions(doc.read_text(encoding="utf-8")):
        path = _command_of(mention)
        bad += [(mention, o) for o in LONG.findall(mention) if o not in _options(path)]
    assert not bad, f"{doc.name}: options that `mocap` does not have: {bad}"


def test_readme_command_table_has_every_command_and_only_real_options():
    text = README.read_text(encoding="utf-8")
    rows = [ln for ln in text.splitlines() if ln.startswith("| `mocap ")]
    seen = set()
    for row in rows:
        path = _command_of(re.match(r"^\| `(mocap[^`]*)`", row).group(1))
        seen.add(path)
        unknown = sorted(set(LONG.findall(row)) - _options(path))
        assert not unknown, f"README command table, mocap {path}: {unknown} are not options of the command"
    assert seen == set(LEAVES)
    assert "docs/cli.md" in text.split("| command | reads | writes |")[0].rsplit("## Commands", 1)[1]


def test_readme_says_what_calibration_digitising_writes():
    """On main README promised out/digitize.json and out/overlay/ for the cube too."""
    row = next(ln for ln in README.read_text(encoding="utf-8").splitlines() if ln.startswith("| `mocap digitize"))
    assert "calib/overlay/<camera>.png" in row and "no digitize.json" in row


# ------------------------------------------------------------------ what --help prints
@pytest.mark.parametrize("path", sorted(TREE))
def test_help_shows_the_help_texts_as_written_and_no_bool_metavar(path):
    r = invoke([*path.split(), "--help"])
    assert r.exit_code == 0, r.stdout + r.stderr
    out = r.stdout
    assert "<bool>" not in out and "BOOLEAN" not in out
    cmd = TREE[path]
    texts = [cmd.help or ""] if path else []
    texts += [p.help for p in cmd.params if getattr(p, "help", None) and not getattr(p, "hidden", False)]
    for text in texts:
        first = text.split("\n\n")[0]
        assert _flat(first) in _flat(out), f"mocap {path} --help lost part of {first!r}"


def test_digitize_help_keeps_brackets():
    """On main rich read ``[video]`` and ``[u, v]`` as markup and dropped them."""
    out = " ".join(invoke(["digitize", "--help"]).stdout.split())
    assert "trial.toml [video]" in out
    assert "{camera: {point: [u, v]}}" in out


def test_dynamics_help_names_every_method():
    from mocap.core.robots import METHODS

    out = invoke(["dynamics", "--help"]).stdout
    assert [m for m in METHODS if m not in out] == []


@pytest.mark.parametrize("path", LEAVES)
def test_on_off_options_are_pairs(path):
    for p in TREE[path].params:
        if p.param_type_name == "option" and p.is_flag and not p.count:
            long = [o for o in p.opts if o.startswith("--")]
            assert p.secondary_opts == [f"--no-{long[0][2:]}"], (path, p.opts, p.secondary_opts)


def test_help_shows_the_pairs():
    out = invoke(["run", "--help"]).stdout
    for pair in ("--force / --no-force", "--strict / --no-strict"):
        assert pair in out
    assert re.search(r"--quiet / --no-quiet|-q, --quiet / --no-quiet", out)


# ------------------------------------------------------------------ on/off options take no value
@pytest.fixture
def bare_trial(tmp_path):
    trial = tmp_path / "trial_01"
    trial.mkdir()
    pipeline = tmp_path / "tri.toml"
    pipeline.write_text(pipeline_toml("tri", "triangulate"))
    return pipeline, trial


def _error_line(r, code=2):
    assert r.exit_code == code, r.stdout + r.stderr
    lines = [ln for ln in r.stderr.splitlines() if ln.strip()]
    assert len(lines) == 1 and lines[0].startswith("error: "), r.stderr
    return lines[0]


def test_a_value_after_an_on_off_option_is_refused(bare_trial, tmp_path, monkeypatch):
    """On main ``--force true`` ran a trial folder called 'true'."""
    monkeypatch.chdir(tmp_path)
    pipeline, trial = bare_trial
    line = _error_line(invoke(["run", pipeline, trial, "--force", "true"]))
    assert "'true'" in line and "--force" in line and "take no value" in line
    assert not (trial / "out").exists()
    line = _error_line(invoke(["run", pipeline, trial, "--strict", "False"]))
    assert "'False'" in line and "--strict" in line
    line = _error_line(invoke(["report", trial, "--html-only", "yes"]))
    assert "'yes'" in line and "--html-only" in line


def test_an_existing_folder_called_true_is_a_trial(bare_trial, tmp_path, monkeypatch):
    """The refusal is for words that name nothing: a real folder 'true' is run as a trial."""
    monkeypatch.chdir(tmp_path)
    pipeline, trial = bare_trial
    (tmp_path / "true").mkdir()
    r = invoke(["run", pipeline, trial, "--force", "true"])
    assert "take no value" not in r.stderr
    assert "true" in r.stdout          # in the end table, with its own reason


def test_end_table_keeps_brackets_in_trial_names(tmp_path):
    """On main rich read the ``[b]`` of a trial folder ``trial[b]`` as markup (bold) and printed ``trial``."""
    trial = tmp_path / "trial[b]"
    trial.mkdir()
    pipeline = tmp_path / "tri.toml"
    pipeline.write_text(pipeline_toml("tri", "triangulate"))
    r = invoke(["run", pipeline, trial])
    assert r.exit_code in (1, 2), r.stdout + r.stderr
    assert "trial[b]" in r.stdout


# ------------------------------------------------------------------ --version
def _pyproject_version() -> str:
    try:
        import tomllib
    except ModuleNotFoundError:   # Python 3.10
        import tomli as tomllib
    return tomllib.loads((REPO / "pyproject.toml").read_text())["project"]["version"]


def test_version():
    import mocap

    r = invoke(["--version"])
    assert r.exit_code == 0 and r.stdout == f"mocap {mocap.__version__}\n"
    assert mocap.__version__ == _pyproject_version()


_IMPORTS = ("import sys, time\nt = time.perf_counter()\nfrom mocap.cli import app\n"
            "try:\n    app({args!r})\nexcept SystemExit as e:\n    code = e.code\n"
            "heavy = sorted(m for m in ('numpy', 'pandas', 'scipy', 'matplotlib', 'cv2', 'pinocchio') if m in sys.modules)\n"
            "print('RESULT', code, heavy, round(time.perf_counter() - t, 3), file=sys.stderr)\n")


@pytest.mark.parametrize("args", [["--version"], ["--help"], ["run", "--help"]])
def test_version_and_help_import_nothing_heavy(args):
    env = {**os.environ, "PYTHONPATH": str(REPO) + os.pathsep + os.environ.get("PYTHONPATH", "")}
    p = subprocess.run([sys.executable, "-c", _IMPORTS.format(args=args)], capture_output=True, text=True,
                       env=env, timeout=120)
    line = [ln for ln in p.stderr.splitlines() if ln.startswith("RESULT")][-1]
    print(args, line)
    code, heavy = line.split()[1], line[line.index("["):line.index("]") + 1]
    assert code in ("0", "None") and heavy == "[]", line
    if args == ["--version"]:
        assert p.stdout.startswith("mocap ")


# ------------------------------------------------------------------ progress off a terminal
@pytest.fixture(scope="module")
def small_session(tmp_path_factory):
    root = tmp_path_factory.mktemp("cli_docs") / "s"
    make_calibrated_session(root, seed=11, duration_s=3.0, n_trials=2)
    return root


def test_batch_prints_one_progress_line_per_trial_when_not_a_terminal(small_session, tmp_path):
    """On main a batch with stdout and stderr piped printed no progress, and one blank line."""
    pipeline = tmp_path / "tri.toml"
    pipeline.write_text(pipeline_toml("tri", "triangulate"))
    trials = [small_session / "trial_01", small_session / "trial_02"]
    env = {**os.environ, "PYTHONPATH": str(REPO) + os.pathsep + os.environ.get("PYTHONPATH", "")}
    p = subprocess.run(mocap_argv("run", pipeline, *trials, "--force"), capture_output=True, text=True, env=env,
                       timeout=300, stdin=subprocess.DEVNULL)
    assert p.returncode == 0, p.stdout + p.stderr
    progress = [ln for ln in p.stderr.splitlines() if re.fullmatch(r".+: \S+.*, \d+\.\d\d s \(\d+/2\)", ln)]
    print(p.stderr)
    assert len(progress) == 2, p.stderr
    for k, trial in enumerate(sorted(progress, key=lambda ln: ln[-4:])):
        assert trial.endswith(f"({k + 1}/2)")
    assert {ln.split(": ")[0] for ln in progress} == {str(t) for t in trials}
    assert all(": ok" in ln for ln in progress)
    for stream in (p.stdout, p.stderr):
        assert "" not in stream.splitlines(), f"a blank line in {stream!r}"
    q = subprocess.run(mocap_argv("run", pipeline, *trials, "--quiet"), capture_output=True, text=True, env=env,
                       timeout=300, stdin=subprocess.DEVNULL)
    assert q.returncode == 0 and not [ln for ln in q.stderr.splitlines() if re.search(r"\(\d+/2\)$", ln)], q.stderr
    assert "" not in q.stdout.splitlines()


# ------------------------------------------------------------------ conflicts before any work
def test_brown_with_dltdv_out_is_refused_before_the_adjustment(small_session, tmp_path):
    """On main this was refused only after the bundle adjustment (2.8 s on the 20 s demo
    trial), with the cube-only calibration read and calibrated first."""
    calib, trial = small_session / "calib", small_session / "trial_01"
    before = {p: p.stat().st_mtime_ns for p in calib.rglob("*")}
    out, coefs = tmp_path / "cal.json", tmp_path / "coefs.csv"
    t = time.perf_counter()
    r = invoke(["calibrate", calib, "--wand", trial, "--model", "brown", "--dltdv-out", coefs, "-o", out])
    seconds = time.perf_counter() - t
    print(f"refused in {seconds:.3f} s")
    line = _error_line(r)
    assert "--dltdv-out" in line and "--model brown" in line and "--image-size" in line
    assert seconds < 0.5
    assert not out.exists() and not coefs.exists()
    assert {p: p.stat().st_mtime_ns for p in calib.rglob("*")} == before


def _joints_with_a_gap(trial: Path) -> None:
    """A joints.csv of 40 frames whose frame 20 has no joint data (the dynamics bridge it and warn)."""
    import numpy as np
    import pandas as pd

    t = np.arange(40) / 100.0
    cols = {"frame": np.arange(40), "time_s": t}
    for name, unit, amp in (("phi1", "rad", 0.2), ("phi2", "rad", 0.1), ("s3", "m", 0.01)):
        w = 2 * np.pi
        cols[f"{name}_{unit}"] = amp * np.sin(w * t) + (0.1 if name == "s3" else 0.0)
        cols[f"{name}_{unit}_s"] = amp * w * np.cos(w * t)
        cols[f"{name}_{unit}_s2"] = -amp * w * w * np.sin(w * t)
    df = pd.DataFrame(cols)
    df.loc[20, [c for c in df.columns if c not in ("frame", "time_s")]] = np.nan
    (trial / "out").mkdir(parents=True)
    df.to_csv(trial / "out" / "joints.csv", index=False)


def test_dynamics_option_error_comes_before_any_data_warning(tmp_path):
    """On main: a 'bridged' warning about joints.csv, then the option error."""
    trial = tmp_path / "t"
    _joints_with_a_gap(trial)
    before = sorted(p.name for p in (trial / "out").iterdir())
    line = _error_line(invoke(["dynamics", trial, "--mode", "coupled"]))
    assert line.startswith("error: --mode coupled: method 'servo'") and "--method" in line
    assert "warning" not in invoke(["dynamics", trial, "--mode", "coupled"]).stderr
    line = _error_line(invoke(["dynamics", trial, "--mode", "coupled", "--method", "servo"]))
    assert line.startswith("error: --mode coupled --method servo:")
    line = _error_line(invoke(["dynamics", trial, "--reference", "smooth"]))
    assert "--reference" in line and "smoothed" in line
    assert sorted(p.name for p in (trial / "out").iterdir()) == before


def test_digitize_seed_without_calibration_is_refused(tmp_path):
    (tmp_path / "seed.json").write_text("{}")
    line = _error_line(invoke(["digitize", tmp_path, "--seed", tmp_path / "seed.json"]))
    assert "--seed" in line and "--calibration" in line


def test_synth_video_codec_is_checked_before_anything_is_written(tmp_path):
    line = _error_line(invoke(["synth", tmp_path / "s", "--video", "--video-codec", "H26"]))
    assert "--video-codec" in line and "'H26'" in line
    assert not (tmp_path / "s").exists()


# ------------------------------------------------------------------ --pixel-noise with --video
def test_pixel_noise_with_video_is_one_warning_line(tmp_path):
    (tmp_path / "s").mkdir()
    (tmp_path / "s" / "mine.txt").write_text("x")          # a non-empty folder: refused after the warning
    r = invoke(["synth", tmp_path / "s", "--duration", "0.2", "--video", "--pixel-noise", "2"])
    lines = [ln for ln in r.stderr.splitlines() if ln.strip()]
    assert r.exit_code == 2 and len(lines) == 2, r.stderr
    assert lines[0].startswith("warning: --pixel-noise 2 applies to the points2d.csv files only")
    assert lines[1].startswith("error: ")
    for args in (["--video"], ["--pixel-noise", "2"]):     # the default noise, or no video: nothing to say
        r = invoke(["synth", tmp_path / "s", "--duration", "0.2", *args])
        assert "warning" not in r.stderr and r.exit_code == 2


@pytest.mark.slow
def test_pixel_noise_does_not_reach_the_videos(tmp_path):
    """What the warning says: the rendered videos are the same whatever --pixel-noise is,
    the points2d.csv files are not."""
    for noise in ("0", "3"):
        r = invoke(["synth", tmp_path / noise, "--video", "--duration", "0.2", "--pixel-noise", noise])
        assert r.exit_code == 0, r.stdout + r.stderr
    a, b = tmp_path / "0", tmp_path / "3"
    videos = sorted(p.relative_to(a) for p in a.rglob("*") if p.suffix in (".avi", ".png"))
    assert videos and all((a / v).read_bytes() == (b / v).read_bytes() for v in videos)
    assert (a / "trial_01" / "points2d.csv").read_bytes() != (b / "trial_01" / "points2d.csv").read_bytes()
