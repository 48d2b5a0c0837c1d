"""FDS Smoke3D files (`.s3d`): one byte per node per frame, run-length encoded.

Smoke3D is FDS's default 3D output, so most real cases have only it. Each frame holds,
for every node of the mesh (i fastest), one byte that Smokeview turns into opacity or
colour. This module reads the bytes back and decodes them to physical units.

Layout
- FDS 6: Fortran records. Header record of eight int32 (1, version, i1, i2, j1, j2, k1,
  k2); per frame a record with the float32 time (s), a record with int32 n_in (nodes)
  and n_out (encoded bytes), and a record of n_out bytes.
- FDS 5: the same values as a plain byte stream, without record markers.
- Run-length encoding: byte 255 is a mark followed by a value and a repeat count;
  any other byte is a literal. Values never exceed 254, so every 255 is a mark.

Decoding (the encodings are FDS's own; the constants are its defaults
HRRPUV_MAX_SMV = 1200 kW/m3, TEMP_MIN_SMV = 20 C, TEMP_MAX_SMV = 2000 C):
- soot density: FDS writes b = NINT(254 (1 - exp(-K rho dx))), K the mass extinction
  coefficient from the `SMOKF3D` line (8700 m2/kg by default; FDS 5 states none and
  uses 8700), dx the smallest cell size of the mesh. Inverse:
  rho = -ln(1 - b/254) / (K dx). Rounding to the nearest byte gives an error of at most
  |d rho| = 0.5 / (254 K dx (1 - b/254)), which grows towards opaque cells; b = 254
  (opacity 1) only bounds rho from below and is decoded at b = 253.75.
  FDS 5 labels the file SOOT MASS FRACTION, but its bytes encode soot density the same
  way (measured on tiny_burner_fds5 against the soot density slice: ratio 0.97 at
  t = 3 s, correlation 0.99).
- HRRPUV: b = INT(254 q / 1200), q clipped to [0, 1200] kW/m3. Decoded at the middle of
  its bin, q = (b + 0.5) 1200/254, and b = 0 as 0; error at most 2.36 kW/m3 (4.72 for
  b = 0). Values above 1200 kW/m3 are clipped by FDS and cannot be recovered: the
  decoder counts saturated nodes so the case summary can warn.
- temperature: b = INT(254 (T - 20)/1980), T clipped to [20, 2000] C. Decoded at the
  middle of its bin, T = 20 + (b + 0.5) 1980/254 C, b = 0 as 20 C and b = 254 as
  2000 C; error at most 3.9 K.
- These decodings agree with fdsreader's `to_physical` (tests/test_against_fdsreader.py).
- FDS 6.11 changed the format (header version 1: soot linear in the frame maximum,
  rounding instead of truncation). No such output exists here to test against, so a
  version-1 file is refused with a clear error rather than decoded by guesswork.
"""

from __future__ import annotations

import os
import struct

import numpy as np

from .errors import FdsFormatError
from .fortran import RecordFile, checked_extent
from .slices import check_increasing

HRRPUV_MAX_SMV_KW_M3 = 1200.0
TEMP_MIN_SMV_C = 20.0
TEMP_MAX_SMV_C = 2000.0
BYTE_MAX = 254.0
RLE_MARK = 255


def rle_decode(encoded: np.ndarray, n_out: int, path: str, record: str) -> np.ndarray:
    """Expand FDS's run-length encoding (vectorised: every 255 starts a mark-value-count triple)."""
    encoded = np.asarray(encoded, dtype=np.uint8)
    marks = np.nonzero(encoded == RLE_MARK)[0]
    if marks.size and (marks[-1] + 2 >= encoded.size or np.any(np.diff(marks) < 3)):
        raise FdsFormatError(path, "run-length mark without its value and count", record=record)
    lengths = np.ones(encoded.size, np.int32)
    lengths[marks] = 0
    lengths[marks + 1] = encoded[marks + 2]
    lengths[marks + 2] = 0
    total = int(lengths.sum(dtype=np.int64))
    if total != n_out:
        raise FdsFormatError(path, f"run-length data expand to {total} values, expected {n_out}", record=record)
    return np.repeat(encoded, lengths)


