"""Reading CSV files as people make them, with errors that name the file and the line.

What spreadsheets and editors write and this reader accepts: a UTF-8 byte
order mark at the start, CRLF or LF line ends, quoted fields (a quoted field
may span several lines: every record is numbered by the line it starts on, so
the lines after it keep their true numbers), blank lines. What it refuses with
the line: bytes that are not UTF-8, a NUL byte, a field beyond the CSV
module's size limit, a stray quote.
"""

from __future__ import annotations

import csv
from collections.abc import Iterator
from pathlib import Path
from types import TracebackType
from typing import TextIO

from calibration.errors import InputError


def _utf8_problem(path: Path) -> tuple[str, int | None]:
    """Return where the file stops being UTF-8, as a problem and a line number."""
    try:
        data = path.read_bytes()
        data.decode("utf-8-sig")
    except UnicodeDecodeError as exc:
        bad = data[exc.start : exc.start + 1].hex()
        line = data.count(b"\n", 0, exc.start) + 1
        return f"not UTF-8 text: byte 0x{bad} at offset {exc.start}", line
    except OSError as exc:  # gone or unreadable since it was opened
        return f"cannot read: {exc.strerror}", None
    return "not UTF-8 text", None  # pragma: no cover - the decoder failed, whole file decodes


class CsvRecords:
    """The records of a CSV file as ``(line, fields)``; use as a context manager.

    ``line`` is the 1-based line on which the record starts. Every problem is
    raised as ``error(path, problem, line)``, a subclass of ``InputError``.
    """

    def __init__(self, path: str | Path, error: type[InputError]) -> None:
        self.path = Path(path)
        self.error = error
        self._handle: TextIO | None = None

    def __enter__(self) -> CsvRecords:
        try:
            # utf-8-sig drops the byte order mark that spreadsheets put first.
            self._handle = self.path.open(newline="", encoding="utf-8-sig")
        except OSError as exc:
            raise self.error(self.path, f"cannot read: {exc.strerror}") from exc
        return self

    def __exit__(
        self,
        kind: type[BaseException] | None,
        value: BaseException | None,
        traceback: TracebackType | None,
    ) -> None:
        if self._handle is not None:
            self._handle.close()
            self._handle = None

    def __iter__(self) -> Iterator[tuple[int, list[str]]]:
        if self._handle is None:
            raise RuntimeError("CsvRecords is read inside a 'with' block")
        reader = csv.reader(self._handle, strict=True)
        start = 1
        while True:
            try:
                fields = next(reader)
            except StopIteration:
                return
            except UnicodeDecodeError as exc:
                problem, line = _utf8_problem(self.path)
                raise self.error(self.path, problem, line) from exc
            except csv.Error as exc:
                raise self.error(self.path, f"not a valid CSV record: {exc}", start) from exc
            yield start, fields
            start = reader.line_num + 1
