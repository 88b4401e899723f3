"""What the tick's schedstat reading costs: :meth:`daemon.sched_probe.ThreadSchedProbe.sample`.

The tick loop calls it once per tick (with a recorder on). Timed one call at a time with
``perf_counter_ns`` over ``--calls`` calls, GC disabled, next to an empty timed region
(the timer's own cost) measured in the same run, interleaved in blocks.

    .venv/bin/python bench/sched_probe_cost.py [--calls 200000] [--json]
"""

from __future__ import annotations

import argparse
import gc
import sys
import time

import numpy as np
from _loop_common import describe, emit, machine

from daemon.sched_probe import ThreadSchedProbe

BLOCK = 1000


def measure(calls: int) -> dict[str, object]:
    """Per-call cost of ``sample()`` and of an empty timed region, in µs."""
    probe = ThreadSchedProbe()
    if not probe.open():
        raise SystemExit("no per-thread schedstat on this kernel")
    clock = time.perf_counter_ns
    sample = probe.sample
    cost = np.zeros(calls)
    empty = np.zeros(calls)
    gc.disable()
    try:
        for start in range(0, calls, BLOCK):
            stop = min(calls, start + BLOCK)
            for i in range(start, stop):
                t0 = clock()
                sample()
                cost[i] = clock() - t0
            for i in range(start, stop):
                t0 = clock()
                empty[i] = clock() - t0
    finally:
        gc.enable()
        probe.close()
    per_call = describe(cost * 1e-3)
    timer = describe(empty * 1e-3)
    return {
        "measurement": "sched_probe_sample",
        "calls": calls,
        "sample_us": per_call,
        "empty_timed_region_us": timer,
        "sample_minus_timer_p50_us": round(per_call["p50"] - timer["p50"], 2),
        "machine": machine(),
    }


def main(argv: list[str] | None = None) -> int:
    """Command line."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--calls", type=int, default=200_000)
    parser.add_argument("--json", action="store_true")
    args = parser.parse_args(argv)
    emit(measure(args.calls), args.json)
    return 0


if __name__ == "__main__":
    sys.exit(main())
