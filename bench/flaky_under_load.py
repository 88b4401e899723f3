"""The wall-clock timing tests, run again and again beside a CPU hog (issue 11, item 9).

The host suite's tests that time real ticks on the wall clock (stalls and missed periods,
overrun budgets, feedback gaps and timeouts, the watchdog, the tick loop's real-time paths)
are run ``--runs`` times, each run a fresh ``pytest`` process, while ``--hogs`` processes
spin on the CPU for the whole time (on a 2-core machine one hog takes a whole core from
the tests). Every run's failures are collected by test id.

    python bench/flaky_under_load.py [--runs 50] [--hogs 1] [--freeze-ms 0] [--json]
                                     [-- PYTEST ARGS...]

``--freeze-ms MAX`` also holds every run's processes up at random, as a loaded VM does
(SIGSTOP, then SIGCONT after up to MAX ms, exponentially distributed with a third of MAX as
mean, every 0-0.4 s): stalls of the whole machine as the tests see them, without the CPU
load of more hogs.

Reported: runs, runs that failed, failures per test (with the first line of the reason),
the wall time per run (median, p90, max), the load average at the start and the end, and
what the machine itself stalled meanwhile: a canary process beside the runs wakes every
millisecond and notes its gaps (the longest, and how many exceeded 20, 50, 100 and
250 ms). Each run's result is also written to stderr as it ends, so that a batch cut short
still shows how far it got; SIGINT or SIGTERM ends the batch with the figures of the runs done.
Exit 0 only when no run failed.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import multiprocessing
import os
import random
import re
import signal
import statistics
import subprocess
import sys
import tempfile
import threading
import time
from collections import Counter
from pathlib import Path

from _loop_common import emit, machine

REPOSITORY_ROOT = Path(__file__).resolve().parents[1]

TIMING_TESTS: tuple[str, ...] = (
    "tests/test_daemon_faults.py",
    "tests/test_daemon_feedback_gap.py",
    "tests/test_tick_loop.py",
    "tests/test_watchdog.py",
    "tests/test_realtime.py",
)
"""The host suite's files whose tests run real ticks on the wall clock."""

_FAILED = re.compile(r"^(FAILED|ERROR) (\S+)(?: - (.*))?$")


STALL_THRESHOLDS_MS = (20, 50, 100, 250)

CANARY = """
import json, os, sys, time
stop, thresholds = sys.argv[1], [float(v) for v in sys.argv[2:]]
counts, longest, last = [0] * len(thresholds), 0.0, time.monotonic()
while not os.path.exists(stop):
    time.sleep(0.001)
    now = time.monotonic()
    gap_ms = (now - last) * 1e3
    last = now
    longest = max(longest, gap_ms)
    for i, limit in enumerate(thresholds):
        if gap_ms > limit:
            counts[i] += 1
print(json.dumps({"longest_ms": round(longest, 1), "over_ms": dict(zip(sys.argv[2:], counts))}))
"""
"""A process of its own that sleeps 1 ms at a time: its gaps beyond that are the
machine's stalls (a full run queue, the VM's steal), which hold up the tests too."""


def _run_frozen(command: list[str], env: dict[str, str], freeze_ms: float) -> tuple[int, str]:
    """Run ``command`` (its exit code and output), holding its process group up at random
    (module docstring) when ``freeze_ms`` > 0."""
    with subprocess.Popen(
        command,
        cwd=REPOSITORY_ROOT,
        env=env,
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
        start_new_session=True,
    ) as proc:
        freezer = None
        if freeze_ms > 0.0:
            freezer = threading.Thread(target=_freeze, args=(proc, freeze_ms), daemon=True)
            freezer.start()
        try:
            out, _ = proc.communicate()
        except BaseException:
            os.killpg(proc.pid, signal.SIGKILL)
            raise
        if freezer is not None:
            freezer.join()
        return proc.returncode, out


def _freeze(proc: subprocess.Popen[str], freeze_ms: float) -> None:
    rng = random.Random(proc.pid)  # noqa: S311 (when to stall a test, not a secret)
    while proc.poll() is None:
        time.sleep(rng.uniform(0.0, 0.4))
        held_s = min(rng.expovariate(3.0 / freeze_ms), freeze_ms) / 1000.0
        try:
            os.killpg(proc.pid, signal.SIGSTOP)
            time.sleep(held_s)
        except ProcessLookupError:
            return
        finally:
            with contextlib.suppress(ProcessLookupError):
                os.killpg(proc.pid, signal.SIGCONT)


