"""The wake-up attribution of bench/wakeup_culprits.py, on a synthetic scheduler trace.

A real-time thread's wake-up runs from a ``sched_waking`` while it sleeps to the
``sched_switch`` that gives it its CPU; a wake-up later than the threshold is charged to
the task switched away from. A waking while the thread still runs (a spurious one) starts
nothing, and threads outside SCHED_FIFO/RR are not reported.
"""

from __future__ import annotations

import sys
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "bench"))

from wakeup_culprits import analyse, report

TICK = 4242
"""The real-time thread of the trace (kernel prio 19: SCHED_FIFO 80)."""


def _switch(t: float, cpu: int, prev: tuple[str, int, int, str], nxt: tuple[str, int, int]) -> str:
    p_comm, p_pid, p_prio, p_state = prev
    n_comm, n_pid, n_prio = nxt
    return (
        f"          {p_comm}-{p_pid}   [{cpu:03d}] d..2.  {t:.6f}: sched_switch: "
        f"prev_comm={p_comm} prev_pid={p_pid} prev_prio={p_prio} prev_state={p_state} ==> "
        f"next_comm={n_comm} next_pid={n_pid} next_prio={n_prio}"
    )


def _waking(t: float, cpu: int, pid: int, prio: int) -> str:
    return (
        f"          <idle>-0       [{cpu:03d}] dNh2.  {t:.6f}: sched_waking: "
        f"comm=python pid={pid} prio={prio} target_cpu={cpu:03d}"
    )


def _cycle(t: float, latency_s: float, culprit: tuple[str, int, int, str]) -> list[str]:
    """The tick sleeps, is woken, and gets its CPU ``latency_s`` later from ``culprit``."""
    c_comm, c_pid, c_prio, _ = culprit
    return [
        _switch(t, 1, ("python", TICK, 19, "S"), (c_comm, c_pid, c_prio)),
        _waking(t + 100e-6, 1, TICK, 19),
        _switch(t + 100e-6 + latency_s, 1, culprit, ("python", TICK, 19)),
    ]


def _trace(tmp_path: Path, lines: list[str]) -> Path:
    path = tmp_path / "trace.txt"
    path.write_text("# tracer: nop\n#\n" + "\n".join(lines) + "\n")
    return path


def test_a_late_wake_up_is_charged_to_the_task_that_held_the_cpu(tmp_path: Path) -> None:
    lines: list[str] = []
    t = 100.0
    for _ in range(120):  # on time: the idle task gives the CPU up at once
        lines += _cycle(t, 5e-6, ("swapper/1", 0, 120, "R"))
        t += 1e-3
    lines += _cycle(t, 400e-6, ("kdamond.0", 344, 120, "R+"))
    threads = analyse(_trace(tmp_path, lines), 150e-6)
    tick = threads[TICK]
    assert len(tick.latencies_s) == 121
    assert max(tick.latencies_s) == pytest.approx(400e-6, abs=1e-6)
    assert tick.culprits == {"kdamond.0 (prio 120, R+)": 1}
    (record,) = report(threads, 150e-6)
    assert record["tid"] == TICK
    assert record["late"] == 1
    assert record["cpus"] == {1: 121}


def test_a_waking_while_running_and_other_classes_are_not_counted(tmp_path: Path) -> None:
    lines = [
        _waking(10.0, 1, TICK, 19),  # spurious: the tick has not slept yet in this trace
        _switch(10.001, 1, ("swapper/1", 0, 120, "R"), ("python", TICK, 19)),
        _switch(10.002, 1, ("python", TICK, 19, "R+"), ("kworker/1:0", 9, 120)),  # preempted
        _waking(10.0021, 1, TICK, 19),  # runnable, not asleep: no wake-up
        _switch(10.003, 1, ("kworker/1:0", 9, 120, "I"), ("python", TICK, 19)),
        _switch(10.004, 1, ("python", 777, 120, "S"), ("swapper/1", 0, 120)),
        _waking(10.005, 1, 777, 120),  # a SCHED_OTHER thread
        _switch(10.009, 1, ("swapper/1", 0, 120, "R"), ("python", 777, 120)),
    ]
    threads = analyse(_trace(tmp_path, lines), 150e-6)
    assert TICK not in threads
    assert 777 not in threads
