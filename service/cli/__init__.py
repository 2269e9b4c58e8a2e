"""The ``zerocal`` command: the entry point, the exit-code table, a module per command group.

The top layer: it may import every other room of ``service``; nothing imports it.
"""