def _hog() -> None:  # pragma: no cover (a child process that only burns CPU)
    while True:
        pass


def _percentile(values: list[float], q: float) -> float:
    ordered = sorted(values)
    return ordered[min(len(ordered) - 1, round(q * (len(ordered) - 1)))]


def main() -> int:
    """Run the selection ``--runs`` times beside the hogs (module docstring)."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--runs", type=int, default=50, help="pytest runs (default: 50)")
    parser.add_argument("--hogs", type=int, default=1, help="busy processes (default: 1)")
    parser.add_argument(
        "--freeze-ms",
        type=float,
        default=0.0,
        help="also hold each run up at random for up to this many ms (default: 0, off)",
    )
    parser.add_argument("--json", action="store_true", help="print the figures as JSON")
    parser.add_argument("pytest_args", nargs="*", help="instead of the timing tests")
    args = parser.parse_args()
    selection = args.pytest_args or [*TIMING_TESTS, "-m", "not socketcan"]
    command = [
        sys.executable,
        "-m",
        "pytest",
        "-q",
        "-rfE",
        "--tb=line",
        "-p",
        "no:cacheprovider",
        *selection,
    ]
    # pytest cuts the summary's reasons to the terminal's width: make it wide.
    env = dict(os.environ, COLUMNS="1000")
    hogs = [multiprocessing.Process(target=_hog, daemon=True) for _ in range(args.hogs)]
    for hog in hogs:
        hog.start()
    stop_file = Path(tempfile.mkdtemp(prefix="flaky-canary-")) / "stop"
    canary = subprocess.Popen(
        [sys.executable, "-c", CANARY, str(stop_file), *map(str, STALL_THRESHOLDS_MS)],
        stdout=subprocess.PIPE,
        text=True,
    )
    load_start = os.getloadavg()
    failures: Counter[str] = Counter()
    reasons: dict[str, str] = {}
    failed_runs = 0
    wall_s: list[float] = []
    passed_per_run: list[int] = []
    interrupted = False
    # also when started in the background, where a shell leaves SIGINT ignored
    signal.signal(signal.SIGINT, signal.default_int_handler)
    signal.signal(signal.SIGTERM, signal.default_int_handler)
    try:
        for run in range(args.runs):
            t0 = time.monotonic()
            returncode, stdout = _run_frozen(command, env, args.freeze_ms)
            wall_s.append(time.monotonic() - t0)
            passed = re.search(r"(\d+) passed", stdout)
            passed_per_run.append(int(passed.group(1)) if passed else 0)
            if returncode != 0:
                failed_runs += 1
                found = False
                for line in stdout.splitlines():
                    m = _FAILED.match(line)
                    if m:
                        found = True
                        failures[m.group(2)] += 1
                        reasons.setdefault(m.group(2), (m.group(3) or "")[:400])
                if not found:
                    failures[f"(run {run}: exit {returncode})"] += 1
                    reasons.setdefault(f"(run {run}: exit {returncode})", stdout[-300:])
            print(
                f"run {run + 1}/{args.runs}: exit {returncode}, {passed_per_run[-1]} passed,"
                f" {wall_s[-1]:.0f} s; {failed_runs} runs failed so far",
                file=sys.stderr,
                flush=True,
            )
    except KeyboardInterrupt:  # SIGINT, SIGTERM: report the runs done (the one under way is lost)
        interrupted = True
    finally:
        for hog in hogs:
            hog.kill()
        stop_file.touch()
        canary_out, _ = canary.communicate(timeout=30.0)
        stop_file.unlink()
        stop_file.parent.rmdir()
    result = {
        "measurement": "timing tests beside a CPU hog",
        "runs": len(wall_s),
        "runs_asked": args.runs,
        "interrupted": interrupted,
        "hogs": args.hogs,
        "freeze_ms": args.freeze_ms,
        "selection": selection,
        "tests_passed_per_run": sorted(set(passed_per_run)),
        "failed_runs": failed_runs,
        "failures": {k: {"count": v, "reason": reasons[k]} for k, v in failures.items()},
        "run_wall_s": {
            "median": statistics.median(wall_s),
            "p90": _percentile(wall_s, 0.9),
            "max": max(wall_s),
        }
        if wall_s
        else {},
        "load_average_start": load_start,
        "load_average_end": os.getloadavg(),
        "machine_stalls_beside": json.loads(canary_out),
        "machine": machine(),
    }
    emit(result, args.json)
    return 0 if failed_runs == 0 else 1


if __name__ == "__main__":
    sys.exit(main())
