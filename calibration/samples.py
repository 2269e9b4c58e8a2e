"""Contact samples: one row per probe-plate contact, read from and written to CSV.

Columns (ARCHITECTURE.md): ``plane,q1,...,q6`` (joint readings as reported
[rad]); optionally ``fx,fy,fz,tx,ty,tz`` (wrist wrench at contact [N, N m]) and
``t`` (ISO 8601 time). Unknown columns are an error, never silently dropped.
"""

from __future__ import annotations

import csv
import math
from dataclasses import dataclass
from datetime import UTC, datetime
from pathlib import Path

import numpy as np

from calibration.errors import SamplesError
from calibration.setup import CellSetup

JOINT_COLUMNS = ("q1", "q2", "q3", "q4", "q5", "q6")
WRENCH_COLUMNS = ("fx", "fy", "fz", "tx", "ty", "tz")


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


def _parse_time(text: str, path: Path, line: int) -> datetime:
    try:
        stamp = datetime.fromisoformat(text.replace("Z", "+00:00"))
    except ValueError as exc:
        raise SamplesError(path, f"t={text!r} is not an ISO 8601 time", line) from exc
    if stamp.tzinfo is None:
        raise SamplesError(path, f"t={text!r} has no time zone (give Z or +00:00)", line)
    return stamp.astimezone(UTC)


def load_samples(path: str | Path, setup: CellSetup) -> ContactSamples:
    """Return the contacts in the CSV file ``path``, checked against ``setup``.

    Raises
    ------
    SamplesError
        Naming the file, line and problem: a missing or unknown column, a wrong
        field count, a value that is not a finite number, a plate the setup does
        not have, or a joint reading outside the robot's limits.
    """
    path = Path(path)
    try:
        handle = path.open(newline="", encoding="utf-8")
    except OSError as exc:
        raise SamplesError(path, f"cannot read: {exc.strerror}") from exc
    with handle:
        try:
            rows = list(csv.reader(handle))
        except UnicodeDecodeError as exc:
            raise SamplesError(path, f"not UTF-8 text (byte {exc.start})") from exc
        except csv.Error as exc:
            raise SamplesError(path, f"not a valid CSV file: {exc}") from exc
    if not rows:
        raise SamplesError(path, "empty file: a header line is needed", 1)
    header = [h.strip() for h in rows[0]]
    unknown = [h for h in header if h not in ("plane", *JOINT_COLUMNS, *WRENCH_COLUMNS, "t")]
    if unknown:
        raise SamplesError(path, f"unknown column {unknown[0]!r}", 1)
    missing = [h for h in ("plane", *JOINT_COLUMNS) if h not in header]
    if missing:
        raise SamplesError(path, f"missing column {missing[0]!r}", 1)
    if len(set(header)) != len(header):
        raise SamplesError(path, "a column appears twice in the header", 1)
    wrench_cols = [h for h in WRENCH_COLUMNS if h in header]
    if wrench_cols and len(wrench_cols) != 6:
        raise SamplesError(path, "give all six of fx,fy,fz,tx,ty,tz or none of them", 1)
    col = {h: i for i, h in enumerate(header)}
    names = setup.plate_names
    robot = setup.robot
    plate_index, q_read, wrench, times = [], [], [], []
    for line, row in enumerate(rows[1:], start=2):
        if not row or all(not field.strip() for field in row):
            continue
        if len(row) != len(header):
            raise SamplesError(path, f"{len(row)} fields, the header has {len(header)}", line)
        plane = row[col["plane"]].strip()
        if plane not in names:
            raise SamplesError(
                path, f"unknown plane {plane!r} (setup has {', '.join(names)})", line
            )
        plate_index.append(names.index(plane))
        q = np.array([_number(row[col[c]], c, path, line) for c in JOINT_COLUMNS])
        outside = np.flatnonzero((q < robot.lower) | (q > robot.upper))
        if outside.size:
            j = int(outside[0])
            raise SamplesError(
                path,
                f"q{j + 1}={q[j]:.6g} rad is outside the joint limits "
                f"[{robot.lower[j]:.4g}, {robot.upper[j]:.4g}] of {robot.name}",
                line,
            )
        q_read.append(q)
        if wrench_cols:
            wrench.append([_number(row[col[c]], c, path, line) for c in WRENCH_COLUMNS])
        if "t" in col:
            times.append(_parse_time(row[col["t"]].strip(), path, line))
    if not q_read:
        raise SamplesError(path, "no contact rows after the header")
    return ContactSamples(
        plate_index=np.array(plate_index, dtype=int),
        q_read=np.array(q_read),
        wrench=np.array(wrench) if wrench_cols else None,
        times=tuple(times) if "t" in col else None,
    )


def _number(text: str, column: str, path: Path, line: int) -> float:
    try:
        value = float(text)
    except ValueError as exc:
        raise SamplesError(path, f"{column}={text.strip()!r} is not a number", line) from exc
    if not math.isfinite(value):
        raise SamplesError(path, f"{column} is {text.strip()} (must be finite)", line)
    return value


def write_samples(path: str | Path, samples: ContactSamples, setup: CellSetup) -> None:
    """Write ``samples`` to CSV at ``path`` (atomically: a temporary file, then rename)."""
    path = Path(path)
    header = ["plane", *JOINT_COLUMNS]
    if samples.wrench is not None:
        header += WRENCH_COLUMNS
    if samples.times is not None:
        header.append("t")
    tmp = path.with_name(path.name + ".tmp")
    try:
        handle = tmp.open("w", newline="", encoding="utf-8")
    except OSError as exc:
        raise SamplesError(path, f"cannot write: {exc.strerror}") from exc
    with handle:
        writer = csv.writer(handle)
        writer.writerow(header)
        for i in range(len(samples)):
            row = [setup.plates[samples.plate_index[i]].name]
            row += [repr(float(x)) for x in samples.q_read[i]]
            if samples.wrench is not None:
                row += [repr(float(x)) for x in samples.wrench[i]]
            if samples.times is not None:
                row.append(samples.times[i].isoformat().replace("+00:00", "Z"))
            writer.writerow(row)
    tmp.replace(path)
