"""Who keeps a SCHED_FIFO thread off its CPU: a command run under the kernel's tracer.

Runs ``COMMAND`` with ftrace recording scheduler events (``sched_waking``,
``sched_switch``) on every CPU, then reports, for every thread that ran under SCHED_FIFO
or SCHED_RR during the command (with ``--every-class``, every thread woken at least
``--min-wake-ups`` times): its wake-up latencies (from the kernel waking it while it
slept to the instant it got its CPU) as p50 / p99 / p99.9 / max, and for each wake-up later
than ``--threshold-us`` the *culprit*: the task the CPU switched away from to run it, with
that task's priority and state. A culprit in state ``R+`` was preempted as soon as it
reached a preemption point: on a kernel built without full preemption (``PREEMPT_NONE``,
``PREEMPT_VOLUNTARY``) a task inside the kernel, a kernel thread above all, keeps the CPU
until then whatever the waiting thread's priority.

    .venv/bin/python bench/wakeup_culprits.py [--threshold-us 150] [--json] [--keep-trace F] \
        -- COMMAND...
    .venv/bin/python bench/wakeup_culprits.py -- tools/run-realtime-smoke -q -k 5_s_hold

Needs root and a mounted tracefs (``/sys/kernel/tracing``); the tracer's settings are put
back afterwards (events off, default buffer). Only the tracer's timestamps are used, so
the command's own timing is not read; the tracing itself costs a few per cent of CPU.
"""

from __future__ import annotations

import argparse
import contextlib
import re
import shutil
import subprocess
import sys
import tempfile
from collections import Counter
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path

from _loop_common import emit, machine

TRACEFS = Path("/sys/kernel/tracing")
EVENTS = ("sched/sched_waking", "sched/sched_switch")
BUFFER_KB = 65536
"""Per CPU: room for a few tens of seconds of scheduler events at 1 kHz."""
FIFO_KERNEL_PRIO_MAX = 98
"""``prio`` in sched_switch: 0-98 for SCHED_FIFO/RR (99 - rt priority), 100-139 for others."""

_LINE = re.compile(r"^\s*(.+?)-(\d+)\s+\[(\d+)\]\s+\S+\s+([\d.]+): (\w+): (.*)$")
_SWITCH = re.compile(
    r"prev_comm=(.*) prev_pid=(\d+) prev_prio=(\d+) prev_state=(\S+) ==> "
    r"next_comm=(.*) next_pid=(\d+) next_prio=(\d+)"
)
_WAKING = re.compile(r"comm=(.*) pid=(\d+) prio=(\d+)")


@dataclass
class ThreadWakeUps:
    """Wake-ups of one thread while it ran at a real-time priority."""

    name: str
    latencies_s: list[float] = field(default_factory=list)
    culprits: Counter[str] = field(default_factory=Counter)
    worst_s: dict[str, float] = field(default_factory=dict)
    cpus: Counter[int] = field(default_factory=Counter)


def _write(path: Path, value: str) -> None:
    path.write_text(value)


@contextlib.contextmanager
def tracing(out: Path) -> Iterator[None]:
    """ftrace on with the scheduler events while the body runs; the trace is then copied
    to ``out``. Puts the tracer back as it found it (events off, its buffer and clock)."""
    if not (TRACEFS / "trace").exists():
        sys.exit(f"wakeup_culprits: no tracefs at {TRACEFS} (mount -t tracefs none {TRACEFS})")
    buffer_kb = (TRACEFS / "buffer_size_kb").read_text().split()[0]
    clock = re.search(r"\[(\w+)\]", (TRACEFS / "trace_clock").read_text())
    _write(TRACEFS / "tracing_on", "0")
    _write(TRACEFS / "trace", "")
    _write(TRACEFS / "trace_clock", "mono")
    _write(TRACEFS / "buffer_size_kb", str(BUFFER_KB))
    for event in EVENTS:
        _write(TRACEFS / "events" / event / "enable", "1")
    try:
        _write(TRACEFS / "tracing_on", "1")
        yield
    finally:
        _write(TRACEFS / "tracing_on", "0")
        with out.open("w") as sink, (TRACEFS / "trace").open() as source:
            for line in source:
                sink.write(line)
        for event in EVENTS:
            _write(TRACEFS / "events" / event / "enable", "0")
        _write(TRACEFS / "trace", "")
        _write(TRACEFS / "buffer_size_kb", buffer_kb)
        if clock is not None:
            _write(TRACEFS / "trace_clock", clock[1])


