"""Bad input: truncated, corrupt, hostile and garbage files give `FdsFormatError` naming
the file and what was wrong (or, for a file FDS is still writing, every complete frame
and where it was cut), never another exception, a crash or a huge allocation."""

from __future__ import annotations

import os
import tracemalloc

import numpy as np
import pytest
from conftest import smv_path

from firesmoke_addon.fds import FdsFormatError, open_case
from firesmoke_addon.fds.plot3d import Plot3DFile
from firesmoke_addon.fds.slices import SliceFile
from firesmoke_addon.fds.smoke3d import Smoke3DFile

SLICE_HEADER = 3 * (30 + 8) + (24 + 8)


def _write(path, data):
    with open(path, "wb") as fh:
        fh.write(bytes(data))
    return str(path)


def _real(name, file):
    with open(os.path.join(os.path.dirname(smv_path(name)), file), "rb") as fh:
        return fh.read()


@pytest.fixture(scope="module")
def slice_bytes():
    data = _real("tiny_burner", "tiny_burner_1_1.sf")
    sf = SliceFile(os.path.join(os.path.dirname(smv_path("tiny_burner")), "tiny_burner_1_1.sf"), True)
    return data, sf._frame_bytes


@pytest.mark.parametrize("where,cut", [
    ("inside the time record's start marker", 2),
    ("inside the time value", 6),
    ("inside the values' start marker", 14),
    ("mid-float in the values", 16 + 4 * 100 + 2),
    ("missing the values' end marker", -4),
])
def test_slice_cut_keeps_complete_frames(tmp_path, slice_bytes, where, cut):
    data, frame = slice_bytes
    size = SLICE_HEADER + 3 * frame + cut if cut > 0 else SLICE_HEADER + 4 * frame + cut
    sf = SliceFile(_write(tmp_path / "cut.sf", data[:size]), True)
    assert sf.complete_frames == 3, where
    assert sf.truncated and "frame 3" in sf.truncation
    np.testing.assert_array_equal(sf.cells(2), SliceFile(_write(tmp_path / "ok.sf", data), True).cells(2))


def test_slice_cut_in_header_is_an_error(tmp_path, slice_bytes):
    path = _write(tmp_path / "head.sf", slice_bytes[0][:100])
    with pytest.raises(FdsFormatError, match=r"head\.sf.*header"):
        SliceFile(path, True)


def test_slice_corrupt_marker_names_the_frame(tmp_path, slice_bytes):
    data, frame = slice_bytes
    bad = bytearray(data)
    offset = SLICE_HEADER + 2 * frame + 12  # frame 2's values start marker
    bad[offset:offset + 4] = (1234).to_bytes(4, "little")
    with pytest.raises(FdsFormatError, match=r"bad\.sf \(frame 2 values\).*marker 1234.*expected"):
        SliceFile(_write(tmp_path / "bad.sf", bad), True)


def test_slice_hostile_extents_allocate_nothing(tmp_path, slice_bytes):
    bad = bytearray(slice_bytes[0])
    # i2 = 2**30: one frame would be 2**30 values per row of the header.
    bad[3 * 38 + 4 + 4:3 * 38 + 4 + 8] = (2**30).to_bytes(4, "little")
    path = _write(tmp_path / "huge.sf", bad)
    tracemalloc.start()
    with pytest.raises(FdsFormatError, match="huge.sf"):
        SliceFile(path, True)
    peak = tracemalloc.get_traced_memory()[1]
    tracemalloc.stop()
    assert peak < 1_000_000


def test_case_with_a_cut_slice_reports_it(copy_case):
    smv = copy_case("tiny_burner")
    path = os.path.join(os.path.dirname(smv), "tiny_burner_1_3.sf")
    size = os.path.getsize(path)
    with open(path, "r+b") as fh:
        fh.truncate(size - 1000)
    case = open_case(smv)
    src = case.source("soot_density", 1)
    assert src.truncated and src.complete_frames == 20
    assert any("tiny_burner_1_3.sf" in w and "20 complete frames" in w for w in case.warnings)
    case.read(float(src.times_s[-1]))  # the complete frames still read


def test_nan_in_one_frame_fails_that_frame_only(copy_case):
    """Frames are read lazily: a corrupt frame is found when it is read, named, and the
    rest of the case stays usable."""
    smv = copy_case("tiny_burner")
    path = os.path.join(os.path.dirname(smv), "tiny_burner_1_2.sf")
    case = open_case(smv)
    frame = case.source("hrrpuv", 1)._reader._frame_bytes
    with open(path, "r+b") as fh:
        fh.seek(SLICE_HEADER + 5 * frame + 16 + 4 * 500)
        fh.write(np.float32(np.nan).tobytes())
    case = open_case(smv)
    t5 = float(case.times("hrrpuv")[5])
    with pytest.raises(FdsFormatError, match=r"tiny_burner_1_2\.sf \(frame 5\).*non-finite"):
        case.read(t5, ["hrrpuv"])
    assert case.read(float(case.times("hrrpuv")[4]), ["hrrpuv"]).fields["hrrpuv_kw_m3"].max() > 0


