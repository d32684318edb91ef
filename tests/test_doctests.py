"""The examples in the docstrings run and give what they show (``make test`` runs them)."""

from __future__ import annotations

import doctest
import importlib

import numpy as np
import pytest

#: Modules whose docstrings carry examples (every ``>>>`` in mocap not marked +SKIP is in one of them).
MODULES = [
    "mocap.camera.dlt",
    "mocap.camera.cameraset",
    "mocap.conditioning._common",
    "mocap.conditioning.derivatives",
    "mocap.conditioning.filters",
    "mocap.conditioning.gaps",
    "mocap.conditioning.metrics",
    "mocap.core.hints",
    "mocap.core.types",
    "mocap.core.timegrid",
    "mocap.core.vocabulary",
    "mocap.pipeline.verdict",
    "mocap.robot.tool",
    "mocap.robot.rcm",
    "mocap.robot.trocar",
    "mocap.robot.sar.identification",
]


@pytest.mark.parametrize("name", MODULES)
def test_docstring_examples(name):
    module = importlib.import_module(name)
    flags = doctest.NORMALIZE_WHITESPACE | doctest.ELLIPSIS
    with np.printoptions(legacy=False):
        result = doctest.testmod(module, extraglobs={"np": np}, optionflags=flags, verbose=False)
    assert result.attempted > 0, f"{name} has no examples: drop it from MODULES"
    assert result.failed == 0, f"{result.failed} failing example(s) in {name} (run python -m doctest -v)"


def test_every_module_with_examples_is_listed():
    from pathlib import Path

    root = Path(importlib.import_module("mocap").__file__).parent
    with_examples = {
        ".".join(("mocap",) + p.relative_to(root).with_suffix("").parts)
        for p in root.rglob("*.py") if any(">>> " in line and "+SKIP" not in line for line in p.read_text(encoding="utf-8").splitlines())
    }
    assert with_examples <= set(MODULES), f"add to MODULES: {sorted(with_examples - set(MODULES))}"
