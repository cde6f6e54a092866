"""The project's one exception root and its specific kinds, and the one-line reasons for files
that cannot be read or written.

Every error a user can cause (a bad file, a bad option, a corrupt model) is a `QuadfdiError`
subclass whose message is a single line naming what is wrong; the CLI prints it and exits 2.
"""

from __future__ import annotations

import errno
import os
from pathlib import Path


def unreadable(path: object, exc: OSError, expected: str) -> str:
    """The one-line reason a file could not be read: missing, a folder where `expected` (e.g.
    "an MCAP file") was wanted, or the operating system's own word."""
    if isinstance(exc, FileNotFoundError):
        return f"{path}: no such file"
    if isinstance(exc, IsADirectoryError):
        return f"{path}: is a folder, not {expected}"
    return f"{path}: cannot read: {exc.strerror or exc}"


def unwritable(path: object, exc: OSError) -> str:
    """The one-line reason a file could not be created or written: its folder missing or not a
    folder, a folder in its place, or the operating system's own word."""
    parent = Path(os.fspath(path)).parent
    if exc.errno == errno.ELOOP:  # opened with O_NOFOLLOW
        return f"{path}: cannot write: is a symbolic link, which is not followed"
    if isinstance(exc, FileNotFoundError):
        return f"{path}: cannot write: no folder {parent}"
    if isinstance(exc, NotADirectoryError):
        return f"{path}: cannot write: {parent} is not a folder"
    if isinstance(exc, IsADirectoryError):
        return f"{path}: cannot write: is a folder, not a file"
    return f"{path}: cannot write: {exc.strerror or exc}"


class QuadfdiError(Exception):
    """Root of every error quadfdi raises on purpose."""


class OutputError(QuadfdiError):
    """An output file (tlog, events, MCAP, model folder) that cannot be created or written."""


def check_writable(path: str | Path) -> None:
    """Refuse (OutputError) a file that could not be created or overwritten, before anything is
    written anywhere: its folder missing or not a folder, a folder in its place, no permission. It
    leaves nothing behind, so that a run can check all its outputs first and, refused, leave no
    empty file; whether a new file can be made is tried (a nameless temporary file), since the
    permission bits do not tell for root or on a read-only file system."""
    path = Path(path)
    parent = path.parent
    if not parent.is_dir():
        exc: OSError = NotADirectoryError() if parent.exists() else FileNotFoundError()
        raise OutputError(unwritable(path, exc))
    if path.is_dir():
        raise OutputError(unwritable(path, IsADirectoryError()))
    if not path.exists():
        problem = cannot_create_in(parent)
    elif path.is_file():
        problem = _cannot_open_for_writing(path)
    else:  # a device or a pipe: opening it could block or have effects
        problem = None if os.access(path, os.W_OK) else PermissionError(errno.EACCES, "Permission denied")
    if problem is not None:
        raise OutputError(unwritable(path, problem))


def check_not_an_input(output: str | Path, *inputs: str | Path | None) -> None:
    """Refuse (OutputError) an output path that is one of the command's input files (the same file by
    another name too): writing it would destroy what is being read."""
    for given in inputs:
        if given is not None and _same_file(Path(output), Path(given)):
            raise OutputError(f"{output}: cannot write: it is the input file {given}")


def _same_file(a: Path, b: Path) -> bool:
    try:
        return os.path.samefile(a, b)
    except OSError:  # one of them does not exist (yet): the same path, or not the same file
        return a.resolve() == b.resolve()


def check_folder_writable(folder: str | Path) -> None:
    """Refuse (OutputError) an output folder that could not be created (with its missing parents) or
    written into, leaving nothing behind: the folder itself or its nearest existing ancestor must be a
    folder in which a file can be made."""
    folder = Path(folder)
    existing = next(p for p in (folder, *folder.absolute().parents) if p.exists())
    if not existing.is_dir():
        raise OutputError(f"{folder}: cannot write: {existing} is not a folder")
    problem = cannot_create_in(existing)
    if problem is not None:
        raise OutputError(f"{folder}: cannot write: {problem.strerror or problem}"
                          + (f" ({existing})" if existing != folder else ""))


def _cannot_open_for_writing(path: Path) -> OSError | None:
    """Why an existing regular file cannot be written (None: it can), found by opening it to append,
    which changes nothing in it."""
    try:
        os.close(os.open(path, os.O_WRONLY | os.O_APPEND))
    except OSError as exc:
        return exc
    return None


def cannot_create_in(folder: Path) -> OSError | None:
    """Why no file can be created in an existing folder (None: one can), found by making a temporary one."""
    import tempfile

    try:
        with tempfile.TemporaryFile(dir=folder):
            return None
    except OSError as exc:
        return exc
