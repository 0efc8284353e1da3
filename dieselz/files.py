"""Atomic output files: write to a temporary file beside the target, then rename.

A failed or interrupted run never leaves a truncated file behind, and a re-run replaces
the old file whole. A symbolic link is followed (the file it names is replaced, the link
stays). A target that is not a regular file (``/dev/null``, a FIFO) is written in place:
renaming onto it would replace the device or pipe with a file. So is a name of one of the
process's own descriptors (``/dev/stdout``, ``/dev/stderr``, ``/dev/fd/N``,
``/proc/self/fd/N``), appended to: it may be a file the shell opened (``>> log``), which must
not be replaced. A regular file anywhere else (``/dev/shm/x.csv`` too) is replaced whole.
"""

from __future__ import annotations

import contextlib
import io
import os
import re
import stat
import tempfile

__all__ = ["atomic_writer", "write_text", "write_bytes", "detach"]

_UMASK = os.umask(0)
os.umask(_UMASK)


# The names of the process's own file descriptors (Linux and the BSDs).
_DESCRIPTOR = re.compile(r"/dev/(stdout|stderr|fd/\d+)|/proc/(self|\d+)/fd/\d+")


@contextlib.contextmanager
def atomic_writer(path, mode="w", encoding="utf-8", newline=None):
    """Open a temporary file in ``path``'s directory; rename it onto ``path`` on success."""
    path = os.fspath(path)
    descriptor = _DESCRIPTOR.fullmatch(os.path.abspath(path)) is not None
    if descriptor or (os.path.exists(path) and not stat.S_ISREG(os.stat(path).st_mode)):
        kwargs = {} if "b" in mode else {"encoding": encoding, "newline": newline}
        with open(path, mode.replace("w", "a") if descriptor else mode, **kwargs) as fh:
            yield fh
        return
    path = os.path.realpath(path)
    directory = os.path.dirname(os.path.abspath(path))
    fd, tmp = tempfile.mkstemp(prefix="." + os.path.basename(path) + ".", suffix=".tmp", dir=directory)
    try:
        os.chmod(tmp, 0o666 & ~_UMASK)     # mkstemp makes 0600; outputs get the usual mode
        kwargs = {} if "b" in mode else {"encoding": encoding, "newline": newline}
        with os.fdopen(fd, mode, **kwargs) as fh:
            yield fh
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(OSError):
            os.unlink(tmp)
        raise


def detach(stream) -> None:
    """Point a closed pipe's descriptor (the reader went away: ``| head``) at /dev/null, so
    that a later write or the exit-time flush is silent."""
    try:
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, stream.fileno())
        os.close(devnull)
    except (OSError, ValueError, AttributeError, io.UnsupportedOperation):
        pass


def write_text(path, text: str) -> None:
    with atomic_writer(path, "w") as fh:
        fh.write(text)


def write_bytes(path, data: bytes) -> None:
    with atomic_writer(path, "wb") as fh:
        fh.write(data)
