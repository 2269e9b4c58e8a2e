"""``zerocal serve``: the daemon loop, a robot's tick, and the serve process.

The loop ticks each robot (monitor, policy, bookings, runs) on the store's truth;
``serve`` runs it with the HTTP API and the OPC UA server in one process. The top
layer but for the command line: imports ``api``, ``opcua``, ``commands`` and below.
"""
