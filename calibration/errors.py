"""The zerocal exception hierarchy: one base, subclasses that carry their data."""

from __future__ import annotations

from pathlib import Path


class ZerocalError(Exception):
    """Base of every error zerocal raises on purpose."""

    exit_code = 1


class InputError(ZerocalError):
    """A file or argument given by the user is wrong; names where and what."""

    exit_code = 2

    def __init__(self, source: str | Path, problem: str, line: int | None = None) -> None:
        self.source = str(source)
        self.line = line
        self.problem = problem
        where = self.source if line is None else f"{self.source}:{line}"
        super().__init__(f"{where}: {problem}")


class SetupError(InputError):
    """The cell setup (TOML) is invalid."""


class SamplesError(InputError):
    """The contact samples (CSV) are invalid or do not fit the setup."""


class ModelError(InputError):
    """A robot model (built-in name or URDF) cannot be built."""


class InsufficientSamples(ZerocalError):
    """Fewer usable contacts than unknowns."""

    exit_code = 3

    def __init__(self, n_samples: int, n_unknowns: int, detail: str = "") -> None:
        self.n_samples = n_samples
        self.n_unknowns = n_unknowns
        msg = f"{n_samples} usable contacts for {n_unknowns} unknowns"
        super().__init__(msg + (f": {detail}" if detail else ""))


class PoorObservability(ZerocalError):
    """The contacts do not constrain the parameters well enough."""

    exit_code = 4

    def __init__(self, sigma_min: float, threshold: float, detail: str = "") -> None:
        self.sigma_min = sigma_min
        self.threshold = threshold
        msg = f"minimum singular value {sigma_min:.3g} is below the threshold {threshold:.3g}"
        super().__init__(msg + (f": {detail}" if detail else ""))


class IKFailed(ZerocalError):
    """No joint configuration reaches a requested contact pose within the limits."""

    exit_code = 5