class Smoke3DFile:
    """A Smoke3D file: frame times and lazily decoded frames, arrays indexed [i, j, k]."""

    def __init__(self, path: str | os.PathLike):
        self.file = RecordFile(path)
        self.path = self.file.path
        head = self.file.int32s(0, 1, "header")[0] if self.file.size >= 4 else None
        self.fortran_records = head == 32
        if self.fortran_records:
            payload, offset = self.file.record(0, "header", 32)
            header = payload.view("<i4")
        else:
            header = self.file.int32s(0, 8, "header")
            offset = 32
        if int(header[0]) != 1:
            raise FdsFormatError(self.path, f"header starts with {int(header[0])}, expected 1 (Smoke3D format id)",
                                 record="header")
        if int(header[1]) != 0:
            raise FdsFormatError(self.path, f"Smoke3D format version {int(header[1])} (FDS 6.11 or later) is not "
                                 "supported yet; version 0 (FDS 5 to 6.10) is", record="header")
        self.extent = checked_extent(self.path, header[2:8], "header")
        i1, i2, j1, j2, k1, k2 = self.extent
        self.shape = (i2 - i1 + 1, j2 - j1 + 1, k2 - k1 + 1)
        self.n_nodes = int(np.prod(self.shape, dtype=np.int64))
        self._scan(offset)
        self.file.release()

    def _scan(self, offset: int) -> None:
        """Walk the frame headers once; stop at the first frame the file does not hold whole."""
        times, starts, lengths = [], [], []
        self.truncated, self.truncation = False, ""
        size = self.file.size
        data = self.file.data
        while offset < size:
            frame = len(times)
            try:
                if self.fortran_records:
                    payload, nxt = self.file.record(offset, f"frame {frame} time", 4)
                    (time_s,) = payload.view("<f4")
                    payload, nxt = self.file.record(nxt, f"frame {frame} sizes", 8)
                    n_in, n_out = (int(v) for v in payload.view("<i4"))
                    self._check_sizes(frame, n_in, n_out)
                    payload, nxt = self.file.record(nxt, f"frame {frame} bytes", n_out)
                    start = nxt - 4 - n_out
                else:
                    if offset + 12 > size:
                        raise _Cut()
                    time_s, n_in, n_out = struct.unpack("<fii", data[offset:offset + 12].tobytes())
                    self._check_sizes(frame, n_in, n_out)
                    start, nxt = offset + 12, offset + 12 + n_out
                    if nxt > size:
                        raise _Cut()
            except _Cut:
                self._cut(frame, offset)
                break
            except FdsFormatError as exc:
                # A record that runs past the end is a file FDS is still writing; anything
                # else (a wrong marker inside the file) is corruption.
                if "past the end" in exc.what or "file ends" in exc.what:
                    self._cut(frame, offset)
                    break
                raise
            if not np.isfinite(time_s):
                raise FdsFormatError(self.path, f"time {time_s} is not finite", record=f"frame {frame} time")
            times.append(float(time_s))
            starts.append(start)
            lengths.append(n_out)
            offset = nxt
        self.times_s = np.array(times, dtype=np.float64)
        check_increasing(self.times_s, self.path)
        self._starts = starts
        self._lengths = lengths

    def _cut(self, frame: int, offset: int) -> None:
        self.truncated = True
        self.truncation = f"cut inside frame {frame} at byte {offset} of {self.file.size}"

    def _check_sizes(self, frame: int, n_in: int, n_out: int) -> None:
        if n_in != self.n_nodes:
            raise FdsFormatError(self.path, f"frame holds {n_in} values, expected {self.n_nodes} "
                                 f"for extents {self.extent}", record=f"frame {frame} sizes")
        # Run-length output is never longer than its input (runs of 4+ shrink to 3 bytes).
        if not 0 <= n_out <= n_in:
            raise FdsFormatError(self.path, f"encoded size {n_out} outside 0..{n_in}", record=f"frame {frame} sizes")

    @property
    def complete_frames(self) -> int:
        return len(self.times_s)

    def frame_bytes(self, n: int) -> np.ndarray:
        """Frame n's decoded bytes as uint8 [i, j, k] at the nodes."""
        if not 0 <= n < self.complete_frames:
            raise IndexError(f"{self.path}: frame {n} outside 0..{self.complete_frames - 1}")
        start = self._starts[n]
        encoded = self.file.read_array(start, self._lengths[n], "u1", f"frame {n} bytes")
        values = rle_decode(encoded, self.n_nodes, self.path, f"frame {n} bytes")
        if np.any(values > BYTE_MAX):
            raise FdsFormatError(self.path, "decoded byte 255 is not a Smoke3D value", record=f"frame {n} bytes")
        ni, nj, nk = self.shape
        return values.reshape(nk, nj, ni).transpose(2, 1, 0)


class _Cut(Exception):
    pass


def decode_soot_kg_m3(b: np.ndarray, mass_extinction_m2_kg: float, cell_size_m: float) -> np.ndarray:
    """Soot density (kg/m3) from Smoke3D opacity bytes: rho = -ln(1 - b/254) / (K dx)."""
    if not (mass_extinction_m2_kg > 0 and cell_size_m > 0):
        raise ValueError(f"mass extinction {mass_extinction_m2_kg} m2/kg and cell size {cell_size_m} m must be > 0")
    opacity = np.minimum(b.astype(np.float64), BYTE_MAX - 0.25) / BYTE_MAX
    return (-np.log1p(-opacity) / (mass_extinction_m2_kg * cell_size_m)).astype(np.float32)


def soot_quantisation_kg_m3(b: np.ndarray, mass_extinction_m2_kg: float, cell_size_m: float) -> np.ndarray:
    """Largest rounding error of decode_soot_kg_m3 for each byte (half a byte step)."""
    opacity = np.minimum(b.astype(np.float64), BYTE_MAX - 0.5) / BYTE_MAX
    return 0.5 / (BYTE_MAX * mass_extinction_m2_kg * cell_size_m * (1.0 - opacity))


def decode_hrrpuv_kw_m3(b: np.ndarray) -> np.ndarray:
    """HRRPUV (kW/m3) at the middle of each byte's bin; byte 0 is 0."""
    step = HRRPUV_MAX_SMV_KW_M3 / BYTE_MAX
    return np.minimum(np.where(b > 0, (b + 0.5) * step, 0.0), HRRPUV_MAX_SMV_KW_M3).astype(np.float32)


def decode_temperature_c(b: np.ndarray) -> np.ndarray:
    """Temperature (C) at the middle of each byte's bin; byte 0 is TEMP_MIN_SMV (20 C)."""
    step = (TEMP_MAX_SMV_C - TEMP_MIN_SMV_C) / BYTE_MAX
    decoded = np.where(b > 0, TEMP_MIN_SMV_C + (b + 0.5) * step, TEMP_MIN_SMV_C)
    return np.minimum(decoded, TEMP_MAX_SMV_C).astype(np.float32)
