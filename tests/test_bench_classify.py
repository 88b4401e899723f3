"""The benchmark's attribution of missed deadlines (bench/_loop_common.classify_misses).

Synthetic timing columns, one tick per case, so each rule is checked on its own: a late
wake-up after a tick that ended in time is the machine's; an overrun covered by the tick
thread's run-queue wait is the machine's; one covered (less a period) by a concurrent
bare loop being held up is the machine's; anything else is the loop's own, compute or
I/O. The benchmark's claim "no missed deadline of our own" rests on these rules.
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "bench"))

from _loop_common import Stalls, classify_misses

PERIOD_US = 1000.0


def _timing(
    slack_us: float,
    run_wait_us: float,
    compute_us: float = 10.0,
    feedback_us: float = 500.0,
) -> dict[str, np.ndarray]:
    """Two ticks: tick 0 with the given span, tick 1 woke late (one period missed)."""
    return {
        "overruns": np.array([0.0, 1.0]),
        "slack_us": np.array([slack_us, 300.0]),
        "compute_us": np.array([compute_us, 10.0]),
        "feedback_latency_us": np.array([feedback_us, 500.0]),
        "lateness_us": np.array([0.0, 100.0]),
        "cpu_us": np.array([100.0, 100.0]),
        "run_wait_us": np.array([run_wait_us, 0.0]),
    }


def _counts(result: dict[str, object]) -> tuple[object, ...]:
    keys = ("machine", "machine_run_queue", "machine_stall", "compute", "io")
    return tuple(result[k] for k in keys)


def test_late_wake_up_after_a_tick_in_time_is_the_machine() -> None:
    assert _counts(classify_misses(_timing(200.0, 0.0), PERIOD_US)) == (1, 0, 0, 0, 0)


def test_overrun_covered_by_run_queue_wait_is_the_machine() -> None:
    assert _counts(classify_misses(_timing(-5000.0, 5000.0), PERIOD_US)) == (0, 1, 0, 0, 0)


def test_overrun_not_covered_is_own_io_or_compute() -> None:
    io = classify_misses(_timing(-5000.0, 4999.0), PERIOD_US)
    assert _counts(io) == (0, 0, 0, 0, 1)
    examples = io["own_examples"]
    assert isinstance(examples, list)
    assert examples[0]["run_wait_us"] == pytest.approx(4999.0)
    compute = classify_misses(_timing(-5000.0, 0.0, compute_us=5500.0), PERIOD_US)
    assert _counts(compute) == (0, 0, 0, 1, 0)


def test_missing_schedstat_credits_nothing_to_the_machine() -> None:
    assert _counts(classify_misses(_timing(-5000.0, float("nan")), PERIOD_US)) == (0, 0, 0, 0, 1)


def test_overrun_during_a_bare_loop_stall_is_the_machine() -> None:
    timing = _timing(-5000.0, 0.0)
    sync_mono_s = np.array([100.0, 100.007])
    # Tick 0: SYNC at 100 s, ends at 100 s + (T − late − slack) = 100.006 s; its overrun
    # interval is [100.001, 100.006].
    held = Stalls(np.array([100.0015]), np.array([100.0060]))  # 4.5 ms of the 5 ms
    result = classify_misses(timing, PERIOD_US, sync_mono_s, held)
    assert _counts(result) == (0, 0, 1, 0, 0)
    short = Stalls(np.array([100.0030]), np.array([100.0060]))  # 3 ms: 2 ms uncovered
    result = classify_misses(timing, PERIOD_US, sync_mono_s, short)
    assert _counts(result) == (0, 0, 0, 0, 1)
    examples = result["own_examples"]
    assert isinstance(examples, list)
    assert examples[0]["bare_held_us"] == pytest.approx(3000.0, abs=0.5)


def test_stall_overlap() -> None:
    stalls = Stalls(np.array([3.0, 1.0, 5.0]), np.array([4.0, 2.0, 5.5]))
    assert stalls.overlap_s(0.0, 10.0) == pytest.approx(2.5)
    assert stalls.overlap_s(1.5, 3.5) == pytest.approx(1.0)
    assert stalls.overlap_s(2.0, 3.0) == pytest.approx(0.0)
    assert stalls.overlap_s(5.2, 5.3) == pytest.approx(0.1)
