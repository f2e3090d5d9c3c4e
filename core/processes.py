"""Process and thread housekeeping shared by the app's helper processes and threads: leave with the app, and
yield the CPU to the live view."""

from __future__ import annotations

import os
import select
import signal
import sys
import threading
import time
from contextlib import contextmanager


def exit_with_parent(poll_s: float = 1.0, *, app_pid: int | None = None) -> None:
    """In a child process: exit at once when the app is gone, crashed or killed, so that nothing keeps
    rendering or analysing for nobody. Starts a daemon thread that watches it. app_pid: the app's process when
    it is not this one's parent (a worker forked by multiprocessing's forkserver, whose parent is the server:
    that server outlives the app for as long as the worker does, since the worker holds its "alive" pipe);
    None: the parent."""
    parent = os.getppid()
    watched = parent if app_pid is None else app_pid
    if app_pid is not None and hasattr(os, "pidfd_open"):  # Linux: told by the kernel, not by polling
        try:
            handle = os.pidfd_open(watched)
        except ProcessLookupError:  # the app died before the watch began
            os._exit(0)
        except OSError:  # an old kernel: polled below
            handle = None
        if handle is not None:
            def wait_for_exit() -> None:
                select.select([handle], [], [])  # readable once the app has exited
                os._exit(0)

            threading.Thread(target=wait_for_exit, name="exit with the app", daemon=True).start()
            return

    def gone() -> bool:
        if watched == parent:
            return os.getppid() != parent
        try:
            os.kill(watched, 0)  # only where the app is not the parent: a forkserver's worker, never on Windows
        except ProcessLookupError:
            return True
        except PermissionError:  # alive, someone else's: the pid was reused after the app died
            return True
        return False

    def watch() -> None:
        while True:
            time.sleep(poll_s)
            if gone():
                os._exit(0)

    threading.Thread(target=watch, name="exit with the app", daemon=True).start()


PR_SET_PDEATHSIG = 1  # linux/prctl.h


def die_with_parent() -> None:
    """In a child process (a pool worker's initializer): die at once when the parent is gone, killed with -9
    too. On Linux the kernel sends the death signal (prctl PR_SET_PDEATHSIG); elsewhere a thread watches the
    parent (exit_with_parent). Interrupts stay the parent's (ignore_interrupts)."""
    ignore_interrupts()
    parent = os.getppid()
    if sys.platform.startswith("linux"):
        try:
            import ctypes

            libc = ctypes.CDLL(None, use_errno=True)
            if libc.prctl(PR_SET_PDEATHSIG, signal.SIGKILL, 0, 0, 0) == 0:
                if os.getppid() != parent:  # the parent died before the signal was asked for
                    os._exit(0)
                return
        except (OSError, AttributeError):  # no prctl here: the watching thread does it
            pass
    exit_with_parent()


def ignore_interrupts() -> None:
    """In a child process: Ctrl+C belongs to the app (or the CLI), which stops its children in order; a child
    that took it too would print a KeyboardInterrupt traceback and die mid-frame."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)


@contextmanager
def children_ignore_interrupts():
    """Around starting child processes: they are born ignoring Ctrl+C (an ignored signal stays ignored across
    exec, and Python keeps it so), so none prints a traceback even while it is still importing. The parent's
    own handler is back as soon as they are started. Only the main thread may touch signal handlers, so off it
    this does nothing (the children's ignore_interrupts() still applies once they run)."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    previous = signal.signal(signal.SIGINT, signal.SIG_IGN)
    try:
        yield
    finally:
        signal.signal(signal.SIGINT, previous)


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
