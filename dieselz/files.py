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

__all__ = ["atomic_writer", "write_text", "write_bytes", "detach", "make_hidden_dir"]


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
    fd, tmp = _create_beside(directory, os.path.basename(path))
    try:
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


# tempfile.mkstemp's flags (O_EXCL: never an existing file or link), without importing
# tempfile, whose imports (shutil, random) are 6 ms of every process
_CREATE = (os.O_RDWR | os.O_CREAT | os.O_EXCL | getattr(os, "O_NOFOLLOW", 0) | getattr(os, "O_CLOEXEC", 0)
           | getattr(os, "O_BINARY", 0))


def _unused_name(directory, make, prefix, suffix=""):
    """``make(path)`` for a new random name ``directory/prefix XXXXXXXX suffix``, retried
    while the name exists (mkstemp's and mkdtemp's way): (its value, path)."""
    for _ in range(100):
        path = os.path.join(directory, f"{prefix}{os.urandom(4).hex()}{suffix}")   # mkstemp's 8
        try:
            return make(path), path
        except FileExistsError:
            continue
    raise FileExistsError(f"no unused temporary name {prefix}...{suffix} in {directory}")


def _create_beside(directory, name):
    """A new file ``directory/.name.XXXXXXXX.tmp``, created exclusively, with the usual mode
    of an output (0666 less the umask): (descriptor, path)."""
    return _unused_name(directory, lambda p: os.open(p, _CREATE, 0o666), f".{name}.", ".tmp")


def make_hidden_dir(directory, prefix=".dieselz-"):
    """A new private (0700) directory ``directory/prefix XXXXXXXX``, as tempfile.mkdtemp
    makes: its path."""
    return _unused_name(directory, lambda p: os.mkdir(p, 0o700), prefix)[1]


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
