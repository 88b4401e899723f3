"""The tick thread's schedstat probe: parsing, CPU time and run-queue wait as measured.

The run-queue test makes real contention: this thread and two busy child processes are
pinned to one CPU, so the kernel must queue this thread behind them while it spins.
"""

from __future__ import annotations

import multiprocessing as mp
import os
import time
from pathlib import Path

import pytest

from daemon.sched_probe import SCHEDSTAT_PATH, ThreadSchedProbe

needs_schedstat = pytest.mark.skipif(
    not Path(SCHEDSTAT_PATH).exists(), reason="the kernel has no per-thread schedstat"
)


def test_parses_the_two_counters(tmp_path: Path) -> None:
    fake = tmp_path / "schedstat"
    fake.write_text("123456789 4242 17\n")
    probe = ThreadSchedProbe()
    assert probe.open(str(fake))
    assert (probe.cpu_ns, probe.wait_ns) == (123456789, 4242)
    fake.write_text("223456789 5242 18\n")  # same inode, read again from offset 0
    assert probe.sample()
    assert (probe.cpu_ns, probe.wait_ns) == (223456789, 5242)
    probe.close()
    assert not probe.available
    assert not probe.sample()


def test_a_malformed_file_is_not_available(tmp_path: Path) -> None:
    fake = tmp_path / "schedstat"
    fake.write_text("not numbers\n")
    probe = ThreadSchedProbe()
    assert not probe.open(str(fake))
    assert not probe.available
    assert not probe.open(str(tmp_path / "missing"))


@needs_schedstat
def test_cpu_time_grows_with_work_not_with_sleep() -> None:
    probe = ThreadSchedProbe()
    assert probe.open()
    cpu0 = probe.cpu_ns
    time.sleep(0.2)
    assert probe.sample()
    slept_ns = probe.cpu_ns - cpu0
    cpu1 = probe.cpu_ns
    end = time.thread_time() + 0.1
    while time.thread_time() < end:
        pass
    assert probe.sample()
    busy_ns = probe.cpu_ns - cpu1
    probe.close()
    assert slept_ns < 20e6
    assert busy_ns >= 90e6


def _spin(seconds: float, cpu: int) -> None:
    os.sched_setaffinity(0, {cpu})
    end = time.monotonic() + seconds
    while time.monotonic() < end:
        pass


@needs_schedstat
@pytest.mark.skipif(not hasattr(os, "sched_setaffinity"), reason="needs sched_setaffinity")
def test_run_queue_wait_grows_under_contention_for_the_cpu() -> None:
    before = os.sched_getaffinity(0)
    cpu = max(before)
    probe = ThreadSchedProbe()
    ctx = mp.get_context("spawn")
    hogs = [ctx.Process(target=_spin, args=(3.0, cpu)) for _ in range(2)]
    os.sched_setaffinity(0, {cpu})
    try:
        assert probe.open()
        alone_wait = probe.wait_ns
        for hog in hogs:
            hog.start()
        time.sleep(0.5)  # the children start and pin themselves
        assert probe.sample()
        wait0 = probe.wait_ns
        end = time.monotonic() + 0.6
        while time.monotonic() < end:  # runnable all along, sharing the CPU three ways
            pass
        assert probe.sample()
        waited_ns = probe.wait_ns - wait0
    finally:
        os.sched_setaffinity(0, before)
        for hog in hogs:
            hog.terminate()
            hog.join()
        probe.close()
    assert alone_wait >= 0
    # Three runnable tasks on one CPU: this thread waits about two thirds of 0.6 s.
    assert waited_ns >= 200e6, waited_ns
