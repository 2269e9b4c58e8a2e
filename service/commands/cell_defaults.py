"""The emulated cell's hidden offsets unless told otherwise [rad], as plain numbers.

So that the command line shows them (``--true-offsets``) without loading
MuJoCo; :data:`service.commands.cell.DEFAULT_TRUE_OFFSETS` is the same as an array.
"""

from __future__ import annotations

# A few mrad, as after a gearbox change or a knock; the example cell starts
# several mm off with them.
TRUE_OFFSETS_RAD = (0.004, -0.003, 0.005, -0.002, 0.003, -0.004)
