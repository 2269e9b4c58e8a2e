"""``zerocal demo``: an emulated shift served by the whole service, and its report.

Its data (``data/``) is the demo cell and the demo robot's settings. Imports the
daemon, the commands and below; only the command line imports it.
"""
