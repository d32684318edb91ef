"""docs/api.md runs: its Python blocks, in order, in one namespace (a notebook)."""

from __future__ import annotations

import re
from pathlib import Path

import pytest

DOC = Path(__file__).resolve().parents[1] / "docs" / "api.md"


def python_blocks(text: str) -> list[str]:
    return re.findall(r"^```python\n(.*?)^```", text, flags=re.S | re.M)


@pytest.mark.slow
def test_api_walk_runs(monkeypatch, tmp_path):
    blocks = python_blocks(DOC.read_text(encoding="utf-8"))
    assert len(blocks) >= 2
    monkeypatch.chdir(tmp_path)
    monkeypatch.setattr("tempfile.mkdtemp", lambda *a, **k: str(tmp_path))
    namespace: dict = {}
    for i, code in enumerate(blocks):
        exec(compile(code, f"{DOC.name} block {i + 1}", "exec"), namespace)
    assert namespace["joints"].phi1_rad.shape == (namespace["x"].shape[0],)


def test_api_walk_is_about_twenty_lines():
    first = python_blocks(DOC.read_text(encoding="utf-8"))[0]
    code = [l for l in first.splitlines() if l.strip() and not l.lstrip().startswith(("import", "from"))]
    assert len(code) <= 25
