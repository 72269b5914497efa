import os

import pytest

from grainfall.files import interrupted_copies, replace_folder, write_atomic


def test_write_atomic_replaces_the_whole_file(tmp_path):
    path = tmp_path / "a.txt"
    path.write_text("old")
    write_atomic(path, "new")
    assert path.read_text() == "new" and os.listdir(tmp_path) == ["a.txt"]


def test_a_failed_write_keeps_the_old_file_and_leaves_no_partial(tmp_path, monkeypatch):
    path = tmp_path / "a.bin"
    path.write_bytes(b"saved")

    def broken_replace(src, dst):
        raise OSError("disk full")

    monkeypatch.setattr(os, "replace", broken_replace)
    with pytest.raises(OSError, match="disk full"):
        write_atomic(path, b"half")
    assert path.read_bytes() == b"saved" and os.listdir(tmp_path) == ["a.bin"]


@pytest.fixture
def umask():
    """Set the process's umask for a test, and put it back."""
    before = os.umask(0o022)
    yield lambda mask: os.umask(mask)
    os.umask(before)


def test_new_files_get_the_mode_the_umask_asks_for_and_old_ones_keep_theirs(tmp_path, umask):
    umask(0o022)
    write_atomic(tmp_path / "shared.txt", "for everyone to read")
    assert (tmp_path / "shared.txt").stat().st_mode & 0o777 == 0o644
    umask(0o077)
    write_atomic(tmp_path / "private.txt", "for me")
    assert (tmp_path / "private.txt").stat().st_mode & 0o777 == 0o600
    (tmp_path / "shared.txt").chmod(0o664)
    write_atomic(tmp_path / "shared.txt", "again")
    assert (tmp_path / "shared.txt").stat().st_mode & 0o777 == 0o664


def test_a_folder_is_replaced_in_one_step(tmp_path, monkeypatch):
    target, build = tmp_path / "site", tmp_path / ".site.new-1"
    target.mkdir()
    (target / "old.txt").write_text("old")
    build.mkdir()
    (build / "new.txt").write_text("new")

    def no_two_step_rename(src, dst):
        raise AssertionError("replaced in two renames, with a moment where no site exists")

    monkeypatch.setattr(os, "replace", no_two_step_rename)
    replace_folder(target, build, tmp_path / ".site.old-1")
    assert os.listdir(target) == ["new.txt"] and sorted(os.listdir(tmp_path)) == ["site"]


def test_copies_left_by_an_interrupted_replacement_are_found(tmp_path):
    (tmp_path / ".run.zarr.old-41").mkdir()
    (tmp_path / ".run.zarr.new-41").mkdir()
    (tmp_path / ".other.zarr.old-41").mkdir()
    found = interrupted_copies(tmp_path / "run.zarr")
    assert [p.name for p in found] == [".run.zarr.new-41", ".run.zarr.old-41"]
