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
from conftest import ROOT, case_dir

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


def snapshot(folder):
    """Every file under folder with its size and modification time."""
    out = {}
    for root, _, files in os.walk(folder):
        for f in files:
            p = os.path.join(root, f)
            st = os.lstat(p)
            out[os.path.relpath(p, folder)] = (st.st_size, st.st_mtime_ns)
    return out


@pytest.mark.parametrize("chid", ["../../escaped", "/tmp/firesmoke_absolute_chid", "a/b\\c\x07d"])
def test_the_chid_cannot_steer_a_write_outside_out(tmp_path, chid):
    case, smv = copy_case(tmp_path)
    set_chid(smv, chid)
    out = tmp_path / "out" / "deep"
    before = snapshot(tmp_path)
    proc = export(smv, "--time", "3", "--out", out)
    assert proc.returncode == 0, proc.stderr
    after = snapshot(tmp_path)
    new = set(after) - set(before)
    assert new and all(p.startswith(os.path.join("out", "deep") + os.sep) for p in new), new
    assert all(not n.split(os.sep)[-1].startswith(".") for n in new)  # no temporary file left
    assert not os.path.exists("/tmp/firesmoke_absolute_chid_t0003.000.vdb")
    assert {os.path.basename(p) for p in new} == {f"{safe_name(chid)}_t0003.000.vdb", f"{safe_name(chid)}_summary.json"}


def test_existing_outputs_are_kept_unless_asked(tmp_path):
    case, smv = copy_case(tmp_path)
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
    case, smv = copy_case(tmp_path)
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
    case, smv = copy_case(tmp_path)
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
    case, smv = copy_case(tmp_path)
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
    with pytest.raises(OutputError):
        with atomic_output(str(tmp_path), "../x.vdb"):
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
