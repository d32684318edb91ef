"""The public API of ``import mocap``: lazy, complete, documented."""

from __future__ import annotations

import inspect
import subprocess
import sys

import mocap


def test_import_mocap_loads_no_submodule_and_no_numpy():
    code = "import sys, mocap; print(sorted(m for m in sys.modules if m.startswith(('mocap', 'numpy'))))"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    assert out.strip() == "['mocap']"


def test_every_public_name_resolves_and_is_listed_in_the_package_docstring():
    assert sorted(mocap.__all__) == sorted(set(mocap.__all__))
    assert set(mocap.__all__) <= set(dir(mocap))
    for name in mocap.__all__:
        value = getattr(mocap, name)
        assert name in mocap.__doc__, f"{name} missing from mocap's docstring"
        if inspect.isfunction(value):
            doc = inspect.getdoc(value) or ""
            assert doc.strip(), f"mocap.{name} has no docstring"


def test_public_functions_document_parameters_and_returns():
    """Numpydoc: a function taking arguments says what they are, and what it returns."""
    missing = []
    for name in mocap.__all__:
        f = getattr(mocap, name)
        if not inspect.isfunction(f):
            continue
        doc = inspect.getdoc(f) or ""
        params = [p for p in inspect.signature(f).parameters.values() if p.name != "self"]
        if params and "Parameters" not in doc and "Returns" not in doc:
            missing.append(name)
    assert not missing, f"no Parameters/Returns section: {missing}"


def test_unknown_attribute_is_an_attribute_error():
    import pytest

    with pytest.raises(AttributeError, match="no attribute 'nope'"):
        mocap.nope  # noqa: B018
    assert mocap.sar.identify_inertial is mocap.identify_inertial
