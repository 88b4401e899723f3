"""Clock policies of the tick loop: what paces the ticks and what "now" means.

* :class:`RealtimeClock`: absolute deadlines on ``time.monotonic``; the loop sleeps until
  each deadline (CPython's ``time.sleep`` uses ``clock_nanosleep`` on Linux).
* :class:`LockstepClock`: simulated time against an emulator in lockstep mode. Tick k
  happens at exactly k·T; :meth:`wait_until` returns at once, so the loop runs as fast as
  the bus answers, through the same code path as in real time.

Both give job time (seconds since the job started) for the controller and monotonic wall
time for I/O deadlines, which must stay on the wall clock even in lockstep (a dead
emulator must still time out).
"""

from __future__ import annotations

import time
from enum import Enum

LOCKSTEP_FEEDBACK_TIMEOUT_S = 0.5
"""How long a lockstep tick waits (wall clock) for the emulator's feedback."""


class ClockKind(Enum):
    """Which clock policy paces a loop."""

    REALTIME = "realtime"
    LOCKSTEP = "lockstep"


class RealtimeClock:
    """The wall clock: ticks on absolute deadlines of ``time.monotonic``.

    ``spin_s``: the last stretch before each deadline is waited for awake (a busy wait)
    instead of asleep, so that the tick starts within microseconds of its deadline rather
    than a wake-up's latency after it (30-90 µs on this project's VM). Only for a tick
    thread with a CPU of its own (``realtime.cpu_affinity`` and SCHED_FIFO): the wait
    takes that CPU.
    """

    kind = ClockKind.REALTIME

    __slots__ = ("_origin", "spin_s")

    def __init__(self, spin_s: float = 0.0) -> None:
        if not 0.0 <= spin_s < 0.01:
            raise ValueError(f"spin_s must be in [0, 0.01) s, got {spin_s}")
        self._origin = time.monotonic()
        self.spin_s = spin_s

    def start(self) -> float:
        """Start the job's time axis now; returns the first deadline (job time 0)."""
        self._origin = time.monotonic()
        return 0.0

    def now(self) -> float:
        """Job time (s). Tick-safe."""
        return time.monotonic() - self._origin

    def wait_until(self, deadline_s: float) -> float:
        """Sleep until job time ``deadline_s`` (the last :attr:`spin_s` of it awake); return
        the job time of the wake-up. Tick-safe."""
        origin = self._origin
        clock = time.monotonic
        remaining = deadline_s - (clock() - origin) - self.spin_s
        if remaining > 0.0:
            time.sleep(remaining)
        until = origin + deadline_s
        while clock() < until:
            pass
        return clock() - origin

    def to_wall(self, job_s: float) -> float:
        """The ``time.monotonic`` value of a job time."""
        return self._origin + job_s

    def feedback_timeout_s(self, deadline_after_sync_s: float) -> float:
        """Wall-clock time to wait for a tick's feedback: the site's deadline."""
        return deadline_after_sync_s


class LockstepClock:
    """Simulated time: tick k is at k·T, and waiting costs nothing."""

    kind = ClockKind.LOCKSTEP

    __slots__ = ("_now",)

    def __init__(self) -> None:
        self._now = 0.0

    def start(self) -> float:
        """Start the job's time axis; returns the first deadline (job time 0)."""
        self._now = 0.0
        return 0.0

    def now(self) -> float:
        """Job time (s): the time of the current tick's deadline. Tick-safe."""
        return self._now

    def wait_until(self, deadline_s: float) -> float:
        """Advance simulated time to ``deadline_s`` at once; returns it. Tick-safe."""
        self._now = max(self._now, deadline_s)
        return self._now

    def to_wall(self, job_s: float) -> float:
        """Lockstep has no fixed relation to the wall clock: the current monotonic time."""
        return time.monotonic()

    def feedback_timeout_s(self, deadline_after_sync_s: float) -> float:
        """Wall-clock time to wait for a tick's feedback in lockstep.

        Simulated time does not pass while the emulator computes, so the site's deadline
        (a fraction of the period) does not apply; a dead emulator is still detected
        after :data:`LOCKSTEP_FEEDBACK_TIMEOUT_S`.
        """
        return max(deadline_after_sync_s, LOCKSTEP_FEEDBACK_TIMEOUT_S)


Clock = RealtimeClock | LockstepClock
