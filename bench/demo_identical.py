"""Run the demo session on two trees and compare every output file byte for byte.

usage: python bench/demo_identical.py OLD_REV [NEW_REV]

Checks out OLD_REV (and NEW_REV, default: the work tree) into temporary git worktrees, runs
the `make demo` commands on each with this interpreter (so both use the same packages), and
compares every file of the two sessions; the source trees' own folder names (cited where an
output names a shipped robot file) count as equal. ``quality.json`` files are compared with their
timing keys removed (``seconds`` and ``cpu_seconds`` of each stage, ``wall_time_s`` of the drive
simulation), and with the package
version and fingerprint removed, since those depend on when and from which source tree the run
was made, ``report.html`` with those timings masked, and ``.mat`` files without their 116-byte text header (scipy writes the creation
time there). Exit status 1 when anything differs.
"""

from __future__ import annotations

import json
import re
import subprocess
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
#: quality.json keys that hold times or identify the source tree, not results.
VOLATILE_KEYS = {"seconds", "cpu_seconds", "wall_time_s", "fingerprint", "version"}
DEMO = [
    ["synth", "{s}", "--seed", "1", "--trials", "3"],
    ["calibrate", "{s}/calib"],
    ["triangulate", "{s}/trial_01"],
    ["run", "pipelines/joint-inputs.toml", "{s}/trial_01", "{s}/trial_02", "{s}/trial_03", "--jobs", "2"],
]


def _run_demo(tree: Path, session: Path) -> None:
    env = {"PYTHONPATH": str(tree), "PATH": "/usr/bin:/bin", "MPLBACKEND": "Agg"}
    for args in DEMO:
        cmd = [sys.executable, "-c", "import sys; from mocap.cli import main; sys.argv[0] = 'mocap'; main()"]
        subprocess.run(cmd + [a.format(s=session) for a in args], cwd=tree, env=env, check=True,
                       stdout=subprocess.DEVNULL)


def _strip(obj):
    if isinstance(obj, dict):
        return {k: _strip(v) for k, v in obj.items() if k not in VOLATILE_KEYS}
    if isinstance(obj, list):
        return [_strip(v) for v in obj]
    return obj


def _mask_times(page: bytes) -> bytes:
    keys = "|".join(sorted(VOLATILE_KEYS))
    return re.sub(rb"(&quot;(?:" + keys.encode() + rb")&quot;: )[-+0-9.eE]+", rb"\1#", page)


def compare(a: Path, b: Path, *, same_path=(b"", b"")) -> list[str]:
    """Relative paths of files that differ or exist on one side only.

    ``same_path`` is a pair of byte strings that count as equal (the two source trees'
    folders, which outputs name when they cite the shipped robot files).
    """
    files_a = {p.relative_to(a) for p in a.rglob("*") if p.is_file()}
    files_b = {p.relative_to(b) for p in b.rglob("*") if p.is_file()}
    diffs = [f"only in old: {p}" for p in sorted(files_a - files_b)] + \
            [f"only in new: {p}" for p in sorted(files_b - files_a)]
    for rel in sorted(files_a & files_b):
        x, y = (a / rel).read_bytes(), (b / rel).read_bytes()
        if same_path[0]:
            x = x.replace(same_path[0], same_path[1])
        if rel.name == "quality.json":
            same = _strip(json.loads(x)) == _strip(json.loads(y))
        elif rel.suffix == ".html":         # the page shows the parameters, timings included
            same = _mask_times(x) == _mask_times(y)
        elif rel.suffix == ".mat":          # the 116-byte text header holds the creation time
            same = x[116:] == y[116:]
        else:
            same = x == y
        if not same:
            diffs.append(f"differs: {rel}")
    return diffs


def _worktree(rev: str, where: Path) -> Path:
    subprocess.run(["git", "-C", str(ROOT), "worktree", "add", "--detach", "-q", str(where), rev], check=True)
    return where


def main() -> int:
    if len(sys.argv) < 2:
        print(__doc__)
        return 2
    old_rev, new_rev = sys.argv[1], (sys.argv[2] if len(sys.argv) > 2 else None)
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        trees = [_worktree(old_rev, tmp / "old"), _worktree(new_rev, tmp / "new") if new_rev else ROOT]
        try:
            # Both runs use the same session path: outputs record the paths of their inputs.
            for name, tree in zip(("old", "new"), trees):
                _run_demo(tree, tmp / "session")
                (tmp / "session").rename(tmp / f"session_{name}")
            diffs = compare(tmp / "session_old", tmp / "session_new",
                            same_path=(str(trees[0]).encode(), str(trees[1]).encode()))
        finally:
            for tree in trees:
                if tree != ROOT:
                    subprocess.run(["git", "-C", str(ROOT), "worktree", "remove", "--force", str(tree)], check=False)
    for d in diffs:
        print(d)
    print(f"{'identical' if not diffs else f'{len(diffs)} differences'}: demo outputs of {old_rev} and "
          f"{new_rev or 'the work tree'}")
    return 1 if diffs else 0


if __name__ == "__main__":
    sys.exit(main())
