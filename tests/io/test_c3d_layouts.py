"""C3D layouts other programs write: processor types, integer storage, analog words.

Files are built byte by byte from the C3D spec (tests/io/c3d_bytes.py), so the expected
values are the ones packed, not the reader's output; ezc3d's reading is a second reference
where it reads the file (it refuses MIPS).
"""

from __future__ import annotations

import sys
import time
from pathlib import Path

import numpy as np
import pytest

ezc3d = pytest.importorskip("ezc3d")

sys.path.insert(0, str(Path(__file__).parent))
from c3d_bytes import DEC, INTEL, MIPS, build_c3d  # noqa: E402
from conftest import real_data_path  # noqa: E402

from mocap.core.errors import InputFileError, MocapWarning  # noqa: E402
from mocap.io.c3d import read_c3d  # noqa: E402

T, M, A = 30, 4, 6
CAMS = 0b0000110  # cameras 2 and 3
STEPS = 7


def trial(seed=1):
    rng = np.random.default_rng(seed)
    xyz = rng.uniform(-900.0, 900.0, (T, M, 3))
    words = np.full((T, M), (CAMS << 8) | STEPS)
    words[3, 1], xyz[3, 1] = -1, 0.0  # an invalid point
    words[5, 2] = 0  # a processed (interpolated) point
    analog = rng.integers(-2000, 2000, (T, A))  # raw analog words, as integers fit both storages
    return xyz, words, analog


def expected_mm(xyz, scale):
    """Integers: the stored steps times POINT:SCALE as stored (float32)."""
    step = float(np.float32(abs(scale)))
    return np.round(xyz / abs(scale)) * step if scale > 0 else xyz


@pytest.mark.parametrize("processor", [INTEL, DEC, MIPS], ids=["intel", "dec", "mips"])
@pytest.mark.parametrize("scale", [0.1, -0.1], ids=["integer", "float"])
def test_every_processor_and_storage_with_analog_words(tmp_path, processor, scale):
    """Integer + analog DEC files crashed the reader on main (ValueError: cannot reshape)."""
    xyz, words, analog = trial()
    path = build_c3d(tmp_path / "t.c3d", processor=processor, scale=scale, xyz=xyz, words=words, analog=analog)
    p = read_c3d(path)
    m = p.markers3d
    assert m.points_m.shape == (T, M, 3) and p.rate_hz == 100.0 and p.point_scale == pytest.approx(scale)
    assert p.status[3, 1] == 2 and p.status[5, 2] == 1 and (p.status == 0).sum() == T * M - 2
    ok = p.status != 2
    # integers: exactly the stored steps (float64 arithmetic); floats: float32 of the value
    tol = 1e-9 if scale > 0 else 1e-4
    assert np.abs(m.points_m[ok] * 1e3 - expected_mm(xyz, scale)[ok]).max() < tol
    assert np.allclose(p.residual[p.status == 0], STEPS * abs(scale))
    assert p.camera_masks[0, 0].tolist() == [False, True, True, False, False, False, False]
    if processor != MIPS:  # ezc3d 1.7 refuses MIPS files
        c = ezc3d.c3d(str(path))
        ez = c["data"]["points"][:3].transpose(2, 1, 0)
        assert np.abs(ez[ok] - m.points_m[ok] * 1e3).max() < 1e-6
        assert np.array_equal(c["data"]["analogs"][0].T, analog)  # the analog words are where the header says


@pytest.mark.parametrize("scale", [0.1, -0.1], ids=["integer", "float"])
def test_mips_dec_and_intel_copies_read_the_same(tmp_path, scale):
    xyz, words, analog = trial(2)
    reads = [read_c3d(build_c3d(tmp_path / f"{p}.c3d", processor=p, scale=scale, xyz=xyz, words=words,
                                analog=analog)) for p in (INTEL, DEC, MIPS)]
    for r in reads[1:]:
        assert np.array_equal(r.markers3d.points_m, reads[0].markers3d.points_m, equal_nan=True)
        assert np.array_equal(r.status, reads[0].status) and np.array_equal(r.residual, reads[0].residual)


