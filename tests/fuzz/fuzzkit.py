"""What the reader fuzz tests share: settings profiles, the seed corpus, mutations, the oracle.

Profiles (``MOCAP_FUZZ_PROFILE``, default ``ci``):

* ``ci``: what ``make test`` runs: a bounded number of examples per test, derandomized (the
  same examples on every run and machine, no example database), 2 s deadline per example;
* ``deep``: many random examples, for a search by hand
  (``MOCAP_FUZZ_PROFILE=deep pytest tests/fuzz``); a finding is reported with the
  ``@reproduce_failure`` blob and the minimal input, to be kept as an explicit regression test
  (tests/fuzz/test_fuzz_regressions.py).

Only the tests that use :data:`FUZZ` get these settings: the other property tests of the
suite keep theirs.
"""

from __future__ import annotations

import os
import re
import struct
import warnings
from datetime import timedelta
from pathlib import Path

import pytest
from hypothesis import HealthCheck, settings
from hypothesis import strategies as st

from mocap.core.errors import MocapValueError

REPO = Path(__file__).resolve().parents[2]
CORPUS = REPO / "tests" / "data" / "fuzz_corpus"
REAL_DATA = REPO.parent / "shared" / "data" / "real"

#: Wall time a reader may take on one mutated file (the issue's bound).
TIME_LIMIT_S = 2.0

_COMMON = dict(deadline=timedelta(seconds=TIME_LIMIT_S), print_blob=True,
               suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow,
                                      HealthCheck.data_too_large])
