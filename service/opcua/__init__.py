"""The OPC UA server of ``zerocal serve``: the address space, methods, events, access, trust.

One object per robot with its accuracy and state, shaped after OPC 40010-1 for the
motion device; methods ``ForceCalibration`` and ``ReportEvent``; who may connect and
what they may do. Imports ``commands``, ``runs`` and below; never ``api`` or ``daemon``.
"""
