"""Touching the plates: the ``Robot`` protocol, the probing procedure, its result.

The only part of ``calibration`` that drives an arm, and only through the protocol.
Imports every other package of ``calibration``.
"""
