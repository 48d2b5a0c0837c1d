"""Fuzz: mutated headers and records of real FDS files fed to every reader.

Hypothesis overwrites bytes (biased towards headers and record markers, where a reader
takes sizes from the file), and cuts the file anywhere. The only outcomes allowed are
success or `FdsFormatError`; no other exception, and no allocation much larger than the
file (tracemalloc peak under 4 x the file size + 2 MB).
"""

from __future__ import annotations

import os
import tracemalloc

import numpy as np
import pytest
from conftest import smv_path
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from firesmoke_addon.fds import FdsFormatError, open_case
from firesmoke_addon.fds.plot3d import Plot3DFile
from firesmoke_addon.fds.slices import SliceFile
from firesmoke_addon.fds.smoke3d import Smoke3DFile

FUZZ = settings(max_examples=int(os.environ.get("FIRESMOKE_FUZZ_EXAMPLES", "150")), deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])


def _seed(name: str, file: str, keep: int | None = None) -> bytes:
    with open(os.path.join(os.path.dirname(smv_path(name)), file), "rb") as fh:
        data = fh.read()
    return data[:keep] if keep else data


SEEDS = {
    # A real slice cut to its header and three frames keeps the fuzz fast.
    "slice": ("tiny_burner", "tiny_burner_1_1.sf", 146 + 3 * (20 + 4 * 7225)),
    "plot3d": ("tiny_burner", "tiny_burner_1_1p00.q", None),
    "smoke3d_fds6": ("tiny_burner", "tiny_burner_1_1.s3d", 4000),
    "smoke3d_fds5": ("tiny_burner_fds5", "tiny_burner_fds5_01.s3d", 3000),
}


def _read_all(kind: str, path: str) -> None:
    if kind == "slice":
        sf = SliceFile(path, True)
        for n in range(sf.complete_frames):
            np.asarray(sf.cells(n)).sum()
    elif kind == "plot3d":
        p3 = Plot3DFile(path, 5)
        for q in range(5):
            np.asarray(p3.quantity(q)).sum()
    else:
        sm = Smoke3DFile(path)
        for n in range(sm.complete_frames):
            sm.frame_bytes(n)


def _mutations(size: int):
    hot = st.integers(0, min(size - 1, 200))  # headers and the first markers
    anywhere = st.integers(0, size - 1)
    return st.lists(st.tuples(st.one_of(hot, anywhere), st.integers(0, 255)), max_size=8)


@pytest.mark.parametrize("kind", sorted(SEEDS))
def test_mutated_binary_files(tmp_path, kind):
    seed = _seed(*SEEDS[kind])
    path = str(tmp_path / f"fuzz_{kind}.bin")

    @FUZZ
    @given(edits=_mutations(len(seed)), cut=st.one_of(st.none(), st.integers(0, len(seed))),
           big=st.sampled_from([None, 2**31 - 1, 2**30, -1, 0x7FFF0000]))
    def run(edits, cut, big):
        data = bytearray(seed)
        for pos, value in edits:
            data[pos] = value
        if big is not None and edits:
            pos = edits[0][0] & ~3
            data[pos:pos + 4] = int(big).to_bytes(4, "little", signed=True)
        if cut is not None:
            data = data[:cut]
        with open(path, "wb") as fh:
            fh.write(data)
        tracemalloc.start()
        try:
            _read_all(kind, path)
        except FdsFormatError as exc:
            assert path in str(exc)
        finally:
            peak = tracemalloc.get_traced_memory()[1]
            tracemalloc.stop()
        assert peak < 4 * len(seed) + 2_000_000

    run()


def test_mutated_smv_index(tmp_path):
    """Lines of the real room_fire_small index dropped, duplicated or garbled; the data
    files stay, so a surviving index must also open the case."""
    folder = os.path.dirname(smv_path("room_fire_small"))
    with open(smv_path("room_fire_small"), encoding="latin-1") as fh:
        lines = fh.read().splitlines()
    path = os.path.join(str(tmp_path), "fuzz.smv")
    for name in os.listdir(folder):
        if not name.endswith(".smv"):
            os.symlink(os.path.join(folder, name), os.path.join(str(tmp_path), name))
    garble = st.sampled_from(["", "x", "-1", "999999999", "nan", "1e400", " 0 0 0", "GRID", "OBST", "\t", "!"])

    @FUZZ
    @given(ops=st.lists(st.tuples(st.integers(0, len(lines) - 1), st.sampled_from(["drop", "dup", "garble"]), garble),
                        max_size=6),
           cut=st.one_of(st.none(), st.integers(0, len(lines))))
    def run(ops, cut):
        text = list(lines)
        for pos, op, junk in ops:
            pos = min(pos, len(text) - 1)
            if op == "drop":
                del text[pos]
            elif op == "dup":
                text.insert(pos, text[pos])
            else:
                text[pos] = junk
            if not text:
                break
        if cut is not None:
            text = text[:cut]
        with open(path, "w", encoding="latin-1") as fh:
            fh.write("\n".join(text))
        try:
            case = open_case(path)
            case.read(12.0, ["soot_density", "temperature"])
        except FdsFormatError:
            pass

    run()
