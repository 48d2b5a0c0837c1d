"""The one exception type of the FDS reading layer."""

from __future__ import annotations

import os


class FdsFormatError(ValueError):
    """An FDS file is missing, truncated, corrupt or disagrees with its `.smv` index.

    The message names the file, the record or field, and what was expected, so an
    artist can tell which file of a case to regenerate.
    """

    def __init__(self, path: str | os.PathLike, what: str, *, record: str | None = None):
        self.path = os.fspath(path)
        self.record = record
        self.what = what
        where = f" ({record})" if record else ""
        super().__init__(f"{self.path}{where}: {what}")
