"""A case is untrusted input (issue: untrusted cases): `fds export` writes only inside
--out, under safe names, atomically, never through a planted symlink, keeps what exists
unless asked, and says when a frame mixes times; the index's file names cannot make it
read outside the case folder. Each test damages a copy of a shipped case and checks what
changed on disk, outside the target folder too."""

from __future__ import annotations

import os
import shutil
import subprocess
import sys

import pytest
from conftest import ROOT, case_dir, snapshot_files

from firesmoke_addon.fds import open_case
from firesmoke_addon.files import OutputError, atomic_output, safe_name


def copy_case(tmp_path, name="tiny_burner"):
    target = tmp_path / "case"
    shutil.copytree(case_dir(name), target)
    return target, target / f"{name}.smv"


def set_chid(smv, chid):
    text = smv.read_text(encoding="latin-1").splitlines()
    text[text.index("CHID") + 1] = chid
    smv.write_text("\n".join(text) + "\n", encoding="latin-1")


def export(*args, timeout=300):
    return subprocess.run([sys.executable, "-m", "firesmoke_addon.fds", "export", *map(str, args)],
                          capture_output=True, text=True, timeout=timeout, cwd=ROOT, check=False)


@pytest.mark.parametrize("chid", ["../../escaped", "/tmp/firesmoke_absolute_chid", "a/b\\c\x07d"])
def test_the_chid_cannot_steer_a_write_outside_out(tmp_path, chid):
    _, smv = copy_case(tmp_path)
    set_chid(smv, chid)
    out = tmp_path / "out" / "deep"
    before = snapshot_files(tmp_path)
    proc = export(smv, "--time", "3", "--out", out)
    assert proc.returncode == 0, proc.stderr
    after = snapshot_files(tmp_path)
    new = set(after) - set(before)
    assert new and all(p.startswith(os.path.join("out", "deep") + os.sep) for p in new), new
    assert all(not n.split(os.sep)[-1].startswith(".") for n in new)  # no temporary file left
    assert not os.path.exists("/tmp/firesmoke_absolute_chid_t0003.000.vdb")
    assert {os.path.basename(p) for p in new} == {f"{safe_name(chid)}_t0003.000.vdb", f"{safe_name(chid)}_summary.json"}


def test_existing_outputs_are_kept_unless_asked(tmp_path):
    _, smv = copy_case(tmp_path)
    out = tmp_path / "out"
    assert export(smv, "--time", "3", "--out", out).returncode == 0
    vdb = out / "tiny_burner_t0003.000.vdb"
    vdb.write_bytes(b"the artist's own file")
    again = export(smv, "--time", "3", "--out", out)
    assert again.returncode == 2 and "exists" in again.stderr and "tiny_burner_t0003.000.vdb" in again.stderr
    assert vdb.read_bytes() == b"the artist's own file"
    assert export(smv, "--time", "3", "--out", out, "--overwrite").returncode == 0
    assert vdb.stat().st_size > 1000 and vdb.read_bytes()[:4] != b"the "


def test_a_planted_symlink_is_never_written_through(tmp_path):
    _, smv = copy_case(tmp_path)
    out = tmp_path / "out"
    out.mkdir()
    victim = tmp_path / "victim.txt"
    victim.write_text("precious")
    for name in ("tiny_burner_summary.json", "tiny_burner_t0003.000.vdb"):
        os.symlink(victim, out / name)
    refused = export(smv, "--time", "3", "--out", out)
    assert refused.returncode == 2 and "exists" in refused.stderr
    assert victim.read_text() == "precious"
    replaced = export(smv, "--time", "3", "--out", out, "--overwrite")
    assert replaced.returncode == 0, replaced.stderr
    assert victim.read_text() == "precious"  # the links were replaced, their target untouched
    assert not (out / "tiny_burner_summary.json").is_symlink() and (out / "tiny_burner_summary.json").stat().st_size


def test_concurrent_exports_into_one_folder(tmp_path):
    """Unique temporary names: nine exports of one frame into one folder at once all succeed
    (a fixed `.part` name made 1 of 9 fail on rename)."""
    _, smv = copy_case(tmp_path)
    out = tmp_path / "out"
    out.mkdir()
    procs = [subprocess.Popen([sys.executable, "-m", "firesmoke_addon.fds", "export", str(smv), "--time", "3",
                               "--out", str(out), "--overwrite"], cwd=ROOT, stdout=subprocess.PIPE,
                              stderr=subprocess.PIPE, text=True) for _ in range(9)]
    results = [p.communicate(timeout=300) + (p.returncode,) for p in procs]
    assert all(code == 0 for _, _, code in results), [err for _, err, code in results if code]
    assert sorted(os.listdir(out)) == ["tiny_burner_summary.json", "tiny_burner_t0003.000.vdb"]


