"""A child of ``swarm sitl`` ends with it, however it ends (Linux: the parent-death signal).

``swarm sitl`` starts each agent, mock and target in a session of its own (a terminal's Ctrl-C
reaches only the runner, which stops them in order). When the runner itself is killed
(SIGKILL, an out-of-memory kill) nothing stops them, and orphaned agents and mocks go on
flying and holding their ports. The runner names itself in ``SWARM_PARENT_PID``; a child
started so asks the kernel for SIGTERM when that parent dies (``prctl(PR_SET_PDEATHSIG)``),
set in the child at start rather than in a ``preexec_fn`` (unsafe in a runner with threads).
"""

from __future__ import annotations

import os
import signal
import sys

ENV = "SWARM_PARENT_PID"
PR_SET_PDEATHSIG = 1  # linux/prctl.h


def env_for_child() -> dict[str, str]:
    """The environment entry that binds a child to this process."""
    return {ENV: str(os.getpid())}


def bind_to_parent() -> None:
    """If started by a runner that named itself, SIGTERM this process when it dies; exit at
    once if it already has. Nothing happens elsewhere (no variable, not Linux)."""
    parent = os.environ.pop(ENV, "")  # our own children are not bound to our parent
    if not parent.isdigit() or not sys.platform.startswith("linux"):
        return
    import ctypes
    import ctypes.util

    libc = ctypes.CDLL(ctypes.util.find_library("c"), use_errno=True)
    if libc.prctl(PR_SET_PDEATHSIG, signal.SIGTERM, 0, 0, 0) != 0:
        return  # not fatal: the runner's own stop still works
    if os.getppid() != int(parent):  # it died before the request took effect, or a wrapper
        try:                          # (ip netns exec) stands between: then it is our parent
            os.kill(int(parent), 0)
        except ProcessLookupError:
            os.kill(os.getpid(), signal.SIGTERM)
        except PermissionError:
            pass  # alive, another user's
