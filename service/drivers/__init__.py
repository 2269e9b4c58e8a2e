"""Robot drivers: the :class:`calibration.probing.robot.Robot` protocol on real controllers.

:mod:`service.drivers.ur` drives a Universal Robots arm through ur-rtde (the
optional ``[ur]`` extra). The emulated UR controller it is tested against lives
with the emulation (:mod:`sim.ur_controller`, :mod:`sim.rtde_protocol`).
:mod:`service.drivers.ur_primary` reads the controller's own calibrated
kinematics from its primary interface, the nominal model for the offsets.
:mod:`service.drivers.errors` holds the drivers' errors (``DriverUnavailable``,
``ImplausibleKinematics``), under the categories of :mod:`calibration.errors`.
"""
