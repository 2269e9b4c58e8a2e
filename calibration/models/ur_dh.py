"""The built-in UR arms' standard-DH lengths, by model name; :mod:`.robots` builds them.

Plain numbers, so that the command line offers the model names without
loading Pinocchio.
"""

from __future__ import annotations

# Public standard-DH values from Universal Robots ("DH parameters for
# calculations of kinematics and dynamics"): (d1, a2, a3, d4, d5, d6) in metres.
UR_DH = {
    "ur3": (0.1519, -0.24365, -0.21325, 0.11235, 0.08535, 0.0819),
    "ur5": (0.089159, -0.425, -0.39225, 0.10915, 0.09465, 0.0823),
    "ur10": (0.1273, -0.612, -0.5723, 0.163941, 0.1157, 0.0922),
    "ur3e": (0.15185, -0.24355, -0.2132, 0.13105, 0.08535, 0.0921),
    "ur5e": (0.1625, -0.425, -0.3922, 0.1333, 0.0997, 0.0996),
    "ur10e": (0.1807, -0.6127, -0.57155, 0.17415, 0.11985, 0.11655),
    "ur16e": (0.1807, -0.4784, -0.36, 0.17415, 0.11985, 0.11655),
}
BUILTIN_MODELS = tuple(UR_DH)
