"""Helpers shared by the tests: cells, clocks, scripts run as child processes."""
