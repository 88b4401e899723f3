"""How the recorder's writer process yields the CPU to the tick (daemon.recording_child's
WriterPriority, chosen by daemon.job_runner.writer_priority)."""

from __future__ import annotations

import os
import time
from pathlib import Path

import pytest

from daemon import job_runner
from daemon.config import TickClock
from daemon.recording import Recorder
from daemon.recording_child import WRITER_NICE, WriterPriority
from daemon.recording_layout import RecordingStatus

SCHED_IDLE = getattr(os, "SCHED_IDLE", 5)


def writer_threads_policies(pid: int) -> dict[int, tuple[int, int]]:
    """Every thread of process ``pid``: (scheduling policy, nice)."""
    out: dict[int, tuple[int, int]] = {}
    for task in Path(f"/proc/{pid}/task").iterdir():
        tid = int(task.name)
        fields = (task / "stat").read_text().rsplit(")", 1)[1].split()
        out[tid] = (os.sched_getscheduler(tid), int(fields[16]))  # field 19: nice
    return out


def settled_policies(rec: Recorder) -> dict[int, tuple[int, int]]:
    pid = rec.writer_pid
    assert pid is not None
    deadline = time.monotonic() + 5.0
    while True:  # the writer has said it is ready; its threads are all started by now
        policies = writer_threads_policies(pid)
        if policies or time.monotonic() > deadline:
            return policies
        time.sleep(0.01)


def test_an_idle_writer_runs_every_thread_at_sched_idle(tmp_path: Path) -> None:
    rec = Recorder(tmp_path / "idle.mcap", writer_priority=WriterPriority.IDLE)
    try:
        policies = settled_policies(rec)
        assert policies
        assert {policy for policy, _nice in policies.values()} == {SCHED_IDLE}, policies
    finally:
        rec.finish(RecordingStatus.COMPLETED)


def test_a_nice_writer_stays_sched_other_at_nice_plus_ten(tmp_path: Path) -> None:
    ours = os.getpriority(os.PRIO_PROCESS, 0)
    rec = Recorder(tmp_path / "nice.mcap", writer_priority=WriterPriority.NICE)
    try:
        policies = settled_policies(rec)
        pid = rec.writer_pid
        assert pid is not None
        main_policy, main_nice = policies[pid]
        assert main_policy == os.SCHED_OTHER
        assert main_nice == min(19, ours + WRITER_NICE)
    finally:
        rec.finish(RecordingStatus.COMPLETED)


def test_the_writer_is_idle_beside_a_real_time_tick_under_sched_other() -> None:
    """The calling thread is the tick's: this test's thread runs SCHED_OTHER."""
    assert os.sched_getscheduler(0) == os.SCHED_OTHER
    assert job_runner.writer_priority(TickClock.REALTIME) is WriterPriority.IDLE
    assert job_runner.writer_priority(TickClock.LOCKSTEP) is WriterPriority.NICE


@pytest.mark.parametrize("policy", ["SCHED_FIFO", "SCHED_RR"])
def test_the_writer_stays_nice_beside_a_fifo_tick(
    policy: str, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setattr(job_runner, "thread_policy", lambda: (policy, 80))
    assert job_runner.writer_priority(TickClock.REALTIME) is WriterPriority.NICE
