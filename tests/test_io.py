"""Atomic writes: whole files or nothing, the usual permissions, no temporary files left."""

import os
import stat

import pytest

from jugglelib.io import atomic_write_json, atomic_write_text


def test_new_files_get_the_mode_open_would_give(tmp_path):
    umask = os.umask(0o022)
    try:
        path = atomic_write_text(tmp_path / "a.txt", "x")
        assert stat.S_IMODE(path.stat().st_mode) == 0o644
    finally:
        os.umask(umask)


def test_replacing_keeps_the_existing_mode_and_content_is_whole(tmp_path):
    path = tmp_path / "b.json"
    path.write_text("{}")
    path.chmod(0o640)
    atomic_write_json(path, {"a": [1.0, 2.0]})
    assert stat.S_IMODE(path.stat().st_mode) == 0o640
    assert path.read_text() == '{\n  "a": [1.0, 2.0]\n}\n'
    assert sorted(p.name for p in tmp_path.iterdir()) == ["b.json"]


def test_refusing_to_overwrite_leaves_the_old_file(tmp_path):
    path = tmp_path / "c.txt"
    path.write_text("old")
    with pytest.raises(FileExistsError):
        atomic_write_text(path, "new", overwrite=False)
    assert path.read_text() == "old"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["c.txt"]


def test_a_failed_write_leaves_no_partial_file(tmp_path):
    class Boom:
        pass

    with pytest.raises(TypeError):
        atomic_write_json(tmp_path / "d.json", {"x": Boom()})
    assert list(tmp_path.iterdir()) == []


def test_an_explicit_mode_is_set_before_any_byte_is_written(tmp_path):
    path = atomic_write_text(tmp_path / "secret", "key", mode=0o600)
    assert stat.S_IMODE(path.stat().st_mode) == 0o600
    path = atomic_write_text(path, "key 2", mode=0o600)  # replacing keeps it secret too
    assert stat.S_IMODE(path.stat().st_mode) == 0o600
