"""Files in and out: the cell setup (TOML), contact samples (CSV), exported models.

Writes all or nothing (:mod:`calibration.io.atomic`). Imports ``calibration.models``.
"""