def analyse(
    trace: Path, threshold_s: float, *, every_class: bool = False
) -> dict[int, ThreadWakeUps]:
    """Per real-time thread (by tid; with ``every_class``, per thread of any scheduling
    class): its wake-up latencies and the culprits of the late ones, from a text trace of
    sched_waking and sched_switch."""
    threads: dict[int, ThreadWakeUps] = {}
    asleep: set[int] = set()
    woken_at: dict[int, float] = {}
    with trace.open(errors="replace") as lines:
        for line in lines:
            m = _LINE.match(line)
            if m is None:
                continue
            t, event, detail = float(m[4]), m[5], m[6]
            if event == "sched_waking":
                w = _WAKING.search(detail)
                if w is not None and int(w[2]) in asleep and int(w[2]) not in woken_at:
                    woken_at[int(w[2])] = t
                continue
            if event != "sched_switch":
                continue
            s = _SWITCH.search(detail)
            if s is None:
                continue
            prev_pid, prev_state, next_pid = int(s[2]), s[4], int(s[6])
            if prev_state.startswith(("S", "D")):
                asleep.add(prev_pid)  # it sleeps: its next waking starts a wake-up
            else:
                asleep.discard(prev_pid)  # preempted: runnable, not asleep
            woken_at.pop(prev_pid, None)
            asleep.discard(next_pid)
            start = woken_at.pop(next_pid, None)
            if start is None or (not every_class and int(s[7]) > FIFO_KERNEL_PRIO_MAX):
                continue
            thread = threads.setdefault(next_pid, ThreadWakeUps(s[5]))
            thread.cpus[int(m[3])] += 1
            latency = t - start
            thread.latencies_s.append(latency)
            if latency > threshold_s:
                culprit = f"{s[1]} (prio {s[3]}, {prev_state})"
                thread.culprits[culprit] += 1
                thread.worst_s[culprit] = max(thread.worst_s.get(culprit, 0.0), latency)
    return threads


def _percentile_us(sorted_s: list[float], q: float) -> float:
    return round(sorted_s[min(len(sorted_s) - 1, int(q * len(sorted_s)))] * 1e6, 1)


def report(
    threads: dict[int, ThreadWakeUps], threshold_s: float, min_wake_ups: int = 100
) -> list[dict[str, object]]:
    """One record per thread with at least ``min_wake_ups`` wake-ups, most first."""
    out: list[dict[str, object]] = []
    for tid, thread in sorted(threads.items(), key=lambda kv: -len(kv[1].latencies_s)):
        lat = sorted(thread.latencies_s)
        if len(lat) < min_wake_ups:
            continue
        out.append(
            {
                "measurement": "wake-up culprits",
                "tid": tid,
                "comm": thread.name,
                "cpus": dict(thread.cpus),
                "wake_ups": len(lat),
                "latency_us": {
                    "p50": _percentile_us(lat, 0.5),
                    "p99": _percentile_us(lat, 0.99),
                    "p99.9": _percentile_us(lat, 0.999),
                    "max": round(lat[-1] * 1e6, 1),
                },
                "threshold_us": round(threshold_s * 1e6),
                "late": sum(thread.culprits.values()),
                "culprits": [
                    {"task": k, "count": n, "worst_us": round(thread.worst_s[k] * 1e6)}
                    for k, n in thread.culprits.most_common()
                ],
            }
        )
    return out


def _print_text(records: list[dict[str, object]]) -> None:
    for r in records:
        lat = r["latency_us"]
        print(
            f"tid {r['tid']} ({r['comm']}, CPUs {r['cpus']}): {r['wake_ups']} wake-ups, "
            f"latency {lat} µs; {r['late']} later than {r['threshold_us']} µs:"
        )
        culprits = r["culprits"]
        assert isinstance(culprits, list)
        for c in culprits:
            print(f"    {c['count']:5d}  worst {c['worst_us']:6d} µs  {c['task']}")


def main(argv: list[str] | None = None) -> int:
    """Run the command under the tracer and report; exit with the command's status."""
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--threshold-us", type=float, default=150.0, help="late wake-up (µs)")
    parser.add_argument(
        "--every-class",
        action="store_true",
        help="also SCHED_OTHER threads (those with at least --min-wake-ups wake-ups)",
    )
    parser.add_argument("--min-wake-ups", type=int, default=100, help="threads reported")
    parser.add_argument("--json", action="store_true", help="one JSON line per thread")
    parser.add_argument(
        "--keep-trace", type=Path, default=None, help="also copy the raw trace to this file"
    )
    parser.add_argument("command", nargs=argparse.REMAINDER, help="-- COMMAND [ARGS...]")
    args = parser.parse_args(argv)
    command = args.command[1:] if args.command[:1] == ["--"] else args.command
    if not command:
        parser.error("give the command to trace after --")
    threshold_s = args.threshold_us * 1e-6
    with tempfile.TemporaryDirectory(prefix="wakeup-culprits-") as tmp:
        trace = Path(tmp) / "trace.txt"
        with tracing(trace):
            status = subprocess.call(command)
        if args.keep_trace is not None:
            shutil.copyfile(trace, args.keep_trace)
        threads = analyse(trace, threshold_s, every_class=args.every_class)
        records = report(threads, threshold_s, args.min_wake_ups)
    if args.json:
        for r in records:
            emit(
                {**r, "command": " ".join(command), "command_status": status, **machine()},
                as_json=True,
            )
    else:
        _print_text(records)
    return status


if __name__ == "__main__":
    sys.exit(main())
