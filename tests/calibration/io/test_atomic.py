"""The one atomic writer: all or nothing, links kept, non-files and inputs refused, no temp left."""

from __future__ import annotations

import errno
import os
from pathlib import Path

import pytest

from calibration.errors import InputError
from calibration.io import atomic
from calibration.io.atomic import OutputError, check_outputs, write_all, write_text


def listing(folder: Path) -> list[str]:
    return sorted(p.name for p in folder.iterdir())


def test_writes_text_bytes_and_chunks(tmp_path: Path) -> None:
    write_all(
        {
            tmp_path / "a.txt": "héllo\n",
            tmp_path / "b.png": b"\x89PNG\x00\xff",
            tmp_path / "c.csv": (f"{i}\n" for i in range(1000)),
        }
    )
    assert (tmp_path / "a.txt").read_text(encoding="utf-8") == "héllo\n"
    assert (tmp_path / "b.png").read_bytes() == b"\x89PNG\x00\xff"
    assert (tmp_path / "c.csv").read_text().splitlines() == [str(i) for i in range(1000)]
    assert listing(tmp_path) == ["a.txt", "b.png", "c.csv"]


def test_replacing_keeps_the_mode_of_the_existing_file(tmp_path: Path) -> None:
    path = tmp_path / "out.csv"
    path.write_text("old")
    path.chmod(0o640)
    write_text(path, "new")
    assert path.read_text() == "new"
    assert path.stat().st_mode & 0o777 == 0o640


def test_a_new_file_gets_the_usual_mode_not_a_private_temp_mode(tmp_path: Path) -> None:
    umask = os.umask(0o022)
    try:
        write_text(tmp_path / "new.csv", "x")
    finally:
        os.umask(umask)
    assert (tmp_path / "new.csv").stat().st_mode & 0o777 == 0o644


def test_failure_of_the_second_output_leaves_the_first_untouched(tmp_path: Path) -> None:
    """The generator of the second output fails half way: nothing changes, no temp stays."""
    first, second = tmp_path / "model.urdf", tmp_path / "offsets.json"
    first.write_text("old urdf")

    def failing():
        yield "partial"
        raise InputError("generator", "failed half way")

    with pytest.raises(InputError, match="failed half way"):
        write_all({first: "new urdf", second: failing()})
    assert first.read_text() == "old urdf"
    assert listing(tmp_path) == ["model.urdf"]


def test_interrupt_while_writing_leaves_nothing(tmp_path: Path) -> None:
    def interrupted():
        yield "rows\n"
        raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        write_text(tmp_path / "out.csv", interrupted())
    assert listing(tmp_path) == []


def test_second_output_refused_before_anything_is_written(tmp_path: Path) -> None:
    (tmp_path / "folder").mkdir()
    with pytest.raises(OutputError) as info:
        write_all({tmp_path / "model.urdf": "x", tmp_path / "folder": "y"})
    assert info.value.source == str(tmp_path / "folder")
    assert "is a folder" in info.value.problem
    assert listing(tmp_path) == ["folder"]


def test_writing_through_a_symlink_writes_its_target_and_keeps_the_link(tmp_path: Path) -> None:
    (tmp_path / "real").mkdir()
    target = tmp_path / "real" / "offsets.json"
    target.write_text("old")
    link = tmp_path / "current.json"
    link.symlink_to(target)
    write_text(link, "new")
    assert link.is_symlink()
    assert link.resolve() == target.resolve()
    assert target.read_text() == "new"
    assert listing(tmp_path / "real") == ["offsets.json"]
    assert listing(tmp_path) == ["current.json", "real"]


def test_dangling_symlink_creates_its_target(tmp_path: Path) -> None:
    link = tmp_path / "out.csv"
    link.symlink_to(tmp_path / "data.csv")
    write_text(link, "rows")
    assert link.is_symlink()
    assert (tmp_path / "data.csv").read_text() == "rows"


def test_symlink_loop_is_refused(tmp_path: Path) -> None:
    a, b = tmp_path / "a", tmp_path / "b"
    a.symlink_to(b)
    b.symlink_to(a)
    with pytest.raises(OutputError, match="loops"):
        write_text(a, "x")
    assert a.is_symlink() and b.is_symlink()


