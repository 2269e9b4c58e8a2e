"""Contact samples and planned poses: read from and written to CSV.

Contact samples (ARCHITECTURE.md): ``plane,q1,...,q6`` (joint readings as
reported [rad]); optionally ``fx,fy,fz,tx,ty,tz`` (wrist wrench at contact
[N, N m]) and ``t`` (ISO 8601 time). Unknown columns are an error, never
silently dropped.

Planned poses (``zerocal plan``) are nominal joint configurations to drive to,
not contacts. Their file starts with the line :data:`POSES_MARKER`, then the
header ``plane,q1_nominal,...,q6_nominal``; the samples loader refuses it (by
either), so a plan cannot be solved as if it had been measured.

Both are read by :class:`~calibration.io.csv_records.CsvRecords` (byte order
mark, quoted fields spanning lines) into flat arrays, row by row, so a
million-row file costs tens of megabytes. Writers take the samples whole or as
an iterable of chunks and write through :mod:`calibration.io.atomic`.
"""

from __future__ import annotations

import math
from array import array
from collections import Counter
from collections.abc import Iterable, Iterator
from dataclasses import dataclass
from datetime import UTC, datetime
from pathlib import Path

import numpy as np

from calibration.errors import InputError, SamplesError
from calibration.io.atomic import PathLike, write_text
from calibration.io.csv_records import CsvRecords
from calibration.io.setup import CellSetup, plate_name

JOINT_COLUMNS = ("q1", "q2", "q3", "q4", "q5", "q6")
WRENCH_COLUMNS = ("fx", "fy", "fz", "tx", "ty", "tz")
SAMPLES_COLUMNS = ("plane", *JOINT_COLUMNS, *WRENCH_COLUMNS, "t")
# A planned pose is a nominal (model) angle, not a reading: its own column names,
# so a plan cannot pass for contacts even when its marker line is lost.
NOMINAL_COLUMNS = tuple(f"{c}_nominal" for c in JOINT_COLUMNS)
POSES_COLUMNS = ("plane", *NOMINAL_COLUMNS)
# Records end in CRLF, as RFC 4180 and the csv module write them (and as
# zerocal always wrote them); the reader takes either.
LINE_END = "\r\n"
POSES_MARKER = "# zerocal planned poses: nominal joint configurations to drive to, not contacts"


class PosesError(InputError):
    """A planned-poses file (from ``zerocal plan``) is invalid or does not fit the setup."""


@dataclass(frozen=True, eq=False)
class ContactSamples:
    """Recorded contacts.

    Attributes
    ----------
    plate_index : ndarray, shape (n_contacts,), int
        Index into ``CellSetup.plates`` of the plate each contact touched.
    q_read : ndarray, shape (n_contacts, 6)
        Joint readings as reported by the controller [rad].
    wrench : ndarray, shape (n_contacts, 6), or None
        Wrist force [N] and torque [N m] at contact, flange frame.
    times : tuple of datetime, or None
        UTC time of each contact.
    """

    plate_index: np.ndarray
    q_read: np.ndarray
    wrench: np.ndarray | None = None
    times: tuple[datetime, ...] | None = None

    def __post_init__(self) -> None:
        n = len(self.plate_index)
        if self.q_read.shape != (n, 6):
            raise ValueError(f"q_read must have shape ({n}, 6), got {self.q_read.shape}")
        if self.wrench is not None and self.wrench.shape != (n, 6):
            raise ValueError(f"wrench must have shape ({n}, 6), got {self.wrench.shape}")
        if self.times is not None and len(self.times) != n:
            raise ValueError(f"times must have {n} entries, got {len(self.times)}")

    def __len__(self) -> int:
        return len(self.plate_index)

    def subset(self, rows: np.ndarray) -> ContactSamples:
        """Return the samples at ``rows`` (indices or a boolean mask), in that order."""
        rows = np.asarray(rows)
        if rows.dtype == bool:
            rows = np.flatnonzero(rows)
        return ContactSamples(
            plate_index=self.plate_index[rows],
            q_read=self.q_read[rows],
            wrench=None if self.wrench is None else self.wrench[rows],
            times=None if self.times is None else tuple(self.times[i] for i in rows),
        )


