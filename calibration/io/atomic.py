"""Output files written all or nothing: temporary files beside the targets, then renames.

Every file zerocal writes (samples, planned poses, exports, the study's table)
goes through :func:`write_all`. The rules:

- The outputs of one command are all or nothing: every temporary file is
  written first, and only when all are complete does each replace its target.
  On any failure (a full disk, an error while generating the content, Ctrl-C)
  every temporary file is removed and no existing file has changed.
- Writing through a symbolic link writes the file it points to; the link stays.
- A folder, FIFO, device or socket given as the output is refused, never
  replaced (``-o /dev/null`` as root would otherwise replace the device node).
- An output that is one of the command's inputs is refused: the same file by
  device and inode, so a hard link or another spelling of the path counts.
- A missing or unwritable folder, a full disk: :class:`OutputError` naming the
  path; no temporary file is left behind.

Content is text (written as UTF-8), bytes (a PNG figure), or an iterable of
text chunks, so that a million-row CSV is written as it is generated and never
held in memory whole.
"""

from __future__ import annotations

import errno
import os
import secrets
import stat
from collections.abc import Iterable, Mapping
from pathlib import Path
from typing import TypeVar

from calibration.errors import InputError

Content = str | bytes | Iterable[str]
PathLike = str | os.PathLike[str]
AnyPath = TypeVar("AnyPath", str, Path, os.PathLike[str])


class OutputError(InputError):
    """An output file cannot be written where the user asked; names the path and why."""


def _kind(mode: int) -> str | None:
    """Return what a non-regular file is, in words, or None for a regular file."""
    if stat.S_ISREG(mode):
        return None
    if stat.S_ISDIR(mode):
        return "a folder"
    if stat.S_ISFIFO(mode):
        return "a FIFO (named pipe)"
    if stat.S_ISCHR(mode) or stat.S_ISBLK(mode):
        return "a device"
    if stat.S_ISSOCK(mode):
        return "a socket"
    return "not a regular file"


def _target(path: Path) -> Path:
    """Return the file that writing ``path`` must replace (a link's target), checked."""
    real = Path(os.path.realpath(path))
    if real.is_symlink():  # realpath gives up on a loop and returns a link
        raise OutputError(path, "is a symbolic link that loops; give a file name")
    try:
        mode = os.stat(real).st_mode
    except (FileNotFoundError, NotADirectoryError):
        if not real.parent.is_dir():
            problem = "is not a folder" if real.parent.exists() else "does not exist"
            raise OutputError(path, f"the folder {real.parent} {problem}") from None
        return real
    except OSError as exc:
        raise OutputError(path, f"cannot write: {exc.strerror}") from exc
    kind = _kind(mode)
    if kind is not None:
        raise OutputError(path, f"is {kind}, not a file; it is not replaced (give a file name)")
    return real


def _same_file(a: Path, b: Path) -> bool:
    try:
        return os.path.samefile(a, b)
    except OSError:  # one of them does not exist (yet): compare where they lead
        return os.path.realpath(a) == os.path.realpath(b)


def check_outputs(
    paths: Iterable[PathLike], *, inputs: Iterable[PathLike | None] = ()
) -> list[Path]:
    """Return the files to replace for ``paths`` (symbolic links followed), after the checks.

    Call it before long work (probing, a big synthesis) so that a bad ``-o``
    fails at once; :func:`write_all` checks again when it writes.

    Raises
    ------
    OutputError
        When an output is a folder, FIFO, device or socket, lies in a missing
        folder, is one of ``inputs``, or two outputs are the same file.
    """
    given = [Path(p) for p in paths]
    sources = [Path(p) for p in inputs if p is not None]
    targets: list[Path] = []
    for path in given:
        target = _target(path)
        for source in sources:
            if _same_file(target, source):
                raise OutputError(
                    path, f"is also an input ({source}); write the output to another file"
                )
        for earlier, done in zip(given, targets, strict=False):
            if _same_file(target, done):
                raise OutputError(path, f"is the same file as the other output {earlier}")
        targets.append(target)
    return targets


