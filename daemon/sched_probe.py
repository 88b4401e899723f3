"""How much CPU the tick thread got, and how long it waited for one: its ``schedstat``.

Linux keeps, per thread, three cumulative counters in ``/proc/<pid>/task/<tid>/schedstat``
(present when the kernel has ``CONFIG_SCHED_INFO``, as Debian's and most distributions' do):
the time it ran on a CPU (ns), the time it spent *runnable but waiting on a run queue* (ns),
and the number of time slices. The tick loop reads them once per tick, after the write
phase. The per-tick difference of the second counter says how long, in that tick's span,
the thread wanted a CPU and the scheduler gave it to something else: time the machine took
from the loop. That is what lets a missed deadline be attributed honestly (see
``bench/_loop_common.classify_misses``): a miss in which the thread waited on the run queue
for at least as long as the overrun is the machine's, whatever phase it was in; one that
would have overrun without that wait is the loop's own.

Blocking in a system call (``recv`` with a timeout) and waiting for the GIL are *not*
run-queue waits: the thread is asleep, not runnable. Time a hypervisor steals from the
virtual CPU is not one either; it shows up as neither counter growing as fast as the wall
clock.

:meth:`ThreadSchedProbe.open` must be called on the thread to be measured
(``/proc/thread-self`` names the caller). :meth:`ThreadSchedProbe.sample` is safe to call
inside the tick: one ``preadv`` into a preallocated buffer and a parse that allocates
nothing; 1.8–2.0 µs at p50 and under 5 µs at p99 per call on this project's VM
(``bench/sched_probe_cost.py``).
"""

from __future__ import annotations

import os
from typing import Final

SCHEDSTAT_PATH: Final = "/proc/thread-self/schedstat"
_BUFFER_BYTES: Final = 96
_SPACE: Final = 0x20
_ZERO: Final = 0x30
_NINE: Final = 0x39


class ThreadSchedProbe:
    """The calling thread's cumulative on-CPU and run-queue-wait times, in ns.

    After :meth:`sample`, ``cpu_ns`` and ``wait_ns`` hold the counters as read (cumulative
    since the thread started); ``available`` is False when the file could not be opened
    (not Linux, no ``CONFIG_SCHED_INFO``, ``/proc`` not mounted), and then :meth:`sample`
    returns False and leaves them at 0.
    """

    __slots__ = ("_bufs", "_fd", "available", "cpu_ns", "wait_ns")

    def __init__(self) -> None:
        self._fd = -1
        self._bufs = [bytearray(_BUFFER_BYTES)]
        self.available = False
        self.cpu_ns = 0
        self.wait_ns = 0

    def open(self, path: str = SCHEDSTAT_PATH) -> bool:
        """Open the calling thread's ``schedstat`` (or ``path``, in the same format) and take
        a first sample. Not for the tick (it opens a file); returns whether the counters are
        available."""
        self.close()
        try:
            self._fd = os.open(path, os.O_RDONLY | os.O_CLOEXEC)
        except OSError:
            self._fd = -1
            return False
        self.available = True
        if not self.sample():
            self.close()
            return False
        return True

    def sample(self) -> bool:
        """Read the counters into ``cpu_ns`` and ``wait_ns``; False if they could not be
        read (the values are then unchanged). Safe inside the tick: one system call into a
        preallocated buffer, parsed digit by digit without allocating."""
        if self._fd < 0:
            return False
        try:
            n = os.preadv(self._fd, self._bufs, 0)
        except OSError:
            return False
        buf = self._bufs[0]
        field = 0
        value = 0
        cpu = -1
        for i in range(n):
            c = buf[i]
            if _ZERO <= c <= _NINE:
                value = value * 10 + (c - _ZERO)
            elif c == _SPACE:
                if field == 0:
                    cpu = value
                else:
                    break
                field += 1
                value = 0
            else:
                break
        if field != 1 or cpu < 0:
            return False
        self.cpu_ns = cpu
        self.wait_ns = value
        return True

    def close(self) -> None:
        """Close the file (idempotent). Not for the tick."""
        if self._fd >= 0:
            os.close(self._fd)
        self._fd = -1
        self.available = False
