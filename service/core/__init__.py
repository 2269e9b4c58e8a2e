"""The service's ground floor: the clock, reading input files, structured logs.

Owns what every room of ``service`` shares and no room owns. Imports only
``calibration.errors`` and the standard library: everything may import it.
"""
