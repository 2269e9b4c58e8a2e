"""The zerocal exception hierarchy: one base, subclasses that carry their data.

These are domain errors: they say what went wrong, never how a caller should
exit. The command line maps their types to exit codes in one table
(:data:`service.cli.main.EXIT_CODES`); an HTTP API maps them to statuses. Errors of
the emulator and the drivers live beside them (``sim/``, ``service/drivers/``)
and subclass the categories here.
"""

from __future__ import annotations

from pathlib import Path


class ZerocalError(Exception):
    """Base of every error zerocal raises on purpose."""


class InputError(ZerocalError):
    """A file or argument given by the user is wrong; names where and what."""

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

    def __init__(self, n_samples: int, n_unknowns: int, detail: str = "") -> None:
        self.n_samples = n_samples
        self.n_unknowns = n_unknowns
        msg = f"{n_samples} usable contacts for {n_unknowns} unknowns"
        super().__init__(msg + (f": {detail}" if detail else ""))


class PoorObservability(ZerocalError):
    """The contacts do not constrain the parameters well enough."""

    def __init__(self, sigma_min: float, threshold: float, detail: str = "") -> None:
        self.sigma_min = sigma_min
        self.threshold = threshold
        msg = f"minimum singular value {sigma_min:.3g} is below the threshold {threshold:.3g}"
        super().__init__(msg + (f": {detail}" if detail else ""))


class IKFailed(ZerocalError):
    """No joint configuration reaches a requested contact pose within the limits."""


class ProbingError(ZerocalError):
    """One planned contact failed; the pose is skipped and no sample is recorded."""

    def __init__(self, pose_index: int, detail: str) -> None:
        self.pose_index = pose_index
        self.detail = detail
        super().__init__(f"pose {pose_index}: {detail}")


class ContactNotDetected(ProbingError):
    """The guarded approach travelled its full distance without crossing the threshold."""

    def __init__(self, pose_index: int, max_force: float, travel: float) -> None:
        self.max_force = max_force
        self.travel = travel
        super().__init__(
            pose_index,
            f"no contact within {travel * 1e3:.1f} mm of travel "
            f"(largest force {max_force:.2f} N): plate missing or far from its expected place",
        )


class EarlyContact(ProbingError):
    """A contact came too early, or its force pointed the wrong way: not the plate."""

    def __init__(self, pose_index: int, early_by: float, force_angle: float, reason: str) -> None:
        self.early_by = early_by
        self.force_angle = force_angle
        super().__init__(
            pose_index,
            f"{reason} (contact {early_by * 1e3:.2f} mm before the expected surface, "
            f"force {force_angle * 180 / 3.141592653589793:.0f} deg off the plate normal)",
        )


class UnconfirmedContact(ProbingError):
    """A second touch did not find the surface where the first one did (a force spike)."""

    def __init__(self, pose_index: int, peak_force: float, moved: float | None) -> None:
        self.peak_force = peak_force
        self.moved = moved
        again = "found nothing" if moved is None else f"was {moved * 1e3:.3f} mm away"
        super().__init__(
            pose_index,
            f"force reached {peak_force:.1f} N but a second touch {again}: a spike, not a contact",
        )


class NoSafeTransit(ProbingError):
    """No joint-space path to the pose's clearance configuration stays clear of the plates."""

    def __init__(self, pose_index: int) -> None:
        super().__init__(pose_index, "no collision-free transit to this pose (direct or via)")


class OutsideJointLimits(ProbingError):
    """A joint move of the pose would command a joint outside its limits; nothing moved."""

    def __init__(
        self, pose_index: int, joint: str, value: float, lower: float, upper: float, move: str
    ) -> None:
        self.joint = joint
        self.value = value
        self.lower = lower
        self.upper = upper
        self.move = move
        super().__init__(
            pose_index,
            f"the {move} would command {joint} to {value:.4f} rad, outside its limits "
            f"[{lower:.4f}, {upper:.4f}] rad",
        )


class RobotError(ZerocalError):
    """The robot (real or emulated) cannot go on; the probing run is aborted."""


class ProtectiveStop(RobotError):
    """The arm's safety system stopped it (force limit, collision, or on request)."""

    def __init__(self, reason: str) -> None:
        self.reason = reason
        super().__init__(f"protective stop: {reason}")


class RobotConnectionLost(RobotError):
    """The link to the robot controller dropped."""

    def __init__(self, detail: str) -> None:
        self.detail = detail
        super().__init__(f"connection to the robot lost: {detail}")
