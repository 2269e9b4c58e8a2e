"""Identification from plane contacts: the problem, the solver, the verdict, observability.

Lind (2012): Gauss-Newton on the stacked plane equations, minimum singular value as
the observability measure, with robust loss, covariance and a verdict in words.
Imports ``calibration.models`` and ``calibration.io``.
"""
