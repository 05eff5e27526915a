"""The one atomic writer every product file goes through: readable permissions, no half files, no temp files."""
import os

import pytest

from vlaos_core.atomic import atomic_write, atomic_write_text


def test_writes_with_the_umask_permissions_and_replaces_the_old_file(tmp_path):
    path = atomic_write_text(tmp_path / "sub" / "a.txt", "one")
    umask = os.umask(0)
    os.umask(umask)
    assert path.read_text() == "one"
    assert path.stat().st_mode & 0o777 == 0o666 & ~umask   # not mkstemp's 0600
    atomic_write(path, lambda f: f.write(b"two"))
    assert path.read_bytes() == b"two"


def test_a_failing_write_keeps_the_old_file_and_leaves_no_temp_file(tmp_path):
    path = atomic_write_text(tmp_path / "a.txt", "old")

    def crash(f):
        f.write(b"half")
        raise RuntimeError("killed mid-write")

    with pytest.raises(RuntimeError, match="killed mid-write"):
        atomic_write(path, crash)
    assert path.read_text() == "old"
    assert [p.name for p in tmp_path.iterdir()] == ["a.txt"]
