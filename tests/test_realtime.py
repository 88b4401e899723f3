"""Real-time set-up: what is asked for, what is read back, refusals reported honestly.

The FIFO and affinity requests run on a throw-away thread (they apply to the calling thread
only); mlockall is process-wide, so its real call runs in a subprocess.
"""

from __future__ import annotations

import errno
import json
import os
import subprocess
import sys
import threading
from collections.abc import Callable

import pytest

from daemon.config import RealtimeConfig
from daemon.realtime import (
    TICK_TIMER_SLACK_NS,
    RealtimeReport,
    apply_tick_thread,
    thread_policy,
)
from hilcore.timer_slack import timer_slack_ns


def on_thread(fn: Callable[[], object]) -> object:
    out: list[object] = []
    t = threading.Thread(target=lambda: out.append(fn()))
    t.start()
    t.join(10.0)
    assert out, "the thread failed"
    return out[0]


def test_nothing_asked_reports_the_default_policy_and_is_complete() -> None:
    report = on_thread(lambda: apply_tick_thread(RealtimeConfig()))
    assert isinstance(report, RealtimeReport)
    assert report.policy == "SCHED_OTHER"
    assert report.priority == 0
    assert not report.fifo_obtained
    assert report.complete
    assert report.errors == {}
    assert report.cpus == tuple(sorted(os.sched_getaffinity(0)))
    meta = report.metadata()
    assert meta["policy"] == "SCHED_OTHER"
    assert all(isinstance(v, str) for v in meta.values())
    json.dumps(report.as_dict())


def test_the_tick_thread_gets_a_timer_slack_of_one_microsecond_and_only_it() -> None:
    """Under SCHED_OTHER a timed sleep may end up to the timer slack late (Linux's
    default 50 µs): the tick thread asks for 1 µs; the caller's thread keeps its own."""
    before = timer_slack_ns()
    report = on_thread(lambda: apply_tick_thread(RealtimeConfig()))
    assert isinstance(report, RealtimeReport)
    assert report.timer_slack_ns == TICK_TIMER_SLACK_NS == 1000
    assert report.as_dict()["obtained"]["timer_slack_ns"] == 1000  # type: ignore[index]
    assert report.metadata()["timer_slack_ns"] == "1000"
    assert timer_slack_ns() == before


def test_fifo_request_is_read_back_on_the_tick_thread_only() -> None:
    def run() -> tuple[RealtimeReport, tuple[str, int], tuple[str, int]]:
        report = apply_tick_thread(RealtimeConfig(sched_fifo_priority=5))
        mine = thread_policy()
        child: list[tuple[str, int]] = []
        t = threading.Thread(target=lambda: child.append(thread_policy()))
        t.start()
        t.join()
        return report, mine, child[0]

    result = on_thread(run)
    assert isinstance(result, tuple)
    report, mine, child = result
    assert (report.policy, report.priority) == mine  # the report is what the kernel says
    if report.errors:  # refused here: reported with its errno, not claimed
        assert not report.fifo_obtained
        assert not report.complete
        assert report.errors["sched_fifo"]
    else:
        assert report.fifo_obtained
        assert mine == ("SCHED_FIFO", 5)
        assert report.reset_on_fork
    assert child[0] == "SCHED_OTHER"  # threads it creates do not inherit FIFO
    assert thread_policy()[0] == "SCHED_OTHER"  # nor did this (the test's) thread change


def test_eperm_is_reported(monkeypatch: pytest.MonkeyPatch) -> None:
    def refuse(pid: int, policy: int, param: object) -> None:
        raise PermissionError(errno.EPERM, "Operation not permitted")

    monkeypatch.setattr(os, "sched_setscheduler", refuse)
    report = on_thread(lambda: apply_tick_thread(RealtimeConfig(sched_fifo_priority=80)))
    assert isinstance(report, RealtimeReport)
    assert report.errors["sched_fifo"].startswith("EPERM")
    assert report.policy == "SCHED_OTHER"
    assert not report.fifo_obtained
    assert not report.complete
    assert "EPERM" in report.summary()
    assert "EPERM" in report.metadata()["errors"]


def test_a_silent_refusal_is_detected_by_the_read_back(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(os, "sched_setscheduler", lambda *args: None)
    report = on_thread(lambda: apply_tick_thread(RealtimeConfig(sched_fifo_priority=80)))
    assert isinstance(report, RealtimeReport)
    assert "silently" in report.errors["sched_fifo"]
    assert not report.complete


def test_cpu_affinity_of_the_tick_thread() -> None:
    cpu = min(os.sched_getaffinity(0))
    before = os.sched_getaffinity(0)
    report = on_thread(lambda: apply_tick_thread(RealtimeConfig(cpu_affinity=(cpu,))))
    assert isinstance(report, RealtimeReport)
    assert report.cpus == (cpu,)
    assert "cpu_affinity" not in report.errors
    assert os.sched_getaffinity(0) == before  # only the tick thread was pinned


def test_mlockall_refusal_is_reported() -> None:
    report = on_thread(
        lambda: apply_tick_thread(
            RealtimeConfig(lock_memory=True), mlockall=lambda flags: errno.ENOMEM
        )
    )
    assert isinstance(report, RealtimeReport)
    assert report.errors["mlockall"].startswith("ENOMEM")
    assert not report.memory_locked
    assert not report.complete


def test_mlockall_for_real_in_a_subprocess() -> None:
    code = (
        "import json; from daemon.config import RealtimeConfig; "
        "from daemon.realtime import apply_tick_thread; "
        "r = apply_tick_thread(RealtimeConfig(lock_memory=True)); "
        "print(json.dumps([r.memory_locked, r.locked_kib, r.errors]))"
    )
    out = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, check=True, timeout=60
    )
    locked, kib, errors = json.loads(out.stdout)
    if errors:  # e.g. ENOMEM under a small RLIMIT_MEMLOCK: reported, not claimed
        assert not locked
        assert "mlockall" in errors
    else:
        assert locked
        assert kib > 0