@pytest.mark.parametrize("kind", ["folder", "fifo", "device", "link to a folder"])
def test_non_files_are_refused_never_replaced(tmp_path: Path, kind: str) -> None:
    path = tmp_path / "out"
    if kind == "folder":
        path.mkdir()
        expected = "is a folder"
    elif kind == "fifo":
        os.mkfifo(path)
        expected = "is a FIFO"
    elif kind == "device":
        path = Path("/dev/null")
        expected = "is a device"
    else:
        (tmp_path / "dir").mkdir()
        path.symlink_to(tmp_path / "dir")
        expected = "is a folder"
    before = path.lstat()
    with pytest.raises(OutputError) as info:
        write_text(path, "x")
    assert expected in info.value.problem
    assert info.value.source == str(path)
    after = path.lstat()
    assert (after.st_ino, after.st_mode) == (before.st_ino, before.st_mode)
    if kind != "device":
        assert not [p for p in tmp_path.rglob("*") if p.name.endswith(".tmp")]


def test_missing_folder_is_named(tmp_path: Path) -> None:
    with pytest.raises(OutputError) as info:
        write_text(tmp_path / "no" / "such" / "out.csv", "x")
    assert f"the folder {tmp_path / 'no' / 'such'} does not exist" in info.value.problem
    (tmp_path / "file.csv").write_text("x")
    with pytest.raises(OutputError) as info:
        write_text(tmp_path / "file.csv" / "out.csv", "x")
    assert f"the folder {tmp_path / 'file.csv'} is not a folder" in info.value.problem


def test_an_output_that_is_an_input_is_refused(tmp_path: Path) -> None:
    samples = tmp_path / "samples.csv"
    samples.write_text("data")
    (tmp_path / "sub").mkdir()
    hard = tmp_path / "sub" / "hard.csv"
    os.link(samples, hard)
    link = tmp_path / "link.csv"
    link.symlink_to(samples)
    other_spelling = tmp_path / "sub" / ".." / "samples.csv"
    for output in (samples, hard, link, other_spelling):
        with pytest.raises(OutputError) as info:
            write_text(output, "x", inputs=[tmp_path / "cell.toml", None, samples])
        assert "is also an input" in info.value.problem
        assert info.value.source == str(output)
    assert samples.read_text() == "data"


def test_two_outputs_that_are_one_file_are_refused(tmp_path: Path) -> None:
    (tmp_path / "sub").mkdir()
    with pytest.raises(OutputError, match="same file as the other output"):
        write_all({tmp_path / "x.json": "a", tmp_path / "sub" / ".." / "x.json": "b"})
    assert listing(tmp_path) == ["sub"]


def test_check_outputs_returns_the_files_to_replace(tmp_path: Path) -> None:
    target = tmp_path / "t.csv"
    link = tmp_path / "l.csv"
    link.symlink_to(target)
    assert check_outputs([link, tmp_path / "n.csv"]) == [
        target.resolve(),
        (tmp_path / "n.csv").resolve(),
    ]


def test_full_disk_names_the_path_and_leaves_no_temp(tmp_path: Path, monkeypatch) -> None:
    """A full disk (ENOSPC) half way through the second output.

    A fake, because no real file system can be filled on demand here: ``os.write``
    writes the first call's data, then fails as a full disk does. Everything
    else (files, temporary names, renames, clean-up) is real.
    """
    first, second = tmp_path / "a.urdf", tmp_path / "b.json"
    first.write_text("old")
    real_write = os.write
    calls = []

    def disk_fills(fd: int, data) -> int:
        calls.append(len(data))
        if len(calls) == 1:
            return real_write(fd, data)
        raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))

    monkeypatch.setattr(atomic.os, "write", disk_fills)
    with pytest.raises(OutputError) as info:
        write_all({first: "new", second: "json"})
    monkeypatch.undo()
    assert isinstance(info.value, InputError)
    assert info.value.source == str(second)
    assert "No space left on device" in info.value.problem
    assert "the disk is full" in info.value.problem
    assert first.read_text() == "old"
    assert listing(tmp_path) == ["a.urdf"]


def test_unwritable_folder_names_the_path(tmp_path: Path, monkeypatch) -> None:
    """A folder the user may not write into.

    As root (the test container) a mode of 0o500 does not stop a write, so
    when running as root the permission error is injected at ``os.open``; as
    another user the real read-only folder is used.
    """
    folder = tmp_path / "ro"
    folder.mkdir()
    folder.chmod(0o500)
    if os.geteuid() == 0:

        def denied(*args, **kwargs):
            raise PermissionError(errno.EACCES, os.strerror(errno.EACCES))

        monkeypatch.setattr(atomic.os, "open", denied)
    try:
        with pytest.raises(OutputError) as info:
            write_text(folder / "out.csv", "x")
    finally:
        monkeypatch.undo()
        folder.chmod(0o700)
    assert info.value.source == str(folder / "out.csv")
    assert "Permission denied" in info.value.problem
    assert "not writable" in info.value.problem
    assert listing(folder) == []