def test_plot3d_truncated_and_wrong_dimensions(tmp_path, copy_case):
    data = _real("tiny_burner", "tiny_burner_1_1p00.q")
    with pytest.raises(FdsFormatError, match="past the end"):
        Plot3DFile(_write(tmp_path / "cut.q", data[:len(data) // 2]), 5)
    with pytest.raises(FdsFormatError, match=r"node counts \(17, 17, 25\) disagree"):
        Plot3DFile(_write(tmp_path / "ok.q", data), 5, (33, 17, 25))
    smv = copy_case("tiny_burner")
    path = os.path.join(os.path.dirname(smv), "tiny_burner_1_5p00.q")
    with open(path, "r+b") as fh:
        fh.truncate(os.path.getsize(path) - 7)
    case = open_case(smv)
    assert case.times("temperature", "plot3d").tolist() == pytest.approx([1.0, 2.01, 3.01, 4.0])
    assert any("tiny_burner_1_5p00.q" in w and "incomplete" in w for w in case.warnings)


@pytest.mark.parametrize("name,file", [("tiny_burner", "tiny_burner_1_1.s3d"),
                                       ("tiny_burner_fds5", "tiny_burner_fds5_01.s3d")])
def test_smoke3d_cut_anywhere_keeps_complete_frames(tmp_path, name, file):
    data = _real(name, file)
    full = Smoke3DFile(_write(tmp_path / "full.s3d", data))
    fifth = full._starts[5]  # start of frame 5's encoded bytes
    # Inside frame 5's sizes, just before its bytes, and inside its bytes.
    for cut in (fifth - 8, fifth - 2, fifth + 3):
        sm = Smoke3DFile(_write(tmp_path / f"cut{cut}.s3d", data[:cut]))
        assert sm.truncated and sm.complete_frames == 5
        assert "frame 5" in sm.truncation
        np.testing.assert_array_equal(sm.frame_bytes(4), full.frame_bytes(4))


def test_smoke3d_corrupt_sizes(tmp_path):
    data = bytearray(_real("tiny_burner", "tiny_burner_1_1.s3d"))
    # FDS 6 layout: header record (40 bytes), time record (12), sizes record: n_in at +56.
    data[56:60] = (12345).to_bytes(4, "little")
    with pytest.raises(FdsFormatError, match=r"frame 0 sizes.*12345 values, expected 7225"):
        Smoke3DFile(_write(tmp_path / "bad.s3d", data))


@pytest.mark.parametrize("maker", ["empty", "garbage", "text"])
def test_garbage_files(tmp_path, maker):
    payload = {"empty": b"", "garbage": np.random.default_rng(0).bytes(5000), "text": b"hello\n" * 100}[maker]
    path = _write(tmp_path / "junk.bin", payload)
    for reader in (lambda p: SliceFile(p, True), lambda p: Plot3DFile(p, 5), Smoke3DFile):
        with pytest.raises(FdsFormatError, match="junk.bin"):
            reader(path)


def _smv_lines():
    with open(smv_path("room_fire_small"), encoding="latin-1") as fh:
        return fh.read().splitlines(keepends=True)


def test_smv_cut_mid_block_names_the_line(tmp_path):
    lines = _smv_lines()
    trnx = next(n for n, line in enumerate(lines) if line.startswith("TRNX"))
    path = _write(tmp_path / "cut.smv", "".join(lines[:trnx + 30]).encode())
    with pytest.raises(FdsFormatError, match=r"cut\.smv \(line \d+, block TRNX\).*file ends.*node"):
        open_case(path)


def test_smv_cut_before_the_mesh(tmp_path):
    lines = _smv_lines()
    grid = next(n for n, line in enumerate(lines) if line.startswith("GRID"))
    path = _write(tmp_path / "early.smv", "".join(lines[:grid]).encode())
    with pytest.raises(FdsFormatError, match="no GRID block"):
        open_case(path)


def test_smv_mesh_count_mismatch(tmp_path):
    text = "".join(_smv_lines()).replace("NMESHES\n     1", "NMESHES\n     2")
    with pytest.raises(FdsFormatError, match="NMESHES says 2 meshes but 1 GRID"):
        open_case(_write(tmp_path / "count.smv", text.encode()))


def test_smv_names_a_missing_file(copy_case):
    """A file the index names but that is gone does not stop the case: a warning names it,
    and its quantity comes from the next source (here absorption is derived)."""
    smv = copy_case("room_fire_small")
    path = os.path.join(os.path.dirname(smv), "room_fire_small_1_4.sf")
    os.remove(path)
    case = open_case(smv)
    assert any("room_fire_small_1_4.sf" in w and "missing" in w for w in case.warnings)
    assert path in case.skipped_files and case.source("absorption", 1, "slice") is None
    assert case.read(12.0, ["absorption"], source="slice").derived == {"absorption_per_m": case.derivation(
        "absorption", "slice")}


def test_smv_unknown_keyword_is_a_warning(copy_case):
    smv = copy_case("room_fire_small")
    with open(smv, "a") as fh:
        fh.write("FUTUREKEYWORD\n 1 2 3\n\nFUTUREKEYWORD\n 4\n")
    case = open_case(smv)
    assert any("FUTUREKEYWORD (2 blocks)" in w for w in case.warnings)
    assert case.read(12.0).fields["soot_kg_m3"].max() > 0


def test_smv_binary_garbage(tmp_path):
    with pytest.raises(FdsFormatError, match="NUL"):
        open_case(_write(tmp_path / "bin.smv", b"GRID\x00\x01\x02" * 50))


def test_smv_slice_extents_disagree_with_file(tmp_path, copy_case):
    smv = copy_case("room_fire_small")
    with open(smv) as fh:
        text = fh.read()
    text = text.replace("SLCC     1 # STRUCTURED &     0    80     0    40     0    20 !      3",
                                    "SLCC     1 # STRUCTURED &     0    80     0    40     0    19 !      3")
    with open(smv, "w") as fh:
        fh.write(text)
    with pytest.raises(FdsFormatError, match=r"room_fire_small_1_3\.sf.*disagree"):
        open_case(smv)