@pytest.mark.parametrize("scale", [0.1, -0.1], ids=["integer", "float"])
def test_analog_words_in_the_header_but_analog_used_0_are_skipped_by_the_header(tmp_path, scale):
    """ANALOG:USED = 0 while the header lays out analog words in each frame (what ezc3d makes
    of BTS files, below). mocap decodes by the header, positions and validity from the same
    frames (main took positions from ezc3d and validity from the header: mixed)."""
    xyz, words, analog = trial(3)
    path = build_c3d(tmp_path / "bts.c3d", scale=scale, xyz=xyz, words=words, analog=analog, analog_used=0)
    with pytest.warns(MocapWarning, match="6 analog words per frame in the header, 4 and 0 in the parameters"):
        p = read_c3d(path)
    ok = p.status != 2
    assert p.status[3, 1] == 2 and (p.status == 0).sum() == T * M - 2
    tol = 1e-9 if scale > 0 else 1e-4
    assert np.abs(p.markers3d.points_m[ok] * 1e3 - expected_mm(xyz, scale)[ok]).max() < tol
    assert np.isnan(p.markers3d.points_m[~ok]).all()


def test_bts_file_without_analog_rate(tmp_path):
    """BTS (c3d.org sample28): ANALOG:USED = 6 but no ANALOG:RATE. ezc3d 1.7 then sets
    ANALOG:USED to 0 and reads the analog words as points; mocap decodes by the header."""
    xyz, words, analog = trial(4)
    path = build_c3d(tmp_path / "bts.c3d", xyz=xyz, words=words, analog=analog, analog_rate=False)
    p = read_c3d(path)
    ok = p.status != 2
    assert ok.sum() == T * M - 1
    assert np.abs(p.markers3d.points_m[ok] * 1e3 - xyz[ok]).max() < 1e-4
    ez = ezc3d.c3d(str(path))["data"]["points"][:3].transpose(2, 1, 0)
    assert np.nanmax(np.abs(ez[ok] - xyz[ok])) > 100.0  # ezc3d's frames are shifted


def one_line_refusal(path, match):
    t0 = time.perf_counter()
    with pytest.raises(InputFileError, match=match) as exc:
        read_c3d(path)
    assert time.perf_counter() - t0 < 1.0
    msg = str(exc.value)
    assert "\n" not in msg and str(path) in msg
    return msg


def test_point_used_disagreeing_with_the_header_is_decoded_by_the_header(tmp_path):
    xyz, words, analog = trial()
    path = build_c3d(tmp_path / "used.c3d", xyz=xyz, words=words, analog=analog, point_used=M - 1)
    with pytest.warns(MocapWarning, match=f"{M} points and {A} analog words per frame in the header, {M - 1} "
                                          f"and {A} in the parameters.*decoded by the header"):
        p = read_c3d(path)
    ok = p.status != 2
    assert p.markers3d.points_m.shape == (T, M, 3)
    assert np.abs(p.markers3d.points_m[ok] * 1e3 - xyz[ok]).max() < 1e-4


def test_header_counting_analog_channels_not_words_is_decoded_by_the_parameters(tmp_path):
    """MotionMonitor (c3d.org sample24): the header's word 3 holds the analog channels (2),
    the frames hold 2 channels x 7 samples; only the parameters' layout fills the file."""
    xyz, words, _ = trial()
    analog = np.arange(T * 14, dtype=float).reshape(T, 14)
    path = build_c3d(tmp_path / "mm.c3d", xyz=xyz, words=words, analog=analog, analog_used=2,
                     analog_rate=700.0, header_analog_words=2)
    with pytest.warns(MocapWarning, match="only 4 points and 14 analog words per frame fill the data block"):
        p = read_c3d(path)
    ok = p.status != 2
    assert np.abs(p.markers3d.points_m[ok] * 1e3 - xyz[ok]).max() < 1e-4
    c = ezc3d.c3d(str(path))  # ezc3d lays frames out by the parameters too
    assert np.abs(c["data"]["points"][:3].transpose(2, 1, 0)[ok] - xyz[ok]).max() < 1e-4


def test_header_and_point_scale_disagree_on_storage_is_refused(tmp_path):
    xyz, words, _ = trial()
    path = build_c3d(tmp_path / "scale.c3d", scale=0.1, xyz=xyz, words=words)
    data = bytearray(path.read_bytes())
    data[12:16] = np.float32(-0.1).tobytes()  # header: floating-point; POINT:SCALE: integer
    path.write_bytes(bytes(data))
    one_line_refusal(path, "POINT:SCALE.*refusing to guess")


def test_unknown_processor_and_bad_key_are_refused_at_once(tmp_path):
    xyz, words, _ = trial()
    path = build_c3d(tmp_path / "proc.c3d", xyz=xyz, words=words)
    data = bytearray(path.read_bytes())
    data[512 + 3] = 99
    path.write_bytes(bytes(data))
    one_line_refusal(path, "processor type 99")
    data[512 + 3], data[1] = INTEL, 0x51
    path.write_bytes(bytes(data))
    one_line_refusal(path, "not 80")