# ---------------------------------------------------------------------------
# Reading.


def _parse_time(text: str, path: Path, line: int) -> datetime:
    try:
        stamp = datetime.fromisoformat(text.replace("Z", "+00:00"))
    except ValueError as exc:
        raise SamplesError(path, f"t={text!r} is not an ISO 8601 time", line) from exc
    if stamp.tzinfo is None:
        raise SamplesError(path, f"t={text!r} has no time zone (give Z or +00:00)", line)
    try:
        return stamp.astimezone(UTC)
    except OverflowError as exc:  # 0001-01-01T00:00+01:00 lies before year 1 in UTC
        raise SamplesError(path, f"t={text!r} is out of range", line) from exc


def _number(text: str, column: str, path: Path, line: int, error: type[InputError]) -> float:
    try:
        value = float(text)
    except ValueError as exc:
        raise error(path, f"{column}={text.strip()!r} is not a number", line) from exc
    if not math.isfinite(value):
        raise error(path, f"{column} is {text.strip()} (must be finite)", line)
    return value


def _header(
    fields: list[str],
    allowed: tuple[str, ...],
    path: Path,
    line: int,
    error: type[InputError],
    joints: tuple[str, ...] = JOINT_COLUMNS,
) -> dict[str, int]:
    """Return the column index of each header name, after checking the header."""
    header = [h.strip() for h in fields]
    if len(header) == 1 and ";" in header[0]:
        raise error(
            path, "the fields are separated by ';' (a spreadsheet setting): save with commas", line
        )
    unknown = [h for h in header if h not in allowed]
    if unknown:
        raise error(path, f"unknown column {unknown[0]!r}", line)
    missing = [h for h in ("plane", *joints) if h not in header]
    if missing:
        raise error(path, f"missing column {missing[0]!r}", line)
    twice = sorted(h for h, count in Counter(header).items() if count > 1)
    if twice:
        raise error(path, f"column {twice[0]!r} appears twice in the header", line)
    wrench = [h for h in WRENCH_COLUMNS if h in header]
    if wrench and len(wrench) != 6:
        raise error(path, "give all six of fx,fy,fz,tx,ty,tz or none of them", line)
    return {h: i for i, h in enumerate(header)}


@dataclass(frozen=True, eq=False)
class _Table:
    """Rows read from a contacts or poses file, before they become samples."""

    plate_index: np.ndarray  # (n,) int
    q: np.ndarray  # (n, 6) [rad]
    wrench: np.ndarray | None  # (n, 6)
    times: tuple[datetime, ...] | None


def _read_rows(
    records: Iterator[tuple[int, list[str]]],
    col: dict[str, int],
    setup: CellSetup,
    path: Path,
    error: type[InputError],
    what: str,
) -> _Table:
    """Parse the data rows of a samples or poses file and check them against ``setup``."""
    indices = setup.plate_indices
    plate, lines = array("q"), array("q")
    q, wrench = array("d"), array("d")
    times: list[datetime] = []
    has_wrench, has_time = "fx" in col, "t" in col
    width = len(col)
    joint_names = JOINT_COLUMNS if JOINT_COLUMNS[0] in col else NOMINAL_COLUMNS
    joint_cols = [col[c] for c in joint_names]
    wrench_cols = [col[c] for c in WRENCH_COLUMNS] if has_wrench else []
    for line, row in records:
        if not row or all(not field.strip() for field in row):
            continue
        if len(row) != width:
            raise error(path, f"{len(row)} fields, the header has {width}", line)
        name = plate_name(row[col["plane"]])
        if name not in indices:
            shown = ", ".join(setup.plate_names[:10]) + (", ..." if len(indices) > 10 else "")
            raise error(path, f"unknown plane {name!r} (setup has {shown})", line)
        plate.append(indices[name])
        lines.append(line)
        q.extend(
            _number(row[i], joint_names[k], path, line, error) for k, i in enumerate(joint_cols)
        )
        if has_wrench:
            wrench.extend(
                _number(row[i], WRENCH_COLUMNS[k], path, line, error)
                for k, i in enumerate(wrench_cols)
            )
        if has_time:
            times.append(_parse_time(row[col["t"]].strip(), path, line))
    if not plate:
        raise error(path, f"no {what} rows after the header")
    joints = np.frombuffer(q, dtype=float).reshape(-1, 6).copy()
    _check_limits(joints, np.frombuffer(lines, dtype=np.int64), setup, path, error)
    return _Table(
        plate_index=np.frombuffer(plate, dtype=np.int64).astype(int),
        q=joints,
        wrench=np.frombuffer(wrench, dtype=float).reshape(-1, 6).copy() if has_wrench else None,
        times=tuple(times) if has_time else None,
    )


