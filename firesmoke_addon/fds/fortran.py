"""Fortran unformatted sequential records, read from a memory map.

FDS writes its slice, Plot3D and (FDS 6) Smoke3D files as little-endian Fortran
unformatted records: a 4-byte length, the payload, the same 4-byte length again.
Every length is checked against the file size *before* anything is allocated, so a
corrupt or hostile header produces an `FdsFormatError`, never a huge allocation.

Headers and record markers are read from the memory map; a frame's values are read with
`read_array` into an array of their own, so the file's pages never join the process's
memory (a frame of a 10^8-cell case would otherwise keep its 400 MB of mapped pages).
"""

from __future__ import annotations

import mmap
import os

import numpy as np

from .errors import FdsFormatError

MARKER = np.dtype("<i4")


class RecordFile:
    """A read-only memory map of one FDS binary file with checked record access."""

    def __init__(self, path: str | os.PathLike):
        self.path = os.fspath(path)
        try:
            self.size = os.path.getsize(self.path)
        except OSError as exc:
            raise FdsFormatError(self.path, f"cannot open: {exc.strerror or exc}") from None
        # np.memmap refuses empty files; an empty array keeps the checks uniform.
        self.data = (
            np.memmap(self.path, dtype=np.uint8, mode="r")
            if self.size
            else np.zeros(0, np.uint8)
        )

    def int32s(self, offset: int, count: int, what: str) -> np.ndarray:
        """`count` little-endian int32 at byte `offset`, or FdsFormatError if past the end."""
        end = offset + 4 * count
        if offset < 0 or end > self.size:
            raise FdsFormatError(
                self.path, f"file ends at byte {self.size}, expected {end - offset} more bytes at {offset}",
                record=what)
        return self.data[offset:end].view(MARKER)

    def release(self) -> None:
        """Drop the mapped pages that reading headers and markers touched from this process's
        memory (the kernel maps pages around each one touched: a case of many files would
        otherwise hold tens of MB of them). They stay in the page cache; a later access maps
        them again."""
        mapped = getattr(self.data, "_mmap", None)
        if mapped is not None and hasattr(mapped, "madvise") and hasattr(mmap, "MADV_DONTNEED"):
            try:
                mapped.madvise(mmap.MADV_DONTNEED)
            except OSError:
                pass

    def read_array(self, offset: int, count: int, dtype: str, what: str) -> np.ndarray:
        """`count` values of `dtype` at byte `offset`, read into a new writable array."""
        out = np.empty(count, np.dtype(dtype))
        if offset < 0 or offset + out.nbytes > self.size:
            raise FdsFormatError(self.path, f"file ends at byte {self.size}, expected {out.nbytes} bytes at {offset}",
                                 record=what)
        try:
            with open(self.path, "rb") as fh:
                fh.seek(offset)
                got = fh.readinto(memoryview(out).cast("B"))
        except OSError as exc:
            raise FdsFormatError(self.path, f"cannot read: {exc.strerror or exc}", record=what) from None
        if got != out.nbytes:
            raise FdsFormatError(self.path, f"read {got} of {out.nbytes} bytes at {offset} (the file shrank)",
                                 record=what)
        return out

    def record(self, offset: int, what: str, expected_length: int | None = None) -> tuple[np.ndarray, int]:
        """The payload bytes of the record starting at `offset`, and the offset after it."""
        (length,) = self.int32s(offset, 1, what + " start marker")
        if length < 0:
            raise FdsFormatError(self.path, f"negative record length {length} at byte {offset}", record=what)
        if expected_length is not None and length != expected_length:
            raise FdsFormatError(
                self.path, f"record length {length} at byte {offset}, expected {expected_length}", record=what)
        end = offset + 4 + length
        if end + 4 > self.size:
            raise FdsFormatError(
                self.path,
                f"record of {length} bytes at byte {offset} runs past the end of the file ({self.size} bytes)",
                record=what)
        (closing,) = self.int32s(end, 1, what + " end marker")
        if closing != length:
            raise FdsFormatError(
                self.path, f"end marker {closing} at byte {end} does not match start marker {length}", record=what)
        return self.data[offset + 4:end], end + 4


def fixed_string(payload: np.ndarray) -> str:
    """A Fortran CHARACTER record as a stripped Python string (FDS pads with blanks)."""
    return payload.tobytes().decode("latin-1").strip()


def checked_extent(path: str, values, record: str) -> tuple[int, int, int, int, int, int]:
    """Six index extents i1 i2 j1 j2 k1 k2 from a file header, or FdsFormatError."""
    extent = tuple(int(v) for v in values)
    i1, i2, j1, j2, k1, k2 = extent
    if min(extent) < 0 or i2 < i1 or j2 < j1 or k2 < k1:
        raise FdsFormatError(path, f"index extents {extent} are not i1<=i2, j1<=j2, k1<=k2, all >= 0", record=record)
    return extent
