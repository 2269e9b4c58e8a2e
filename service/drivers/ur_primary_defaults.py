"""The UR primary interface's port and the deadline of a read of it [s].

Plain numbers, so that ``zerocal ur-model --help`` shows them without loading
:mod:`service.drivers.ur_primary` and the kinematics it checks with.
"""

from __future__ import annotations

PRIMARY_PORT = 30001
DEFAULT_TIMEOUT_S = 10.0  # a controller sends robot state at 10 Hz: kinematics within 1 s
