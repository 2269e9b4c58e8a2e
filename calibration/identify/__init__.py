"""Identification from plane contacts: the problem, the solvers, the verdict, observability.

Lind (2012): Gauss-Newton on the stacked plane equations, minimum singular value as
the observability measure, with robust loss, covariance and a verdict in words
(``solver``: the joint offsets). Beyond the offsets, the arm's whole kinematic
model at a level (``levels``: offsets, lengths, geometric) by MAP Gauss-Newton
with a stated prior (``full_model``), the level chosen by held-out contacts
(``selection``) and the predicted TCP error over the working volume judged by
the verdict (``kinematic.solve_model``, what the commands call).
Imports ``calibration.models`` and ``calibration.io``.
"""