settings.register_profile("ci", max_examples=80, derandomize=True, database=None, **_COMMON)
settings.register_profile("deep", max_examples=3000, derandomize=False, **_COMMON)
PROFILE = os.environ.get("MOCAP_FUZZ_PROFILE", "ci")
#: Decorator: the fuzz tests' settings (the chosen profile; other tests are not affected).
FUZZ = settings(settings.get_profile(PROFILE))
#: Round trips: fewer examples (each writes and reads a whole table), same profile otherwise.
ROUND_TRIP = settings(FUZZ, max_examples=max(FUZZ.max_examples // 2, 10))


# --------------------------------------------------------------------------------------
# seeds
# --------------------------------------------------------------------------------------
def corpus(*names: str) -> list[Path]:
    """Files of the committed seed corpus (tests/data/fuzz_corpus/)."""
    paths = [CORPUS / n for n in names]
    missing = [p for p in paths if not p.is_file()]
    assert not missing, f"seed corpus incomplete (run tests/data/fuzz_corpus/make_corpus.py): {missing}"
    return paths


def real(*relative: str) -> list[Path]:
    """Real files of others (/work/shared/data/real/, read in place, never copied): those present."""
    return [REAL_DATA / r for r in relative if (REAL_DATA / r).is_file()]


class Seeds(list):
    """(name, bytes) of each seed file, read once at collection; its repr is the names (the
    strategies' reprs hold it: not megabytes of bytes)."""

    def __repr__(self):
        return f"Seeds({[name for name, _ in self]})"


def seeds(paths) -> Seeds:
    """The seed files ``paths``, read."""
    return Seeds((p.name, p.read_bytes()) for p in paths)


# --------------------------------------------------------------------------------------
# mutations
# --------------------------------------------------------------------------------------
#: Replacement words: numbers at and past the limits, spellings of "missing", words of other
#: fields, separators, non-ASCII digits that str.isdigit accepts but float() does not.
WORDS = [b"", b"0", b"-0", b"1", b"-1", b"2", b"65535", b"-32768", b"2147483648", b"9223372036854775808",
         b"99999999999999999999", b"1e308", b"-1e308", b"1e999", b"4.9e-324", b"nan", b"NaN", b"inf", b"-inf",
         b"NA", b"None", b"null", b"true", b"false", b"0x10", b"1_0", b"\xc2\xb2", b"\xd9\xa1", b"\xef\xbb\xbf",
         b"\xff\xfe", b"\x00", b'"', b"'", b",", b";", b"\t", b"=", b"[", b"]", b"{", b"}", b"#", b"\\", b"\n",
         b"x_m", b"u_px", b"frame", b"time_s", b"marker", b"camera", b"rate_hz", b"stage", b"name", b"dlt",
         b"mm", b"m", b"Frame#", b"Time", b"DataRate", b"NumMarkers", b"PathFileType", b"pt0_cam1_X",
         b"pt99999_cam1_X", b"stages", b"format", b"cameras", b"POINT", b"USED", b"LABELS"]
HUGE = [b"99999999", b"2147483647", b"4294967296", b"1e12", b"1e30", b"-99999999", b"1e300",
        b"18446744073709551616"]
_TOKEN = re.compile(rb"[A-Za-z0-9_.+\-#:]+")
_NUMBER = re.compile(rb"-?\d+(?:\.\d+)?(?:[eE][-+]?\d+)?")
INT16 = [0, 1, -1, 2, 3, 255, 256, 511, 32767, -32768, -2]
FLOAT32 = [0.0, -0.0, 1.0, -1.0, 0.5, float("nan"), float("inf"), float("-inf"), 1e30, -1e30, 1e-30, 3e38]


class Mutant:
    """A mutated seed file: its name (the file is written under it), the bytes, and what was
    done to the seed, which is what a failure report prints (not megabytes of bytes)."""

    def __init__(self, name: str, data: bytes, ops: list):
        self.name, self.data, self.ops = name, data, ops

    def __repr__(self):
        return f"Mutant({self.name!r}, {len(self.data)} bytes, ops={self.ops})"


@st.composite
def mutants(draw, named_seeds, *, binary: bool = False):
    """A seed of ``named_seeds`` ((name, bytes) pairs), mutated (:func:`mutated`)."""
    name, seed = named_seeds[draw(st.integers(0, len(named_seeds) - 1))]
    return Mutant(name, *draw(mutated(seed, binary=binary)))


@st.composite
def mutated(draw, seed: bytes, *, binary: bool = False):
    """``seed`` with one to three mutations: truncation, changed or flipped bytes, a span
    deleted, repeated or inserted, a word replaced (header words, numbers made huge or
    non-numbers), lines dropped, repeated or swapped; for binary files also 16-bit and
    32-bit words overwritten with extreme values, where the C3D header and parameter
    section keep their counts and offsets. Returns (bytes, list of what was done)."""
    data = bytearray(seed)
    done = []
    ops = ["truncate", "bytes", "bitflip", "delete", "repeat", "insert", "word", "huge"]
    ops += ["int16", "float32", "int16", "float32"] if binary else ["lines", "lines"]
    for _ in range(draw(st.integers(1, 3))):
        op = draw(st.sampled_from(ops))
        n = len(data)
        if n == 0:
            data = bytearray(draw(st.sampled_from(WORDS)))
            done.append(f"empty file -> {bytes(data)!r}")
            continue
        pos = draw(_position(seed, n, binary))
        if op == "truncate":
            del data[pos:]
            done.append(f"truncated at {pos}")
        elif op == "bytes":
            k = draw(st.integers(1, 8))
            new = draw(st.binary(min_size=k, max_size=k))
            done.append(f"bytes {pos}: {bytes(data[pos:pos + k])!r} -> {new!r}")
            data[pos:pos + k] = new
        elif op == "bitflip":
            bit = draw(st.integers(0, 7))
            data[pos] ^= 1 << bit
            done.append(f"bit {bit} of byte {pos} flipped")
        elif op == "delete":
            k = draw(st.integers(1, 64))
            done.append(f"deleted {bytes(data[pos:pos + k])!r} at {pos}")
            del data[pos:pos + k]
        elif op == "repeat":
            span = bytes(data[pos:pos + draw(st.integers(1, 256))])
            k = draw(st.integers(1, 4))
            data[pos:pos] = span * k
            done.append(f"{span[:40]!r}{'...' if len(span) > 40 else ''} ({len(span)} bytes) repeated {k} x at {pos}")
        elif op == "insert":
            new = draw(st.one_of(st.binary(min_size=1, max_size=16), st.sampled_from(WORDS)))
            data[pos:pos] = new
            done.append(f"inserted {new!r} at {pos}")
        elif op in ("word", "huge"):
            pattern = _NUMBER if op == "huge" else _TOKEN
            # (binary files: the header and parameter section, in the first blocks)
            spans = [m.span() for m in pattern.finditer(bytes(data[:65536] if binary else data))]
            if not spans:
                continue
            # header words (the first ones) as often as any other
            a, b = draw(st.one_of(st.sampled_from(spans[:40]), st.sampled_from(spans[:2000])))
            if binary:        # keep the length, so that offsets stay right
                new = draw(st.sampled_from(WORDS + HUGE)).ljust(b - a, b" ")[: b - a]
            elif op == "huge":
                new = draw(st.sampled_from(HUGE + [b"-1", b"0", b"nan", b"inf"]))
            else:
                others = [bytes(data[x:y]) for x, y in spans[:300]]
                new = draw(st.one_of(st.sampled_from(WORDS), st.sampled_from(others)))
            done.append(f"word at {a}: {bytes(data[a:b])!r} -> {new!r}")
            data[a:b] = new
        elif op == "lines":
            lines = bytes(data).split(b"\n")
            i = draw(st.integers(0, len(lines) - 1))
            j = draw(st.integers(0, len(lines) - 1))
            how = draw(st.sampled_from(["drop", "repeat", "swap"]))
            if how == "drop":
                del lines[i]
                done.append(f"line {i + 1} dropped")
            elif how == "repeat":
                k = draw(st.integers(1, 3))
                lines[i:i] = [lines[i]] * k
                done.append(f"line {i + 1} repeated {k} x")
            else:
                lines[i], lines[j] = lines[j], lines[i]
                done.append(f"lines {i + 1} and {j + 1} swapped")
            data = bytearray(b"\n".join(lines))
        elif op in ("int16", "float32"):
            if op == "int16":
                v = draw(st.one_of(st.sampled_from(INT16), st.integers(-32768, 32767)))
                raw = struct.pack("<h", v)
            else:
                v = draw(st.one_of(st.sampled_from(FLOAT32), st.floats(width=32)))
                raw = struct.pack("<f", v)
            big = draw(st.booleans())
            if big:
                raw = raw[::-1]
            data[pos:pos + len(raw)] = raw
            done.append(f"{op} {v!r} ({'big' if big else 'little'}-endian) at {pos}")
    return bytes(data), done


def _position(seed: bytes, n: int, binary: bool):
    """Where to mutate: anywhere, or (C3D) in the header's first words and in the parameter
    section, where one byte changes the layout of everything after it."""
    anywhere = st.integers(0, n - 1)
    if not binary or len(seed) < 516:
        return anywhere
    start = max(seed[0] - 1, 0) * 512
    length = max(seed[start + 2], 1) * 512 if start + 2 < len(seed) else 512
    return st.one_of(anywhere, st.integers(0, min(24, n - 1)),
                     st.integers(min(start, n - 1), min(start + length, n) - 1))


# --------------------------------------------------------------------------------------
# the oracle
# --------------------------------------------------------------------------------------
def check_reader(read, path: Path, *, names=None):
    """Call ``read(path)``: it returns, or raises a MocapValueError (InputFileError is one)
    whose message is one line naming the file; any other exception propagates (the test fails with it). Returns the result, or None after a
    refusal. ``names``: the file name(s) a message may name instead (a trial folder's
    trial.toml: the file)."""
    names = names or [path.name]
    result = None
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            result = read(path)
    except MocapValueError as exc:
        msg = str(exc)
        assert any(n in msg for n in names), f"{type(exc).__name__} does not name the file {names}: {msg!r}"
        assert "\n" not in msg.strip(), f"not one line: {msg!r}"
    return result


# --------------------------------------------------------------------------------------
# the guard (an autouse fixture: the fuzz test modules import it; a conftest.py here would
# shadow tests/conftest.py for the modules that import from it)
# --------------------------------------------------------------------------------------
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
    """A reader that takes a huge count at its word fails with a MemoryError instead of
    filling the machine's memory: the address space is capped while a fuzz test runs (Linux)."""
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