def _check_limits(
    q: np.ndarray, lines: np.ndarray, setup: CellSetup, path: Path, error: type[InputError]
) -> None:
    """Raise ``error`` naming the first line whose joint value lies outside the limits."""
    robot = setup.robot
    outside = (q < robot.lower) | (q > robot.upper)
    rows = np.flatnonzero(outside.any(axis=1))
    if rows.size:
        row = int(rows[0])
        j = int(np.flatnonzero(outside[row])[0])
        raise error(
            path,
            f"q{j + 1}={q[row, j]:.6g} rad is outside the joint limits "
            f"[{robot.lower[j]:.4g}, {robot.upper[j]:.4g}] of {robot.name}",
            int(lines[row]),
        )


def _is_poses_marker(fields: list[str]) -> bool:
    return ",".join(fields).strip() == POSES_MARKER


def load_samples(path: str | Path, setup: CellSetup) -> ContactSamples:
    """Return the contacts in the CSV file ``path``, checked against ``setup``.

    Raises
    ------
    SamplesError
        Naming the file, line and problem: a planned-poses file given as
        contacts, a missing or unknown column, a wrong field count, a value that
        is not a finite number, a plate the setup does not have, or a joint
        reading outside the robot's limits.
    """
    path = Path(path)
    with CsvRecords(path, SamplesError) as csv_file:
        records = iter(csv_file)
        first = next(records, None)
        if first is None:
            raise SamplesError(path, "empty file: a header line is needed", 1)
        line, fields = first
        if _is_poses_marker(fields) or any(f.strip() in NOMINAL_COLUMNS for f in fields):
            raise SamplesError(
                path,
                "this is a planned-poses file from `zerocal plan` (nominal joint "
                "configurations, not measured contacts): pass it to `zerocal probe --poses` "
                "or `zerocal calibrate --poses`, and solve the contacts that "
                "`zerocal probe -o` writes",
                line,
            )
        col = _header(fields, SAMPLES_COLUMNS, path, line, SamplesError)
        table = _read_rows(records, col, setup, path, SamplesError, "contact")
    return ContactSamples(
        plate_index=table.plate_index, q_read=table.q, wrench=table.wrench, times=table.times
    )


def load_poses(path: str | Path, setup: CellSetup) -> tuple[np.ndarray, np.ndarray]:
    """Return the planned poses in ``path`` (from ``zerocal plan``), checked against ``setup``.

    Returns
    -------
    plate_index : ndarray, shape (n_poses,), int
        Index into ``setup.plates`` of the plate each pose touches.
    q : ndarray, shape (n_poses, 6)
        Nominal (model) joint angles at contact [rad].

    Raises
    ------
    PosesError
        Naming the file, line and problem; a contacts file given as poses.
    """
    path = Path(path)
    with CsvRecords(path, PosesError) as csv_file:
        records = iter(csv_file)
        first = next(records, None)
        if first is None:
            raise PosesError(path, "empty file: not a planned-poses file", 1)
        line, fields = first
        if not _is_poses_marker(fields):
            raise PosesError(
                path,
                f"not a planned-poses file: its first line must be {POSES_MARKER!r} "
                "(write one with `zerocal plan -o`; a contacts file is not a plan)",
                line,
            )
        second = next(records, None)
        if second is None:
            raise PosesError(
                path, "the header plane,q1_nominal,...,q6_nominal is missing", line + 1
            )
        col = _header(second[1], POSES_COLUMNS, path, second[0], PosesError, NOMINAL_COLUMNS)
        table = _read_rows(records, col, setup, path, PosesError, "pose")
    return table.plate_index, table.q


