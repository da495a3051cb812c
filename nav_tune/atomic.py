"""Atomic file output: a temporary file in the target's folder, renamed into place.

:func:`atomic_output` yields the open file; :func:`atomic_path` its name, for a library
that writes files by name (Rerun's file sink).

:func:`check_output_path` is the one check of an output path; :func:`atomic_output`
runs it when it opens the file, and the command line runs it for every output
option before any work starts, so that a typo in ``-o`` costs no time.
"""

from __future__ import annotations

import contextlib
import os
import tempfile
from collections.abc import Iterable, Iterator
from pathlib import Path
from typing import IO

from nav_tune.errors import NavTuneError


def _same_file(a: Path, b: Path) -> bool:
    """Whether ``a`` and ``b`` name one existing file (symbolic or hard links included)."""
    try:
        return os.path.samefile(a, b)
    except OSError:  # either is missing or unreadable: it cannot be the other
        return False


def check_output_path(path: Path, inputs: Iterable[Path] = ()) -> None:
    """Raise :class:`NavTuneError` unless ``path`` can be written as a new or replaced file.

    Refused: a folder that does not exist or is not a folder, a folder this
    process may not write into (``os.access``: for root that means only a
    read-only file system), a ``path`` that is itself a folder, and a ``path``
    that is the same file as one of ``inputs`` (replacing it would destroy the input).
    """
    folder = path.resolve().parent
    if not folder.exists():
        raise NavTuneError(f"cannot write {path}: folder {folder} does not exist")
    if not folder.is_dir():
        raise NavTuneError(f"cannot write {path}: {folder} is a file, not a folder")
    if path.is_dir():
        raise NavTuneError(f"cannot write {path}: it is a folder")
    if not os.access(folder, os.W_OK | os.X_OK):
        raise NavTuneError(f"cannot write {path}: folder {folder} is not writable")
    for source in inputs:
        if _same_file(path, source):
            raise NavTuneError(f"cannot write {path}: it is the input {source}")


def _temporary_beside(path: Path) -> tuple[int, Path]:
    """A new private file beside ``path`` (same folder, so the rename is atomic), given the
    mode a plain ``open()`` would have given it; returns its descriptor and path."""
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.resolve().parent)
    # mkstemp creates the file private (0600); give it the mode a plain open() would.
    umask = os.umask(0)
    os.umask(umask)
    os.chmod(tmp, 0o666 & ~umask)
    return fd, Path(tmp)


@contextlib.contextmanager
def _renamed_onto(tmp: Path, path: Path) -> Iterator[None]:
    """Rename ``tmp`` onto ``path`` when the block completes (the file closed by then);
    on any exception remove ``tmp`` and leave ``path`` untouched."""
    try:
        yield
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(FileNotFoundError):
            os.unlink(tmp)
        raise


@contextlib.contextmanager
def atomic_output(path: Path) -> Iterator[IO[bytes]]:
    """Yield a binary file that replaces ``path`` only when the block completes.

    On any exception the temporary file is removed and ``path`` is untouched,
    so a reader never sees a half-written output.
    """
    check_output_path(path)
    fd, tmp = _temporary_beside(path)
    with _renamed_onto(tmp, path), os.fdopen(fd, "wb") as f:
        yield f
        f.flush()
        os.fsync(f.fileno())


@contextlib.contextmanager
def atomic_path(path: Path) -> Iterator[Path]:
    """Yield the path of a temporary file beside ``path`` for a writer that opens files by
    name (a library's own sink); when the block completes the file is synced and renamed
    onto ``path``. On any exception it is removed and ``path`` is untouched, as with
    :func:`atomic_output`. The writer must have closed the file when the block ends.
    """
    check_output_path(path)
    fd, tmp = _temporary_beside(path)
    os.close(fd)
    with _renamed_onto(tmp, path):
        yield tmp
        with open(tmp, "rb") as f:
            os.fsync(f.fileno())


def _sync_folder(folder: Path) -> None:
    """Make a rename in ``folder`` durable (fsync of the directory; POSIX only)."""
    if os.name != "posix":
        return
    fd = os.open(folder, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


class GrowingOutput:
    """A file that stays readable however its writer dies: the output of a recording.

    :func:`atomic_output` publishes a file only when it is complete, so a process
    killed midway leaves nothing; a recording must instead keep what it has. So
    the file is written under a temporary name until its head is complete
    (:meth:`publish`), renamed into place once (an old file of that name is
    replaced then, never truncated before), and from then on only appended to:
    each :meth:`sync` makes everything written so far durable (fsync), and a
    reader of the file cut at any moment finds the head and every record written
    before the last sync (:mod:`nav_tune.mcapio` drops a cut-off last record).
    """

    def __init__(self, path: Path) -> None:
        check_output_path(path)
        self.path = path
        self._folder = path.resolve().parent
        fd, tmp = _temporary_beside(path)
        self._tmp: Path | None = tmp
        self.file: IO[bytes] = os.fdopen(fd, "wb")

    def sync(self) -> None:
        """Everything written so far reaches the disk (raises OSError, e.g. a full disk)."""
        self.file.flush()
        os.fsync(self.file.fileno())

    def publish(self) -> None:
        """Sync the head written so far and rename the file into place (once)."""
        if self._tmp is None:
            return
        self.sync()
        os.replace(self._tmp, self.path)
        self._tmp = None
        _sync_folder(self._folder)

    def close(self) -> None:
        """Close the file; one never published is removed (it held no complete head)."""
        with contextlib.suppress(OSError):  # a full disk fails the close's flush too
            self.file.close()
        if self._tmp is not None:
            with contextlib.suppress(FileNotFoundError):
                os.unlink(self._tmp)
