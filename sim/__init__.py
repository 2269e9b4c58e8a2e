"""MuJoCo emulation of the cell: the arm with hidden true offsets, its probe and plates.

:class:`sim.emulator.Emulator` implements :class:`calibration.probing.robot.Robot`;
:mod:`sim.mjcf` builds the MuJoCo model from the same ``RobotModel`` the solver
uses; :mod:`sim.config` reads the realism options from the setup's ``[sim]``
table; :mod:`sim.drift` moves the hidden offsets with time; :mod:`sim.faults`
lists the faults it produces on demand; :mod:`sim.errors` holds the emulator's
own errors. :mod:`sim.ur_controller` (with :mod:`sim.rtde_protocol`) serves the
emulated cell as a UR controller on loopback, to test a UR driver against.
"""
