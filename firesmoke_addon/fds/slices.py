"""FDS slice files (`.sf`): 3D slices, cell-centred (`SLCC`) and node-centred (`SLCF`).

Layout (Fortran records, FDS 5 and 6 alike): three 30-character label records (long
label, short label, units), one record of six int32 index extents i1 i2 j1 j2 k1 k2,
then per frame one record with the float32 time (s) and one record with
(i2-i1+1)(j2-j1+1)(k2-k1+1) float32 values, i fastest (Fortran order).

Where values sit:
- node-centred slices: entry n on an axis is node i1+n;
- cell-centred slices: entry n is cell i1+n, where FDS cell c spans nodes c-1..c, so
  entry 0 on each axis is cell i1, outside the box [i1, i2]: for a slice over the whole
  mesh it is the ghost cell beyond the boundary (FDS writes padding there; fdsreader
  drops it too). `cells()` returns the cells inside the box, i1+1..i2.

Frames are read lazily: opening a file reads its header and checks every frame's record
markers with one vectorised pass over a memory map; a frame's values are read (into an
array of their own) only when that frame is asked for. A file FDS is still writing is cut after its last
complete frame (`truncated`, `truncation`).
"""

from __future__ import annotations

import os

import numpy as np

from .errors import FdsFormatError
from .fortran import RecordFile, checked_extent, fixed_string

LABEL_RECORD_BYTES = 30


class SliceFile:
    """A lazily read slice file. Arrays are indexed [i, j, k] = [x, y, z]."""

    def __init__(self, path: str | os.PathLike, cell_centred: bool):
        self.file = RecordFile(path)
        self.path = self.file.path
        self.cell_centred = cell_centred
        offset = 0
        labels = []
        for name in ("long label", "short label", "units"):
            payload, offset = self.file.record(offset, f"header {name}", LABEL_RECORD_BYTES)
            labels.append(fixed_string(payload))
        self.long_label, self.short_label, self.units = labels
        payload, offset = self.file.record(offset, "header index extents", 24)
        self.extent = checked_extent(self.path, payload.view("<i4"), "header index extents")
        i1, i2, j1, j2, k1, k2 = self.extent
        self.shape = (i2 - i1 + 1, j2 - j1 + 1, k2 - k1 + 1)
        n_values = int(np.prod(self.shape, dtype=np.int64))
        self._header_bytes = offset
        self._values_bytes = 4 * n_values
        self._frame_bytes = 12 + 8 + self._values_bytes
        if self._values_bytes > 2**31 - 1:
            raise FdsFormatError(self.path, f"extents {self.extent} give a frame of {self._values_bytes} bytes, "
                                 "more than a Fortran record can hold", record="header index extents")
        body = self.file.size - offset
        n_frames = body // self._frame_bytes
        self.truncated = body % self._frame_bytes != 0
        self.truncation = (
            f"cut {body % self._frame_bytes} bytes into frame {n_frames} at byte "
            f"{offset + n_frames * self._frame_bytes} of {self.file.size}" if self.truncated else "")
        self._check_markers(n_frames)
        self.times_s = self._read_times(n_frames)
        self.file.release()

    @property
    def complete_frames(self) -> int:
        return len(self.times_s)

    @property
    def is_3d(self) -> bool:
        return min(self.shape) > 1

    def _frame_offsets(self, n_frames: int) -> np.ndarray:
        return self._header_bytes + np.arange(n_frames, dtype=np.int64) * self._frame_bytes

    def _check_markers(self, n_frames: int) -> None:
        """Every complete frame must have markers 4,4 around its time and n,n around its values."""
        if n_frames == 0:
            return
        starts = self._frame_offsets(n_frames)
        data = self.file.data
        expected = {0: 4, 8: 4, 12: self._values_bytes, 16 + self._values_bytes: self._values_bytes}
        for delta, want in expected.items():
            idx = (starts + delta)[:, None] + np.arange(4)
            got = data[idx].view("<i4").ravel()
            bad = np.nonzero(got != want)[0]
            if bad.size:
                frame = int(bad[0])
                raise FdsFormatError(
                    self.path, f"record marker {int(got[frame])} at byte {int(starts[frame] + delta)}, expected {want}",
                    record=f"frame {frame} {'time' if delta < 12 else 'values'}")

    def _read_times(self, n_frames: int) -> np.ndarray:
        idx = (self._frame_offsets(n_frames) + 4)[:, None] + np.arange(4)
        times = self.file.data[idx].view("<f4").ravel().astype(np.float64)
        if not np.all(np.isfinite(times)):
            bad = int(np.nonzero(~np.isfinite(times))[0][0])
            raise FdsFormatError(self.path, f"time {times[bad]} is not finite", record=f"frame {bad} time")
        check_increasing(times, self.path)
        return times

    def frame(self, n: int) -> np.ndarray:
        """Frame n as written: float32 [i, j, k], a view of an array of its own (writable)."""
        if not 0 <= n < self.complete_frames:
            raise IndexError(f"{self.path}: frame {n} outside 0..{self.complete_frames - 1}")
        start = int(self._frame_offsets(n + 1)[n]) + 16  # markers 4, time 4, marker 4, marker 4
        values = self.file.read_array(start, self._values_bytes // 4, "<f4", f"frame {n} values")
        ni, nj, nk = self.shape
        return values.reshape(nk, nj, ni).transpose(2, 1, 0)

    def cells(self, n: int) -> np.ndarray:
        """Frame n of a cell-centred slice without the ghost entries: FDS cells i1+1..i2."""
        if not self.cell_centred:
            raise ValueError(f"{self.path}: cells() is for cell-centred slices; this one is node-centred")
        return self.frame(n)[1:, 1:, 1:]


def check_increasing(times_s: np.ndarray, path: str) -> None:
    """FDS writes frames in time order: times that do not increase (a file put together from
    pieces, or corrupt) would make nearest and linear frame choices take the wrong frames."""
    steps = np.diff(np.asarray(times_s, np.float64))
    if steps.size and not np.all(steps > 0):
        bad = int(np.nonzero(steps <= 0)[0][0])
        raise FdsFormatError(path, f"frame times do not increase: {times_s[bad]:g} s then {times_s[bad + 1]:g} s",
                             record=f"frames {bad} and {bad + 1}")
