"""Atomic file writes, for every file the kit produces: a temp file beside the target, fsync, os.replace;
and the lock under which parallel workers build a shared file once.

A crash or a kill mid-write leaves the previous file (or none) and no temp file: a reader never sees half a
checkpoint, record or figure.
"""
import fcntl
import os
import tempfile
from contextlib import contextmanager
from pathlib import Path


def atomic_write(path, write, binary: bool = True, keep_previous=None) -> Path:
    """Call `write(f)` on a temp file in `path`'s folder, then rename it over `path`. keep_previous: a path the
    old `path` is renamed to once the new file is fully written (a checkpoint keeps its predecessor)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        umask = os.umask(0)
        os.umask(umask)
        os.fchmod(fd, 0o666 & ~umask)   # mkstemp makes 0600; results should be as readable as any file
        with os.fdopen(fd, "wb") if binary else os.fdopen(fd, "w", encoding="utf-8") as f:
            write(f)
            f.flush()
            os.fsync(f.fileno())
        if keep_previous is not None and path.exists():
            os.replace(path, keep_previous)
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    return path


def atomic_write_text(path, text: str) -> Path:
    return atomic_write(path, lambda f: f.write(text), binary=False)


@contextmanager
def file_lock(path):
    """Hold an exclusive lock on `.<name>.lock` beside `path` while the block runs: of several workers that
    need one shared file (demos, an image tokenizer, a trained source run), one builds it and the others
    wait, then find it built. The OS drops the lock when its process dies, so a killed worker leaves none."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    with open(path.parent / f".{path.name}.lock", "w") as handle:
        fcntl.flock(handle, fcntl.LOCK_EX)
        try:
            yield
        finally:
            fcntl.flock(handle, fcntl.LOCK_UN)
