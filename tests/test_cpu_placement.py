"""The daemon's helper processes leave the tick's CPUs (daemon.cpu_placement).

On a kernel without full preemption a writer inside a long system call on the tick's CPU
delays the SCHED_FIFO tick's wake-up; the writer and the analysis must run elsewhere.
"""

from __future__ import annotations

import os
from pathlib import Path

import pytest

from daemon.cpu_placement import leave_cpus
from daemon.recording import Recorder, RecordingStatus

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
