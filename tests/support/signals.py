"""Children that a test interrupts start with SIGINT's default action, whatever the caller's.

A background job of a non-interactive shell (``make test &``, a CI runner)
inherits SIGINT ignored, and an ignored disposition survives ``exec``: Python
then installs no KeyboardInterrupt handler, and a test that sends the child
SIGINT sees it ignored. The test sets what it relies on itself.
"""

from __future__ import annotations

import signal


def default_sigint() -> None:
    """Give the child SIGINT's default disposition (``preexec_fn`` of a Popen)."""
    signal.signal(signal.SIGINT, signal.SIG_DFL)
