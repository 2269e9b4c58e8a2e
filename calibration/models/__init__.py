"""Kinematic models of serial arms: built-in UR DH tables, URDF chains, FK, Jacobians, IK.

Imports ``calibration.errors`` only among calibration's packages.
"""