# ---------------------------------------------------------------------------
# Writing.


def _floats(values: np.ndarray) -> list[str]:
    # repr is the shortest text that reads back to the same float.
    return [repr(float(x)) for x in values]


def _samples_text(chunks: Iterator[ContactSamples], setup: CellSetup, count: list[int]):
    """Yield the CSV text of ``chunks``: the header, then one text block per chunk."""
    names = [_csv_field(p.name) for p in setup.plates]
    first = next(chunks, None)
    wrench = first is not None and first.wrench is not None
    times = first is not None and first.times is not None
    header = ["plane", *JOINT_COLUMNS]
    if wrench:
        header += WRENCH_COLUMNS
    if times:
        header.append("t")
    yield ",".join(header) + LINE_END
    chunk = first
    while chunk is not None:
        if (chunk.wrench is not None) != wrench or (chunk.times is not None) != times:
            raise ValueError("every chunk of samples must have the same columns")
        lines = []
        for i in range(len(chunk)):
            row = [names[chunk.plate_index[i]], *_floats(chunk.q_read[i])]
            if chunk.wrench is not None:
                row += _floats(chunk.wrench[i])
            if chunk.times is not None:
                row.append(chunk.times[i].isoformat().replace("+00:00", "Z"))
            lines.append(",".join(row))
        count[0] += len(chunk)
        yield "".join(line + LINE_END for line in lines)
        chunk = next(chunks, None)


def _csv_field(text: str) -> str:
    """Return ``text`` as a CSV field: quoted when it holds a quote, comma or line break."""
    if any(c in text for c in '",\r\n'):
        return '"' + text.replace('"', '""') + '"'
    return text


def write_samples(
    path: PathLike,
    samples: ContactSamples | Iterable[ContactSamples],
    setup: CellSetup,
    *,
    inputs: Iterable[PathLike | None] = (),
) -> int:
    """Write contacts to the CSV file ``path`` atomically; return how many were written.

    Parameters
    ----------
    samples : ContactSamples, or an iterable of them
        The contacts, whole or in chunks (generated as they are written; all
        chunks have the same optional columns).
    inputs : paths
        The command's input files, which the output must not replace.

    Raises
    ------
    OutputError
        When ``path`` cannot be written (see :func:`calibration.io.atomic.write_all`);
        nothing is left behind.
    """
    chunks = iter([samples]) if isinstance(samples, ContactSamples) else iter(samples)
    count = [0]
    write_text(path, _samples_text(chunks, setup, count), inputs=inputs)
    return count[0]


def write_poses(
    path: PathLike,
    plate_index: np.ndarray,
    q: np.ndarray,
    setup: CellSetup,
    *,
    inputs: Iterable[PathLike | None] = (),
) -> None:
    """Write planned poses to ``path`` atomically, in the format :func:`load_poses` reads.

    Parameters
    ----------
    plate_index : ndarray, shape (n_poses,), int
        Index into ``setup.plates`` of the plate each pose touches.
    q : ndarray, shape (n_poses, 6)
        Nominal (model) joint angles at contact [rad].
    inputs : paths
        The command's input files, which the output must not replace.
    """
    plate_index = np.asarray(plate_index)
    q = np.asarray(q, float)
    if q.shape != (len(plate_index), 6):
        raise ValueError(f"q must have shape ({len(plate_index)}, 6), got {q.shape}")
    names = [_csv_field(p.name) for p in setup.plates]
    rows = (
        ",".join([names[k], *_floats(qk)]) + LINE_END for k, qk in zip(plate_index, q, strict=True)
    )
    write_text(path, _with_header(rows), inputs=inputs)


def _with_header(rows: Iterable[str]) -> Iterator[str]:
    yield POSES_MARKER + LINE_END + ",".join(POSES_COLUMNS) + LINE_END
    yield from rows
