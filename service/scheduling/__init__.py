"""When to check and when to calibrate: the pure policy, the plan and its windows.

A chain with no cycle: ``config`` -> ``durations`` -> ``budget`` -> ``decision`` ->
``gains`` -> ``placement`` -> ``policy`` (:func:`service.scheduling.policy.decide`),
with ``plan`` (jobs and idle windows), ``triggers`` (APScheduler) and ``deadline``
beside it. No database, no clock of its own: imports ``service.core``, ``monitors``
and ``calibration`` only. How it decides: ``service/scheduling/README.md``.
"""
