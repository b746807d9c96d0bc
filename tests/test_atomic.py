"""Atomic output files (hexdrake.atomic): renamed into place whole, with the user's file mode
(0666 less the umask, as open() gives), never mkstemp's 0600; a failed write leaves the old file."""

import os
import stat

import numpy as np
import pytest

from hexdrake.atomic import atomic_path, umask, user_file_mode, write_text
from hexdrake.mapping import ElevationMap, MapParams


@pytest.fixture
def mask_027():
    old = os.umask(0o027)
    yield 0o027
    os.umask(old)


def _mode(p) -> int:
    return stat.S_IMODE(os.stat(p).st_mode)


@pytest.mark.timeout(30)
def test_umask_is_read_without_changing_it(mask_027):
    assert umask() == 0o027 and user_file_mode() == 0o640
    assert os.umask(0o027) == 0o027  # unchanged by the reads


@pytest.mark.timeout(30)
def test_written_file_has_the_users_mode_and_no_temporary_is_left(tmp_path, mask_027):
    plain = tmp_path / "plain.txt"
    plain.write_text("x")  # what open() gives under this umask
    p = write_text(tmp_path / "a.txt", "hello\n")
    assert p.read_text() == "hello\n"
    assert _mode(p) == _mode(plain) == 0o640
    assert sorted(q.name for q in tmp_path.iterdir()) == ["a.txt", "plain.txt"]


@pytest.mark.timeout(30)
def test_a_failed_write_keeps_the_old_file(tmp_path):
    p = write_text(tmp_path / "a.txt", "old")
    with pytest.raises(RuntimeError), atomic_path(p) as tmp:
        tmp.write_text("half")
        raise RuntimeError("killed")
    assert p.read_text() == "old"
    assert [q.name for q in tmp_path.iterdir()] == ["a.txt"]


@pytest.mark.timeout(60)
def test_saved_map_gets_the_users_mode(tmp_path, mask_027):
    """The Meshcat "Save map" button calls ElevationMap.save: 0640 under umask 027, not 0600."""
    m = ElevationMap(MapParams(resolution=0.1))
    m.insert(np.array([[0.5, 0.5, 0.1], [0.6, 0.5, 0.1]]), np.array([0.0, 0.0, 1.0]))
    m.save(tmp_path / "m.hxmap")
    assert _mode(tmp_path / "m.hxmap") == 0o640
    assert [q.name for q in tmp_path.iterdir()] == ["m.hxmap"]
    assert ElevationMap.load(tmp_path / "m.hxmap").tile_count == m.tile_count
