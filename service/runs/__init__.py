"""The runs on a stored robot: checks and calibrations, their records, gates and monitor.

Owns the operations (check, calibration, recovery after a crash), how a run is
journalled to the store, its outcome, the acceptance gates and held-out validation,
the drift monitor's glue, what a cell controller reports, a robot's status, and the
application context (:class:`service.runs.context.Store`). Imports ``drivers``,
``store``, ``config``, ``scheduling`` and ``core``; never the interfaces above it.
"""
