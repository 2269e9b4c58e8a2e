"""What an API token (and an OPC UA user) may do: its role.

A plain enumeration, so that ``zerocal token add --role`` offers the roles
without loading SQLAlchemy; the ``api_tokens`` table
(:mod:`service.store.interface_models`) checks its column against it.
"""

from __future__ import annotations

from enum import StrEnum


class TokenRole(StrEnum):
    """What an API token (and an OPC UA user) may do."""

    READ = "read"  # every GET
    CONTROLLER = "controller"  # and the plan, events, observations
    OPERATOR = "operator"  # and force a calibration, activate, roll back