def _problem(exc: OSError) -> str:
    """Return an OS error in words, with the likely cause for the common ones."""
    reason = exc.strerror or str(exc)
    if exc.errno == errno.ENOSPC:
        return f"cannot write: {reason} (the disk is full)"
    if exc.errno in (errno.EACCES, errno.EPERM, errno.EROFS):
        return f"cannot write: {reason} (the folder is not writable)"
    return f"cannot write: {reason}"


def _write_fd(fd: int, data: bytes) -> None:
    """Write all of ``data`` to ``fd``: ``os.write`` may write less than asked."""
    view = memoryview(data)
    while view:
        written = os.write(fd, view)
        view = view[written:]


def _write_temp(target: Path, content: Content, temps: list[Path]) -> Path:
    """Write ``content`` to a new temporary file beside ``target``; return its path.

    The temporary path is appended to ``temps`` before anything is written, so
    the caller can always remove it.
    """
    tmp = target.with_name(f".{target.name}.{os.getpid()}.{secrets.token_hex(4)}.tmp")
    # 0o666 less the umask, as any new file; an existing target keeps its mode.
    fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_EXCL | os.O_CLOEXEC, 0o666)
    temps.append(tmp)
    try:
        if target.exists():
            os.chmod(fd, stat.S_IMODE(os.stat(target).st_mode))
        if isinstance(content, bytes):
            _write_fd(fd, content)
        else:
            for chunk in [content] if isinstance(content, str) else content:
                _write_fd(fd, chunk.encode("utf-8"))
        os.fsync(fd)  # the data is on disk before the rename makes it the file
    finally:
        os.close(fd)
    return tmp


def _remove(temps: list[Path]) -> None:
    for tmp in temps:
        try:
            tmp.unlink(missing_ok=True)
        except OSError:  # pragma: no cover - the folder vanished; nothing left to clean
            continue


def write_all(
    outputs: Mapping[AnyPath, Content], *, inputs: Iterable[PathLike | None] = ()
) -> None:
    """Write every ``path: content`` of ``outputs``, all or none.

    Parameters
    ----------
    outputs : mapping of path to str or iterable of str
        The files to write and their text (UTF-8), bytes, or text chunks
        (consumed once, as they are written).
    inputs : iterable of paths (None entries are skipped)
        The command's input files, which no output may replace.

    Raises
    ------
    OutputError
        Naming the path: refused by :func:`check_outputs`, or the disk is full,
        the folder is not writable. No temporary file is left and no existing
        file has changed.
    """
    paths = [Path(p) for p in outputs]
    targets = check_outputs(paths, inputs=inputs)
    temps: list[Path] = []
    writing = paths[0] if paths else Path()  # the output whose temporary file is being written
    try:
        for path, target, content in zip(paths, targets, outputs.values(), strict=True):
            writing = path
            _write_temp(target, content, temps)
    except OSError as exc:
        _remove(temps)
        raise OutputError(writing, _problem(exc)) from exc
    except BaseException:
        # The content's generator failed or the user interrupted: no output at all.
        _remove(temps)
        raise
    # Every temporary file is complete: rename each onto its target. A rename
    # within one folder does not fail for the reasons a write does (space,
    # permission); if one still does (a race), say which outputs were replaced.
    for k, (path, target) in enumerate(zip(paths, targets, strict=True)):
        try:
            os.replace(temps[k], target)
        except OSError as exc:
            _remove(temps[k:])
            done = ", ".join(str(p) for p in paths[:k])
            note = f"; already replaced: {done}" if done else ""
            raise OutputError(path, _problem(exc) + note) from exc


def write_text(path: PathLike, content: Content, *, inputs: Iterable[PathLike | None] = ()) -> None:
    """Write ``content`` (text or its chunks) to ``path`` atomically; see :func:`write_all`."""
    write_all({Path(path): content}, inputs=inputs)
