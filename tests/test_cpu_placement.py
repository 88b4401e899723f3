"""The daemon's helper processes and threads leave the tick's CPUs (daemon.cpu_placement).

On a kernel without full preemption a writer inside a long system call on the tick's CPU
delays the SCHED_FIFO tick's wake-up; the writer, the analysis and the job's preparation
thread must run elsewhere.
"""

from __future__ import annotations

import os
import threading
import time
from collections.abc import Callable
from pathlib import Path
from typing import TypeVar

import pytest

from daemon.cpu_placement import cpus_beside_calling_thread, leave_cpus
from daemon.job_runner import supervised
from daemon.recording import Recorder, RecordingStatus

T = TypeVar("T")

TWO_CPUS = pytest.mark.skipif(
    len(os.sched_getaffinity(0)) < 2, reason="needs two CPUs this process may use"
)


def _allowed(pid: int) -> frozenset[int]:
    return frozenset(os.sched_getaffinity(pid))


def test_nothing_to_avoid_moves_nothing() -> None:
    before = _allowed(0)
    assert leave_cpus(()) is None
    assert _allowed(0) == before


def test_avoiding_every_cpu_moves_nothing() -> None:
    before = _allowed(0)
    assert leave_cpus(range(os.cpu_count() or 1)) is None
    assert _allowed(0) == before


@TWO_CPUS
def test_the_writer_runs_off_the_cpu_it_must_avoid_even_when_started_from_it(
    tmp_path: Path,
) -> None:
    cpus = sorted(_allowed(0))
    tick_cpu = cpus[-1]
    before = _allowed(0)
    os.sched_setaffinity(0, {tick_cpu})  # as the tick thread is pinned when it starts one
    try:
        with Recorder(tmp_path / "placed.mcap", avoid_cpus=(tick_cpu,)) as rec:
            pid = rec.writer_pid
            assert pid is not None
            writer_cpus = _allowed(pid)
            rec.finish(RecordingStatus.COMPLETED)
    finally:
        os.sched_setaffinity(0, before)
    assert tick_cpu not in writer_cpus
    assert writer_cpus


def _on_thread_pinned_to(cpu: int, call: Callable[[], T]) -> T:
    """``call()`` on a new thread pinned to ``cpu`` (as the tick thread is)."""
    box: list[T] = []

    def target() -> None:
        os.sched_setaffinity(0, {cpu})
        box.append(call())

    thread = threading.Thread(target=target)
    thread.start()
    thread.join()
    return box[0]


def test_an_unpinned_thread_has_no_cpus_beside_it() -> None:
    assert cpus_beside_calling_thread() == frozenset()


@TWO_CPUS
def test_a_pinned_thread_has_the_main_threads_other_cpus_beside_it() -> None:
    cpus = _allowed(0)
    tick_cpu = max(cpus)
    assert _on_thread_pinned_to(tick_cpu, cpus_beside_calling_thread) == cpus - {tick_cpu}


class _CountingProtocol:
    """Stands in for the drives: counts the supervising exchanges."""

    def __init__(self) -> None:
        self.exchanges = 0

    def service_idle(self, _now_s: float) -> None:
        self.exchanges += 1


@TWO_CPUS
def test_the_job_preparation_runs_off_the_supervising_threads_cpu() -> None:
    tick_cpu = max(_allowed(0))
    protocol = _CountingProtocol()

    def prepare() -> frozenset[int]:
        time.sleep(0.01)  # long enough for the supervising thread to exchange
        return _allowed(0)

    def supervise() -> frozenset[int]:
        return supervised(protocol, 0.001, prepare)  # type: ignore[arg-type]

    preparation_cpus = _on_thread_pinned_to(tick_cpu, supervise)
    assert tick_cpu not in preparation_cpus
    assert preparation_cpus
    assert protocol.exchanges >= 1