def test_a_broken_parameter_record_ends_the_walk_not_the_reading(tmp_path):
    """c3d.org sample18: a record whose offset points backwards (ezc3d 1.7 loops on it). The
    records before it are kept; a file whose parameters are all lost is refused in one line."""
    xyz, words, analog = trial()
    path = build_c3d(tmp_path / "walk.c3d", xyz=xyz, words=words, analog=analog)
    data = bytearray(path.read_bytes())
    at = data.index(b"ANALOG", 512)  # the ANALOG group record: name, then its offset word
    data[at + 6:at + 8] = np.int16(-1).tobytes()
    path.write_bytes(bytes(data))
    p = read_c3d(path)
    assert p.markers3d.points_m.shape == (T, M, 3)
    at = data.index(b"POINT", 512)
    data[at - 2] = 0  # the first record has a zero-length name: the section is empty
    path.write_bytes(bytes(data))
    one_line_refusal(path, "the parameter section holds no parameters")


def test_truncated_data_block_is_refused(tmp_path):
    xyz, words, analog = trial()
    path = build_c3d(tmp_path / "cut.c3d", scale=0.1, xyz=xyz, words=words, analog=analog)
    data = path.read_bytes()
    path.write_bytes(data[: 512 * 3 + 100])
    one_line_refusal(path, "truncated or corrupt C3D: the header announces 30 frames")


def test_real_integer_and_float_files_agree_with_ezc3d():
    d = real_data_path("c3d-org-samples")
    for name in ("Sample01_Eb015pi.c3d", "Sample01_Eb015pr.c3d", "Sample02_pc_real.c3d", "ezc3d_BTS.c3d"):
        p = read_c3d(d / name)
        c = ezc3d.c3d(str(d / name))
        ez = c["data"]["points"][:3].transpose(2, 1, 0) * p.units_scale
        ok = p.status != 2
        assert np.abs(ez[ok] - p.markers3d.points_m[ok]).max() < 1e-9, name


def test_spelled_out_units(tmp_path):
    """c3d.org sample15 writes POINT:UNITS 'mete' ('meters' cut to 4 characters)."""
    xyz, words, _ = trial()
    p = read_c3d(build_c3d(tmp_path / "m.c3d", xyz=xyz / 1000.0, words=words, units="mete"))
    assert p.units == "m" and p.units_scale == 1.0
    ok = p.status != 2
    assert np.abs(p.markers3d.points_m[ok] - xyz[ok] / 1000.0).max() < 1e-6


@pytest.mark.parametrize("processor", [INTEL, DEC, MIPS], ids=["intel", "dec", "mips"])
def test_every_cut_through_the_parameter_section_is_a_one_line_refusal(tmp_path, processor):
    """A file cut inside a float parameter once raised 'ValueError: buffer size must be a
    multiple of element size' (found by flipping and cutting bytes of real files)."""
    xyz, words, analog = trial()
    data = build_c3d(tmp_path / "full.c3d", processor=processor, scale=-0.1, xyz=xyz, words=words,
                     analog=analog).read_bytes()
    cut = tmp_path / "cut.c3d"
    for n in range(512, 1024, 5):
        cut.write_bytes(data[:n])
        with pytest.raises(InputFileError) as exc:
            read_c3d(cut)
        assert "\n" not in str(exc.value) and str(cut) in str(exc.value)


def test_frames_beyond_the_announced_count_are_said(tmp_path):
    """70,000 frames, the header's last frame clamped at 65535 and POINT:FRAMES wrapped: the
    frames read are the announced ones, and one warning says the data block holds more."""
    import warnings

    T = 70_000
    xyz = np.zeros((T, 1, 3)) + np.arange(T)[:, None, None] * 1e-3
    path = build_c3d(tmp_path / "long.c3d", scale=-0.1, xyz=xyz)
    data = bytearray(path.read_bytes())
    data[8:10] = np.uint16(65535).tobytes()         # header word 5: the last frame (Intel order)
    path.write_bytes(bytes(data))
    with pytest.warns(MocapWarning, match=r"room for 700\d\d frames .* announce 65535"):
        points = read_c3d(path)
    assert points.markers3d.points_m.shape[0] == 65535
    short = build_c3d(tmp_path / "short.c3d", scale=-0.1, xyz=xyz[:100])
    with warnings.catch_warnings():
        warnings.simplefilter("error", MocapWarning)
        read_c3d(short)                              # padding of the last block: no warning