@pytest.mark.parametrize("what", ["empty", "a file", "read-only"])
def test_an_unusable_out_is_one_clear_error(tmp_path, what):
    _, smv = copy_case(tmp_path)
    if what == "empty":
        out = ""
    elif what == "a file":
        out = tmp_path / "plain.txt"
        out.write_text("x")
    else:
        if os.geteuid() == 0:
            pytest.skip("root writes into read-only folders")
        out = tmp_path / "ro"
        out.mkdir()
        out.chmod(0o555)
    proc = export(smv, "--time", "3", "--out", out)
    assert proc.returncode == 2 and proc.stderr.startswith("error: ") and "Traceback" not in proc.stderr
    assert len(proc.stderr.strip().splitlines()) == 1
    if what != "empty":
        assert not [n for n in os.listdir(tmp_path) if n.endswith(".part")]


def test_a_failed_write_leaves_nothing(tmp_path):
    with pytest.raises(RuntimeError), atomic_output(str(tmp_path), "x.vdb") as temporary:
        with open(temporary, "w") as fh:
            fh.write("half")
        raise RuntimeError("killed mid-write")
    assert os.listdir(tmp_path) == []
    with pytest.raises(OutputError), atomic_output(str(tmp_path), "../x.vdb"):
        pass


def test_reads_stay_in_the_case_folder(tmp_path):
    """An index naming `../outside/x.sf` or an absolute path: not read, with a warning
    naming it; allow_outside_files reads it."""
    case, smv = copy_case(tmp_path)
    outside = tmp_path / "outside"
    outside.mkdir()
    text = smv.read_text(encoding="latin-1")
    shutil.move(case / "tiny_burner_1_1.sf", outside / "tiny_burner_1_1.sf")
    text = text.replace(" tiny_burner_1_1.sf\n", " ../outside/tiny_burner_1_1.sf\n")
    shutil.move(case / "tiny_burner_1_2.sf", outside / "tiny_burner_1_2.sf")
    text = text.replace(" tiny_burner_1_2.sf\n", f" {outside / 'tiny_burner_1_2.sf'}\n")
    smv.write_text(text, encoding="latin-1")
    confined = open_case(smv)
    refused = [w for w in confined.warnings if "outside the case folder" in w]
    assert len(refused) == 2 and any("../outside/tiny_burner_1_1.sf" in w for w in refused)
    assert not any("outside" in p for e in confined.index.files for p in [e.path])
    trusting = open_case(smv, allow_outside_files=True)
    assert len(trusting.index.files) == len(confined.index.files) + 2


