"""A thread's timer slack (``prctl(PR_SET_TIMERSLACK)``), for the daemon's tick and the
emulator.

Linux lets a SCHED_OTHER thread's timed sleeps (``time.sleep``, a ``select`` timeout) end
up to its timer slack late, 50 µs by default, so that wake-ups can be merged; SCHED_FIFO
threads have none. A real-time tick or emulator that runs SCHED_OTHER asks for 1 µs.
Neither call is for the tick.
"""

from __future__ import annotations

import ctypes
from typing import Final

PR_SET_TIMERSLACK: Final = 29
PR_GET_TIMERSLACK: Final = 30
REALTIME_TIMER_SLACK_NS: Final = 1000
"""The timer slack the real-time tick and the real-time emulator ask for: 1 µs."""


def set_timer_slack_ns(slack_ns: int) -> bool:
    """Set the calling thread's timer slack (threads it starts later inherit it); False
    where that is not available (not Linux) or refused."""
    try:
        libc = ctypes.CDLL(None, use_errno=True)
        return int(libc.prctl(PR_SET_TIMERSLACK, ctypes.c_ulong(slack_ns), 0, 0, 0)) == 0
    except (OSError, AttributeError):
        return False


def timer_slack_ns() -> int | None:
    """The calling thread's timer slack in ns, None where it cannot be read."""
    try:
        libc = ctypes.CDLL(None, use_errno=True)
        value = int(libc.prctl(PR_GET_TIMERSLACK, 0, 0, 0, 0))
    except (OSError, AttributeError):
        return None
    return value if value >= 0 else None
