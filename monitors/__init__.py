"""Accuracy estimation: Kalman-filtered drift of the offsets, predicted TCP error.

Nothing here yet: the drift filter arrives with its own issue.
"""