def test_a_frame_of_mixed_times_is_a_warning_and_strict_refuses_it(tmp_path):
    """One quantity's file cut short: export --time 4.5 warns that that quantity's data come
    from another time; --strict refuses the frame (exit 3)."""
    case, smv = copy_case(tmp_path)
    sf = case / "tiny_burner_1_1.sf"  # the first 3D slice; cut it to about a third of its frames
    data = sf.read_bytes()
    sf.write_bytes(data[: len(data) // 3])
    out = tmp_path / "out"
    proc = export(smv, "--time", "4.5", "--out", out)
    assert proc.returncode == 0, proc.stderr
    warned = [line for line in proc.stderr.splitlines() if line.startswith("warning: t = 4.5 s: temperature_k:")]
    assert len(warned) == 1 and "1.25" in warned[0]  # the cut file's last complete frame
    strict = export(smv, "--time", "4.5", "--out", tmp_path / "strict", "--strict")
    assert strict.returncode == 3 and "--strict" in strict.stderr
    nan = export(smv, "--time", "nan", "--out", out)
    assert nan.returncode == 2 and "finite" in nan.stderr


def edit_line(smv, keyword, occurrence, new_values):
    """Replace the data line after the `occurrence`-th `keyword` line of an index."""
    lines = smv.read_text(encoding="latin-1").splitlines()
    at = [n for n, line in enumerate(lines) if line.split() and line.split()[0] == keyword][occurrence]
    lines[at + 1] = new_values
    smv.write_text("\n".join(lines) + "\n", encoding="latin-1")


@pytest.mark.parametrize("keyword, values, says", [
    ("GRID", "  16.7  16  24  0 0 0 0 0 0", "IBAR JBAR KBAR"),
    ("PDIM", "  1.0 0.0 0.0 1.0 0.0 1.5 0 0 0", "expected a positive size"),
    ("PDIM", "  0.0 0.0 0.0 1.0 0.0 1.5 0 0 0", "expected a positive size"),
    ("PDIM", "  0.0 1e308 0.0 1.0 0.0 1.5 0 0 0", "expected a positive size"),
    ("ALBEDO", "  nan", "albedo"),
])
def test_the_geometry_is_checked_before_anything_is_allocated(tmp_path, keyword, values, says):
    """One number in the index can ask for terabytes (GRID 1000^3 made `info` take 991 MB
    from a 9 KB .smv) or be nonsense that was read silently (GRID 16.7 as 16, PDIM reversed):
    each is one clear error naming the index, its line and what is wrong."""
    from firesmoke_addon.fds import FdsFormatError

    _, smv = copy_case(tmp_path)
    edit_line(smv, keyword, 0, values)
    with pytest.raises(FdsFormatError, match=says) as info:
        open_case(smv)
    assert str(smv) in str(info.value)


def test_meshes_far_apart_are_read_sparse_and_a_dense_grid_is_refused(tmp_path, monkeypatch):
    """multimesh with its second mesh moved 1000 km away (the issue's 28.6 GiB request): one
    dense grid over both at 5 cm would be 2e7 cells along x. The case opens (its budget is the
    meshes' blocks, 2 x 6144 cells), a dense read is refused before allocating with the size and
    the limit, and the sparse read holds each mesh as it reads alone; a raised limit
    (FIRESMOKE_MEMORY_GB) is the user's to give."""
    import numpy as np

    from firesmoke_addon.fds import FdsFormatError

    _, smv = copy_case(tmp_path, "multimesh")
    lines = smv.read_text(encoding="latin-1").splitlines()
    second = [n for n, line in enumerate(lines) if line.strip() == "TRNX"][1]
    for n in range(second + 2, second + 2 + 17):  # its 17 node lines: "index coordinate"
        i, x = lines[n].split()
        lines[n] = f"    {i}    {float(x) + 1e6:.5f}"
    smv.write_text("\n".join(lines) + "\n", encoding="latin-1")
    case = open_case(smv)
    assert [b.grid.shape for b in case.blocks()] == [(16, 16, 24), (16, 16, 24)]
    with pytest.raises(FdsFormatError, match=r"dense grid.*GiB.*FIRESMOKE_MEMORY_GB.*read_sparse"):
        case.read(3.0)
    sparse = case.read_sparse(3.0, ["soot_density"])
    assert sparse.cells == 2 * 16 * 16 * 24 and sparse.lattice.shape[0] > 2e7
    for block, number in zip(sparse.blocks, (1, 2)):
        alone = case.read(3.0, ["soot_density"], mesh=number)
        np.testing.assert_array_equal(block.fields["soot_kg_m3"], alone.fields["soot_kg_m3"])
    monkeypatch.setenv("FIRESMOKE_MEMORY_GB", "nonsense")
    with pytest.raises(ValueError, match="FIRESMOKE_MEMORY_GB"):
        open_case(smv)
    # The limit applies to any case: tiny_burner's 6144 cells need about 0.6 MB a frame.
    monkeypatch.setenv("FIRESMOKE_MEMORY_GB", "0.0001")
    with pytest.raises(FdsFormatError, match="GiB per frame"):
        open_case(copy_case(tmp_path / "tiny")[1])
    monkeypatch.setenv("FIRESMOKE_MEMORY_GB", "0.01")
    assert open_case(tmp_path / "tiny" / "case" / "tiny_burner.smv").global_grid().shape == (16, 16, 24)


@pytest.mark.parametrize("value", ["abc", "nan", "-8700", "inf"])
def test_a_bad_mass_extinction_coefficient_is_an_error_naming_the_line(tmp_path, value):
    from firesmoke_addon.fds import FdsFormatError

    _, smv = copy_case(tmp_path)
    lines = smv.read_text(encoding="latin-1").splitlines()
    at = next(n for n, line in enumerate(lines) if line.startswith("SMOKF3D"))
    parts = lines[at].split()
    parts[2] = value
    lines[at] = " ".join(parts)
    smv.write_text("\n".join(lines) + "\n", encoding="latin-1")
    with pytest.raises(FdsFormatError, match=f"line {at + 1}.*mass extinction coefficient"):
        open_case(smv)


def test_info_peaks_read_a_bounded_number_of_frames(monkeypatch):
    """`info` on a long series reads at most PEAK_FRAMES frames per quantity for its peaks
    (evenly spread, so a peak near the end is still seen), and --no-peaks reads none."""
    from firesmoke_addon.fds import summary

    case = open_case(case_dir("tiny_burner") + "/tiny_burner.smv")
    reads = []
    real_read = case.read_sparse
    monkeypatch.setattr(case, "read_sparse", lambda t, *a, **k: reads.append(t) or real_read(t, *a, **k))
    quantities = {"hrrpuv": summary.summarise(case, "smoke3d", peaks=False)["quantities"]["hrrpuv"]}
    n = len(quantities["hrrpuv"]["times"])
    assert n > 40
    sampled = summary.peak_values(case, quantities, "smoke3d", max_frames=10)
    assert len(reads) == 10 and reads[0] == quantities["hrrpuv"]["times"][0] and reads[-1] == quantities["hrrpuv"]["times"][-1]
    reads.clear()
    full = summary.peak_values(case, quantities, "smoke3d", max_frames=n)
    assert len(reads) == n and 0.5 * full["hrrpuv_kw_m3"] < sampled["hrrpuv_kw_m3"] <= full["hrrpuv_kw_m3"]
    proc = subprocess.run([sys.executable, "-m", "firesmoke_addon.fds", "info", case.path, "--json", "--no-peaks"],
                          capture_output=True, text=True, timeout=120, cwd=ROOT, check=False)
    assert proc.returncode == 0 and '"peaks"' not in proc.stdout


def test_silent_misreadings_are_errors_or_warnings(tmp_path):
    """What was read wrong without a word: a second TRNX block for a mesh (the last won), a
    slice whose frame times go backwards (nearest and linear frames chose wrong frames: the
    file is left out with its reason, like any unreadable file), a UTF-8 CHID with a byte
    that str.splitlines() breaks at (U+00C5 is C3 85) and a file name with it, and an index
    that is not UTF-8."""
    import struct

    from firesmoke_addon.fds import FdsFormatError

    _, smv = copy_case(tmp_path)
    lines = smv.read_text(encoding="utf-8").splitlines()
    at = lines.index("TRNX")
    block = lines[at:at + 2 + 17]
    twice = smv.with_name("twice.smv")
    twice.write_text("\n".join(lines[:at] + block + lines[at:]) + "\n", encoding="utf-8")
    with pytest.raises(FdsFormatError, match="a second TRNX block"):
        open_case(twice)

    sf = smv.parent / "tiny_burner_1_1.sf"
    data = bytearray(sf.read_bytes())
    header = 3 * (30 + 8) + (24 + 8)
    frame = 4 + 4 + 4 + 4 * 16 * 16 * 24 + 4 + 4  # time record, values record
    first, second = header + 4, header + frame + 4
    data[first:first + 4], data[second:second + 4] = struct.pack("<f", 2.0), struct.pack("<f", 1.0)
    sf.write_bytes(bytes(data))
    case = open_case(smv)
    assert any("frame times do not increase" in why for why in case.skipped_files.values())

    _, smv2 = copy_case(tmp_path / "utf8")
    text = smv2.read_text(encoding="utf-8")
    chid_line = text.split("\n").index("CHID") + 1
    lines = text.split("\n")
    lines[chid_line] = "BRÅND"
    renamed = smv2.parent / "tiny_burner_Å_1.sf"
    (smv2.parent / "tiny_burner_1_1.sf").rename(renamed)
    text = "\n".join(lines).replace(" tiny_burner_1_1.sf\n", " tiny_burner_Å_1.sf\n")
    smv2.write_text(text, encoding="utf-8")
    case = open_case(smv2)
    assert case.chid == "BRÅND"
    assert any(e.path == str(renamed) for e in case.index.files) and str(renamed) not in case.skipped_files
    smv2.write_bytes(smv2.read_bytes().replace("BRÅND".encode(), b"BR\xc5ND"))  # latin-1, not UTF-8
    with pytest.raises(FdsFormatError, match=r"not UTF-8"):
        open_case(smv2)
