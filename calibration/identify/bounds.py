"""The documented bounds on what a calibration is asked for: counts of contacts, noise levels.

Plain numbers, so that the command line checks its options against them
without loading the solver; :mod:`calibration.design.design` and
:mod:`calibration.identify.noise` enforce them.
"""

from __future__ import annotations

# Bounds on what a design is asked for (measured on a loaded 2-core machine).
# MAX_CONTACTS: 1,000 contacts are 1.4 h of cell time at 4.9 s each, and the
# offset std falls only as 1/sqrt(n), so past a few hundred contacts a run
# buys little; choosing 1,000 from 20,000 candidates takes 3-5 s (greedy
# plus exchange, each step over the whole pool; the 2-opt tour 0.1 s).
# MAX_POOL: sampling costs about 0.5-1 ms a candidate (20,000 in 10-20 s,
# with progress) and the selection grows with the pool, which past 10-100x
# the contacts adds little to the design (30 of 5,000 is the default).
MAX_CONTACTS = 1_000
MAX_POOL = 20_000

# Plausible standard deviations: below 1e-9 (a nanoradian, a nanometre) no
# encoder or probe measures; above 0.1 (6 deg, 10 cm) the linearisation the
# weights rest on is meaningless. 0 means "this noise is absent".
Q_STD_RANGE_RAD = (1e-9, 0.1)
P_STD_RANGE_M = (1e-9, 0.1)
