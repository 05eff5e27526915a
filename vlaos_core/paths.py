"""Checks of the paths a command reads and writes, made before it does any work.

Each check raises `PathError` (a ValueError, so every command's `error: ...` line and exit code 2 report it)
naming the flag, the path and what was expected: a file where a folder is expected or the other way round, a
missing input, a location nothing can be written in. Writability is probed by creating and removing a temp
file in the nearest existing folder, because `os.access` says yes to root even where writes fail (/proc).
Nothing is left behind by a check, not even an empty folder.
"""
import os
import tempfile
from pathlib import Path


class PathError(ValueError):
    """A path that cannot serve as what a command needs; the message names the flag, the path and the need."""


def _existing_ancestor(path: Path) -> Path:
    folder = path
    while not folder.exists() and folder != folder.parent:
        folder = folder.parent
    return folder


def _why_unwritable(folder: Path) -> str | None:
    """None when a file can be created in the existing folder, else the reason."""
    try:
        fd, probe = tempfile.mkstemp(dir=folder, prefix=".vlaos-write-probe-")
    except OSError as error:
        return error.strerror or str(error)
    os.close(fd)
    os.unlink(probe)
    return None


def _check_writable(flag: str, path: Path, where: Path) -> None:
    """`path` (named in the message) will be written at `where`, a folder that exists or can be made."""
    folder = _existing_ancestor(where)
    if not folder.is_dir():
        raise PathError(f"{flag} {path}: {folder} is a file; expected a folder there")
    reason = _why_unwritable(folder)
    if reason:
        raise PathError(f"{flag} {path}: cannot write in {folder} ({reason}); expected a writable location")


def output_file(flag: str, path) -> Path:
    """A file the command will (re)write: not a folder, in a folder that exists or can be made, writable."""
    path = Path(path)
    if path.is_dir():
        raise PathError(f"{flag} {path} is a folder; expected a file path")
    _check_writable(flag, path, path.parent)
    return path


def output_dir(flag: str, path) -> Path:
    """A folder the command will write into: not a file, existing or creatable, writable."""
    path = Path(path)
    if path.exists() and not path.is_dir():
        raise PathError(f"{flag} {path} is a file; expected a folder")
    _check_writable(flag, path, path)
    return path


def input_file(flag: str, path) -> Path:
    """A file the command reads: it exists and is not a folder."""
    path = Path(path)
    if path.is_dir():
        raise PathError(f"{flag} {path} is a folder; expected a file")
    if not path.is_file():
        raise PathError(f"{flag} {path} does not exist; expected a file")
    return path


def relative_to(base, path) -> str:
    """`path` relative to `base` when it lies inside it, else as given: what a committed file (a record, a
    manifest) names, so that it names no machine's folders."""
    try:
        return str(Path(path).resolve().relative_to(Path(base).resolve()))
    except ValueError:
        return str(path)
