"""Joint-offset calibration from plane contacts: models, samples, identification.

Pure math and the probing procedure. This package imports nothing from
``service``, ``monitors`` or ``sim``; a robot is reached only through the
:class:`calibration.probing.robot.Robot` protocol.

Conventions: SI units; ``q_model = q_read + offsets``; plates and points in the
robot base frame, the probe in the flange frame.
"""
