"""Where the daemon's helper processes and threads run: off the tick's CPUs.

The recorder's writer and the recording's analysis are forked by the recorder's forkserver
(:func:`daemon.recording.process_context`), which inherits the CPU pinning of the thread
that first started it (the tick thread, or a thread it created): without a move, they all
ran on the tick's CPU. Their priority is lowered, but on a kernel without full preemption
(``PREEMPT_NONE``, as on this project's VM) a task inside a long system call (a writer's
chunk write or ``fsync``) is not preempted, and the SCHED_FIFO tick woke up 0.4-0.7 ms late
about once in 100 ms of a real-time job (docs/BENCHMARKS.md). A thread inherits the
pinning of the thread that creates it too: the job runner's preparation thread, started by
the tick thread while it keeps the drives supervised, moves to
:func:`cpus_beside_calling_thread` (:func:`daemon.job_runner.supervised`). Not for the tick.
"""

from __future__ import annotations

import os
from collections.abc import Iterable


def leave_cpus(avoid: Iterable[int]) -> frozenset[int] | None:
    """Move the calling process (its calling thread: call it first thing in a child) to
    every CPU of the machine but ``avoid``; return the CPUs it now may run on, or None when
    nothing was moved (``avoid`` empty, no other CPU, or the kernel's cpuset refused the
    rest). Never raises."""
    avoided = frozenset(avoid)
    if not avoided:
        return None
    try:
        allowed = set(os.sched_getaffinity(0)) | set(range(os.cpu_count() or 1))
        target = allowed - avoided
        if not target:
            return None
        os.sched_setaffinity(0, target)
        return frozenset(os.sched_getaffinity(0))
    except OSError:
        return None


def cpus_beside_calling_thread() -> frozenset[int]:
    """The CPUs the process's main thread may run on that the calling thread is not
    pinned to: where a helper thread of a pinned thread (the tick thread) belongs. Empty
    when the calling thread is not pinned to fewer CPUs than the main thread, or none
    remain. Never raises; not for the tick."""
    try:
        process_cpus = frozenset(os.sched_getaffinity(os.getpid()))
        thread_cpus = frozenset(os.sched_getaffinity(0))
    except OSError:
        return frozenset()
    if not thread_cpus < process_cpus:
        return frozenset()
    return process_cpus - thread_cpus


def move_calling_thread(cpus: frozenset[int]) -> bool:
    """Pin the calling thread to ``cpus``; False when ``cpus`` is empty or the kernel
    refused. Never raises; not for the tick."""
    if not cpus:
        return False
    try:
        os.sched_setaffinity(0, cpus)
    except OSError:
        return False
    return True
