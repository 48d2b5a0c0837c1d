"""Writing outputs safely when the names come from an untrusted case.

FDS cases travel, and a `.smv` is text anyone can edit: its CHID becomes file names, so a
CHID of `../../name` or `/abs/path` must not steer a write outside the folder the user
chose. Every file firesmoke writes goes through `atomic_output`:

- the name is a plain file name (`safe_name`: no separators, no leading dot, no control
  characters), joined to the output folder, and the result must lie inside that folder;
- an existing file there is kept unless the caller passes `overwrite=True`, and a symlink
  there is never written through (the rename replaces a link, it does not follow it, and
  with `overwrite=False` a link is refused like any other existing name);
- the data go to a unique temporary file in the same folder (created with O_EXCL, so no
  planted file or link is reused, and concurrent writers never share one), which is
  flushed, synced and renamed onto the final name only when complete: a killed process
  leaves no partial file under a final name, and the temporary file is removed on any error.
"""

from __future__ import annotations

import contextlib
import os
import re
import tempfile
import unicodedata


class OutputError(OSError):
    """An output that cannot or must not be written; the message names the file and why."""


_UNSAFE = re.compile(r"[^A-Za-z0-9._+-]+")


def safe_name(text: str, fallback: str = "case", max_length: int = 120) -> str:
    """`text` as a plain file name: letters, digits and . _ + - (others become _), no
    leading dot or dash, at most `max_length` characters; `fallback` if nothing is left."""
    text = unicodedata.normalize("NFKD", str(text)).encode("ascii", "ignore").decode("ascii")
    name = _UNSAFE.sub("_", text).strip("._-")[:max_length].strip("._-")
    return name or fallback


def output_folder(folder: str) -> str:
    """The absolute output folder, made if missing; a clear error if it cannot be."""
    if not folder or not str(folder).strip():
        raise OutputError("the output folder is empty: name a folder to write into")
    folder = os.path.abspath(folder)
    if os.path.exists(folder) and not os.path.isdir(folder):
        raise OutputError(f"{folder}: exists and is not a folder")
    try:
        os.makedirs(folder, exist_ok=True)
    except OSError as exc:
        raise OutputError(f"{folder}: cannot create the output folder ({exc.strerror or exc})") from None
    if not os.access(folder, os.W_OK | os.X_OK):
        raise OutputError(f"{folder}: the output folder is not writable")
    return folder


def output_path(folder: str, name: str, overwrite: bool = False) -> str:
    """The final path of `name` (already a safe name) in `folder`, checked: inside the folder,
    and not an existing file (or link) unless `overwrite`."""
    if name != os.path.basename(name) or name in ("", ".", ".."):
        raise OutputError(f"{name!r} is not a plain file name")
    folder = os.path.realpath(folder)
    path = os.path.join(folder, name)
    if os.path.dirname(path) != folder:
        raise OutputError(f"{path}: outside the output folder {folder}")
    if os.path.lexists(path):
        if not overwrite:
            raise OutputError(f"{path}: exists; it is kept (ask to overwrite to replace it)")
        if os.path.isdir(path) and not os.path.islink(path):
            raise OutputError(f"{path}: is a folder, not a file")
    return path


def _umask() -> int:
    """The process's umask, read without changing it (Linux), else the usual 022."""
    with contextlib.suppress(OSError, ValueError), open("/proc/self/status", encoding="ascii") as fh:
        for line in fh:
            if line.startswith("Umask:"):
                return int(line.split()[1], 8)
    return 0o022


@contextlib.contextmanager
def atomic_output(folder: str, name: str, overwrite: bool = False):
    """Yield a unique temporary path beside the final one; when the block ends without an
    error, rename it onto `folder/name` (checked as `output_path`) and return; on an error,
    remove it. The block writes the temporary path (by name: OpenVDB and Blender write
    files, not file objects)."""
    final = output_path(folder, name, overwrite)
    fd, temporary = tempfile.mkstemp(prefix=f".{name}.", suffix=".part", dir=os.path.dirname(final))
    os.close(fd)
    try:
        yield temporary
        with open(temporary, "rb+") as fh:
            os.fsync(fh.fileno())
        # mkstemp makes the file private (0600); the output gets a new file's usual mode,
        # so the renders and caches on shared storage can be read by others.
        os.chmod(temporary, 0o666 & ~_umask())
        # Checked again: another process may have made the name meanwhile.
        output_path(folder, name, overwrite)
        os.replace(temporary, final)
    except BaseException:
        with contextlib.suppress(OSError):
            os.remove(temporary)
        raise


def write_text(folder: str, name: str, text: str, overwrite: bool = False) -> str:
    """A text file (UTF-8) written atomically as `atomic_output`; returns its path."""
    with atomic_output(folder, name, overwrite) as temporary, open(temporary, "w", encoding="utf-8") as fh:
        fh.write(text)
    return os.path.join(os.path.realpath(folder), name)
