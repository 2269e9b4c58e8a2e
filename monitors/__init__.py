"""Accuracy estimation: Kalman-filtered drift of the offsets, predicted TCP error.

:mod:`monitors.drift` holds the per-robot filter of the offset error relative
to the active version; :mod:`monitors.noise_learning` learns its random-walk
intensity from the robot's own innovations; :mod:`monitors.accuracy` turns the
state into the TCP error over the working volume, the probability of
exceeding a threshold and the predicted crossing. Pure computation: imports
``calibration`` only.
"""
