"""The machine's floor: a loop that only sleeps to absolute deadlines and records lateness.

Same period and same clock as the daemon's :class:`daemon.clock.RealtimeClock`: deadlines
k·T after an origin on ``time.monotonic``, ``time.sleep`` of the remaining time
(``clock_nanosleep`` on Linux), wake-up lateness = wake time − deadline. A wake-up a
period or more late skips the missed periods and counts them, as the tick loop does, and
the lateness kept is the remainder (as the tick loop records it). Nothing else runs in
the loop, so its lateness is what the scheduler and the rest of the machine cost.

``bench/daemon_loop.py`` runs it in a separate process next to the daemon's loop
(:func:`start_process`), so both see the same machine load; alone:

    .venv/bin/python bench/bare_loop.py [--period-s 0.001] [--duration-s 60] [--json]
"""

from __future__ import annotations

import argparse
import gc
import multiprocessing as mp
import os
import sys
import time
from multiprocessing.connection import Connection
from multiprocessing.process import BaseProcess
from multiprocessing.synchronize import Event
from typing import NamedTuple

import numpy as np
from _loop_common import describe, emit, machine, set_fifo

from daemon.sched_probe import ThreadSchedProbe


class BareResult(NamedTuple):
    """Per wake-up: lateness (µs); the loop thread's CPU time and run-queue wait since the
    previous wake-up (µs, :mod:`daemon.sched_probe`, NaN without schedstat); and the
    missed periods."""

    lateness_us: np.ndarray
    cpu_us: np.ndarray
    run_wait_us: np.ndarray
    missed: int
    deadline_mono_s: np.ndarray
    """``time.monotonic`` of each wake-up's deadline, before any skip (so a wake-up held
    up by the machine spans ``[deadline_mono_s, wake_mono_s]``)."""
    wake_mono_s: np.ndarray


def bare_loop(period_s: float, ticks: int, go: Event | None = None) -> BareResult:
    """Sleep to ``ticks`` absolute deadlines; return the lateness of each wake-up, the
    thread's schedstat differences per wake-up, and the number of missed periods. The
    schedstat read (one ``preadv``, as the tick loop does) is the only work besides the
    clock, so the CPU time it records is what the machine charges a thread that does
    almost nothing.

    ``go``: wait for it once everything is ready (the arrays written, the probe open, a
    full collection done) and start the first deadline on it. Next to a job started at
    the same instant, the set-up (the collection takes milliseconds with numpy loaded)
    would otherwise compete with the job's first ticks for a CPU."""
    lateness = np.zeros(ticks)
    deadline_mono = np.zeros(ticks)
    wake_mono = np.zeros(ticks)
    cpu_us = np.full(ticks, np.nan)
    wait_us = np.full(ticks, np.nan)
    for column in (lateness, deadline_mono, wake_mono):
        column.fill(0.0)  # touch the pages now, not at the first wake-ups
    probe = ThreadSchedProbe()
    probed = probe.open()
    cpu_prev = probe.cpu_ns
    wait_prev = probe.wait_ns
    monotonic = time.monotonic
    sleep = time.sleep
    missed = 0
    k = 0
    gc.collect()
    gc.disable()
    try:
        if go is not None:
            go.wait()
            if probed and probe.sample():  # the first wake-up's figures exclude the wait
                cpu_prev = probe.cpu_ns
                wait_prev = probe.wait_ns
        origin = monotonic()
        deadline = 0.0
        for i in range(ticks):
            remaining = deadline - (monotonic() - origin)
            if remaining > 0.0:
                sleep(remaining)
            woke = monotonic()
            late = (woke - origin) - deadline
            deadline_mono[i] = origin + deadline
            wake_mono[i] = woke
            if late >= period_s:
                skip = int(late // period_s)
                missed += skip
                k += skip
                deadline += skip * period_s
                late -= skip * period_s
            lateness[i] = late * 1e6
            if probed and probe.sample():
                cpu_us[i] = (probe.cpu_ns - cpu_prev) * 1e-3
                wait_us[i] = (probe.wait_ns - wait_prev) * 1e-3
                cpu_prev = probe.cpu_ns
                wait_prev = probe.wait_ns
            k += 1
            deadline += period_s
    finally:
        gc.enable()
        probe.close()
    return BareResult(lateness, cpu_us, wait_us, missed, deadline_mono, wake_mono)


def _child(
    period_s: float, ticks: int, go: Event, conn: Connection, fifo: int, cpus: frozenset[int]
) -> None:
    set_fifo(fifo)
    if cpus:
        os.sched_setaffinity(0, cpus)
    conn.send(tuple(bare_loop(period_s, ticks, go)))
    conn.close()


class BareLoopProcess:
    """A bare loop in a spawned process that starts when :meth:`go` is called."""

    def __init__(
        self, period_s: float, duration_s: float, fifo: int = 0, cpus: frozenset[int] = frozenset()
    ) -> None:
        """Spawn the process (it waits for :meth:`go`; pinned to ``cpus`` if given). Not for
        the tick."""
        ctx = mp.get_context("spawn")
        self._go = ctx.Event()
        self._recv, send = ctx.Pipe(duplex=False)
        ticks = max(1, round(duration_s / period_s))
        self._proc: BaseProcess = ctx.Process(
            target=_child,
            args=(period_s, ticks, self._go, send, fifo, cpus),
            name="bare-loop",
            daemon=True,
        )
        self._proc.start()
        send.close()

    def go(self) -> None:
        """Start the loop now."""
        self._go.set()

    def result(self, timeout_s: float = 600.0) -> BareResult:
        """Wait for the loop's result."""
        if not self._recv.poll(timeout_s):
            self._proc.kill()
            raise TimeoutError("bare loop did not finish")
        result = BareResult(*self._recv.recv())
        self._proc.join(5.0)
        return result


def start_process(
    period_s: float, duration_s: float, fifo: int = 0, cpus: frozenset[int] = frozenset()
) -> BareLoopProcess:
    """Spawn a bare loop of ``duration_s`` (call ``.go()`` to start it, ``.result()`` after);
    ``fifo`` > 0: under SCHED_FIFO at that priority; ``cpus``: pinned to them."""
    return BareLoopProcess(period_s, duration_s, fifo, cpus)


def main(argv: list[str] | None = None) -> int:
    """Command line: run the loop in this process and print its lateness."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--period-s", type=float, default=0.001)
    parser.add_argument("--duration-s", type=float, default=60.0)
    parser.add_argument("--json", action="store_true")
    args = parser.parse_args(argv)
    result = bare_loop(args.period_s, round(args.duration_s / args.period_s))
    emit(
        {
            "measurement": "bare_loop",
            "period_s": args.period_s,
            "duration_s": args.duration_s,
            "lateness_us": describe(result.lateness_us),
            "cpu_us": describe(result.cpu_us),
            "run_wait_us": describe(result.run_wait_us),
            "missed_periods": result.missed,
            "machine": machine(),
        },
        args.json,
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
