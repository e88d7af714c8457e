"""The host's time-critical work at a higher scheduling priority (a lower nice value) where that is permitted
(root or CAP_SYS_NICE): the lab's arena and robotd processes, and the camera in the loop. On a host that also
learns on every core, a closed-loop trial at nice 0 sent signals up to 165 ms after their frame (p99 154 ms,
12 s of spider9 beside two learners); at nice -10, at most 83 ms.

Linux keeps the nice value per thread: it is raised on the thread that will start the others (they inherit it).
"""

from __future__ import annotations

import contextlib
import os
from collections.abc import Iterator

NICE = -10  # ahead of the host's other work (learning at 0)


def raise_priority(pid: int = 0) -> dict:
    """Process `pid` (0: this thread) at nice NICE, if permitted; what it got."""
    try:
        os.setpriority(os.PRIO_PROCESS, pid, NICE)
        return {"nice": NICE}
    except PermissionError:
        return {
            "nice": os.getpriority(os.PRIO_PROCESS, pid),
            "asked": f"nice {NICE}: not permitted (run as root or give Python CAP_SYS_NICE)",
        }


@contextlib.contextmanager
def raised_priority() -> Iterator[dict]:
    """This thread at NICE for the block (what it got), then back to where it was."""
    before = os.getpriority(os.PRIO_PROCESS, 0)
    got = raise_priority()
    try:
        yield got
    finally:
        os.setpriority(os.PRIO_PROCESS, 0, before)  # lowering one's priority is always permitted
