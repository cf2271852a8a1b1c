"""Child processes that never outlive their parent.

A killed ``study run`` must not leave workers running trials (and writing results) for
half a minute: on Linux the kernel kills a child whose parent died (PR_SET_PDEATHSIG);
a watcher thread does the same everywhere else.
"""

from __future__ import annotations

import ctypes
import os
import signal
import sys
import threading
import time

PR_SET_PDEATHSIG = 1


def _watch(parent: int) -> None:
    while True:
        if os.getppid() != parent:  # re-parented: the parent is gone
            os._exit(1)
        time.sleep(0.5)


def die_with_parent() -> None:
    """Call first thing in a child process."""
    parent = os.getppid()
    if sys.platform.startswith("linux"):
        try:
            ctypes.CDLL(None, use_errno=True).prctl(PR_SET_PDEATHSIG, signal.SIGKILL)
        except (OSError, AttributeError):  # no prctl: the watcher alone
            pass
    if os.getppid() != parent or parent == 1:
        os._exit(1)
    threading.Thread(target=_watch, args=(parent,), daemon=True, name="die-with-parent").start()
