"""The service config's defaults: a robot's threshold, risk and horizon, the ports, the log levels.

Plain values, so that the command line shows them without loading what
:mod:`service.config.settings` checks a file with (certificates, the OPC UA trust list).
"""

from __future__ import annotations

# 0.5 mm: a quarter of a typical 2 mm assembly tolerance, and 20x the UR5's
# 0.025 mm repeatability (the best a calibration can reach).
DEFAULT_THRESHOLD_MM = 0.5
DEFAULT_RISK = 0.05
# With a budget: the risk at which a calibration is due when its bucket is
# empty (service.scheduling.policy.due_risk): only when the robot is likely over.
DEFAULT_BUDGET_RISK = 0.5
DEFAULT_HORIZON_H = 24.0
DEFAULT_KNOCK_EVERY_H = 40.0  # monitors.knock_hazard.DEFAULT_PRIOR's mean interval
LOG_LEVELS = ("debug", "info", "warning", "error")
DEFAULT_API_PORT = 8470
DEFAULT_OPCUA_PORT = 4840  # IANA's port of OPC UA TCP
ANONYMOUS = ("read", "off")
