"""Which poses to touch: optimal design, random sampling, the tour, paths clear of the plates.

Imports ``calibration.models``, ``calibration.io`` and ``calibration.identify``.
"""
