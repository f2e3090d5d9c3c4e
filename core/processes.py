"""Process and thread housekeeping shared by the app's helper processes and threads: leave with the app, and
yield the CPU to the live view."""

from __future__ import annotations

import os
import sys
import threading
import time


def exit_with_parent(poll_s: float = 1.0) -> None:
    """In a child process: exit at once when the parent (the app) is gone, crashed or killed, so that nothing
    keeps rendering or analysing for nobody. Starts a daemon thread that watches the parent."""
    parent = os.getppid()

    def watch() -> None:
        while True:
            time.sleep(poll_s)
            if os.getppid() != parent:
                os._exit(0)

    threading.Thread(target=watch, name="exit with parent", daemon=True).start()


def lower_this_threads_priority(niceness: int) -> None:
    """Make the calling thread nicer by `niceness`. Linux only, where the nice value is per thread (elsewhere
    setpriority would slow the whole app down, so nothing is done)."""
    if sys.platform != "linux":
        return
    tid = threading.get_native_id()
    try:
        os.setpriority(os.PRIO_PROCESS, tid, min(19, os.getpriority(os.PRIO_PROCESS, tid) + niceness))
    except OSError:
        pass  # not permitted here: the thread runs at the app's priority, as it did before
