"""The fuzz tests' guard: a reader that takes a huge count at its word fails with a
MemoryError instead of filling the machine's memory (the address space is capped while a
fuzz test runs, Linux only)."""

from __future__ import annotations

import pytest

#: Address space a fuzz test may add to what the process already holds.
EXTRA_BYTES = 3 * 2**30


def _vm_size() -> int | None:
    try:
        with open("/proc/self/status") as fh:
            for line in fh:
                if line.startswith("VmSize:"):
                    return int(line.split()[1]) * 1024
    except OSError:
        return None
    return None


@pytest.fixture(autouse=True)
def memory_cap():
    try:
        import resource
    except ImportError:          # not a Unix
        yield
        return
    size = _vm_size()
    if size is None:
        yield
        return
    soft, hard = resource.getrlimit(resource.RLIMIT_AS)
    cap = size + EXTRA_BYTES
    if hard != resource.RLIM_INFINITY:
        cap = min(cap, hard)
    resource.setrlimit(resource.RLIMIT_AS, (cap, hard))
    try:
        yield
    finally:
        resource.setrlimit(resource.RLIMIT_AS, (soft, hard))
