"""Hold a robot in a process of its own, for the lock tests: ``lock_holder.py URL ROBOT_ID ROBOT``.

Takes the hold (real clock), attaches ``--run`` if given, writes ``READY`` and
waits for a line on stdin; then releases, writes ``RELEASED`` and exits 0.
Refused, it writes ``BUSY <message>`` and exits 3. ``--lease`` sets the lease [s];
``--go`` makes it connect, write ``WAITING`` and wait for a first line on stdin
before it tries (so that many try at once).
"""

from __future__ import annotations

import argparse
import sys
from datetime import UTC, datetime

from service.store.engine import make_engine
from service.store.errors import RobotBusy
from service.store.locks import hold_robot

BUSY_EXIT = 3


def main() -> int:
    parser = argparse.ArgumentParser()
    parser.add_argument("url")
    parser.add_argument("robot_id", type=int)
    parser.add_argument("robot")
    parser.add_argument("--run", type=int)
    parser.add_argument("--lease", type=float, default=30.0)
    parser.add_argument("--go", action="store_true")
    args = parser.parse_args()
    engine = make_engine(args.url)
    if args.go:
        engine.connect().close()  # pooled: the try itself is then a few statements
        sys.stdout.write("WAITING\n")
        sys.stdout.flush()
        sys.stdin.readline()
    try:
        with hold_robot(
            engine,
            args.robot_id,
            robot=args.robot,
            clock=lambda: datetime.now(UTC),
            lease_s=args.lease,
        ) as hold:
            if args.run is not None:
                hold.attach(args.run)
            sys.stdout.write("READY\n")
            sys.stdout.flush()
            sys.stdin.readline()
    except RobotBusy as busy:
        sys.stdout.write(f"BUSY {busy}\n")
        return BUSY_EXIT
    finally:
        engine.dispose()
    sys.stdout.write("RELEASED\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
