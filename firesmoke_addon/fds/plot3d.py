"""FDS Plot3D files (`.q`): five node-centred quantities at one time.

Layout (Fortran records): int32 nx ny nz (node counts, IBAR+1 ...); four float32
(Plot3D's Mach, alpha, Reynolds number and time, which FDS writes as zeros); then one
record of nx*ny*nz*5 float32, i fastest, quantity slowest. The quantities and their
order are listed in the `.smv` PL3D block, and the dump time is in the file name
(`CHID_1_2p01.q` is t = 2.01 s; the `.smv` rounds it to 2.0).

Values at nodes inside obstructions are not gas values (soot density reads about
1.195 kg/m3 there, the gas density): the case layer masks them with the OBST list.
"""

from __future__ import annotations

import os

import numpy as np

from .errors import FdsFormatError
from .fortran import RecordFile


class Plot3DFile:
    """A lazily read Plot3D file; `quantity(q)` is a float32 [i, j, k] node array."""

    def __init__(self, path: str | os.PathLike, n_quantities: int, expected_nodes: tuple[int, int, int] | None = None):
        self.file = RecordFile(path)
        self.path = self.file.path
        payload, offset = self.file.record(0, "header node counts", 12)
        self.shape = tuple(int(v) for v in payload.view("<i4"))
        if min(self.shape) < 1:
            raise FdsFormatError(self.path, f"node counts {self.shape} must be positive", record="header node counts")
        if expected_nodes is not None and self.shape != tuple(expected_nodes):
            raise FdsFormatError(self.path, f"node counts {self.shape} disagree with the mesh in the .smv "
                                 f"({tuple(expected_nodes)})", record="header node counts")
        _, offset = self.file.record(offset, "header Mach/alpha/Re/time", 16)
        self.n_quantities = n_quantities
        n_values = int(np.prod(self.shape, dtype=np.int64)) * n_quantities
        if 4 * n_values > 2**31 - 1:
            raise FdsFormatError(self.path, f"node counts {self.shape} give a record larger than Fortran can write",
                                 record="header node counts")
        self.file.record(offset, "data", 4 * n_values)  # checks the markers; values are read per quantity
        self._values_offset = offset + 4
        self.file.release()

    def quantity(self, q: int) -> np.ndarray:
        if not 0 <= q < self.n_quantities:
            raise IndexError(f"{self.path}: quantity {q} outside 0..{self.n_quantities - 1}")
        nx, ny, nz = self.shape
        n = nx * ny * nz
        values = self.file.read_array(self._values_offset + 4 * q * n, n, "<f4", f"data quantity {q + 1}")
        return values.reshape(nz, ny, nx).transpose(2, 1, 0)
