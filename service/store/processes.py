"""Processes named in the store: ``... pid N on HOST [token]``, and whether one is gone.

A lock's holder (service.store.locks) and a robot's owner
(service.store.ownership) name their process so; one of this host whose pid
no longer runs has died, and what it held may be taken at once.
"""

from __future__ import annotations

import os
import re
import socket
from pathlib import Path

HOLDER = re.compile(r"pid (\d+) on (\S+) \[([0-9a-f]+)\]$")


def process_gone(holder: str) -> bool:
    """Return whether ``holder`` (``... pid N on HOST [token]``) names a gone process of this host.

    Another host's process, or a name in another form, is never known gone.
    """
    match = HOLDER.search(holder)
    if match is None or match[2] != host_name() or int(match[1]) == os.getpid():
        return False
    return pid_gone(int(match[1]))


def pid_gone(pid: int) -> bool:
    """Return whether no live process of this host has ``pid`` (a zombie is gone)."""
    if pid <= 0:  # 0 and negatives name process groups to os.kill
        return False
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return True
    except PermissionError:  # it exists, another user's
        return False
    try:  # killed but not yet reaped by its parent: dead all the same
        state = Path(f"/proc/{pid}/stat").read_text().rpartition(")")[2].split()
    except OSError:
        return False
    return bool(state) and state[0] == "Z"


def host_name() -> str:
    """Return this host's name as the store writes it."""
    return (socket.gethostname() or "unknown")[:100]  # a host name has no spaces
