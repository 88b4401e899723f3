"""Shared helpers of the daemon loop benchmarks (``bench/daemon_loop.py`` and friends).

Statistics (percentiles by nearest rank), the benchmark sites (a copy of the default site
with the wall clock and the emulator in real-time mode), long hold jobs, an in-memory
recorder (the tick's recording path without the writer thread, for "recorder off"
conditions), resident memory from ``/proc/self/status``, and output (``--json``: one JSON
line per measurement; human text otherwise). Nothing here is called inside the tick
except :class:`MemoryRecorder`'s ``tick_slot``/``commit_tick``.
"""

from __future__ import annotations

import gc
import json
import math
import os
import platform
import sys
import threading
import time
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import cast

import numpy as np

from daemon.config import SiteConfig, default_site_data, parse_site
from daemon.config_job import JobConfig, parse_job
from daemon.job_build import BuiltJob, build_job
from daemon.job_runner import supervised, writer_priority
from daemon.recording import Recorder
from daemon.recording_layout import (
    COMPUTE_US,
    CPU_US,
    FEEDBACK_LATENCY_US,
    LATENESS_US,
    METADATA_JOB,
    OVERRUNS,
    RUN_WAIT_US,
    SLACK_US,
    TICK,
    TICK_WIDTH,
    LogLevel,
    RecordingStatus,
)
from daemon.recording_shm import CAN_SLOT
from daemon.tick_loop import JobOutcome
from smdob_hil.embedded import Session

MCAST_GROUP = "239.74.163.2"
"""IPv4 multicast group of the udp_multicast runs (inside tools/netns-run)."""

PERCENTILES = (50.0, 99.0, 99.9)


def percentile(sorted_values: np.ndarray, p: float) -> float:
    """The p-th percentile (nearest rank) of an ascending array (NaN if empty)."""
    n = len(sorted_values)
    if n == 0:
        return math.nan
    idx = min(n - 1, max(0, math.ceil(p / 100.0 * n) - 1))
    return float(sorted_values[idx])


def describe(values: np.ndarray) -> dict[str, float]:
    """p50, p99, p99.9 and max of ``values`` (finite values only), rounded to 0.1."""
    v = np.sort(np.asarray(values, dtype=np.float64)[np.isfinite(values)])
    out = {f"p{p:g}": round(percentile(v, p), 1) for p in PERCENTILES}
    out["max"] = round(float(v[-1]), 1) if len(v) else math.nan
    out["n"] = len(v)
    return out


def cpu_seconds() -> dict[str, float]:
    """The machine's cumulative CPU time by kind (``/proc/stat``, all CPUs, seconds):
    ``busy`` (user, nice, system, irq, softirq), ``idle`` and ``steal`` (time the
    hypervisor ran something else while a virtual CPU wanted to run). Empty where
    ``/proc/stat`` is missing. Subtract two readings for a run's share."""
    try:
        first = Path("/proc/stat").read_text().splitlines()[0].split()
    except (OSError, IndexError):
        return {}
    ticks = [int(v) for v in first[1:]]
    hz = float(os.sysconf("SC_CLK_TCK"))
    user, nice, system, idle, iowait, irq, softirq, steal = (ticks + [0] * 8)[:8]
    return {
        "busy": (user + nice + system + irq + softirq) / hz,
        "idle": (idle + iowait) / hz,
        "steal": steal / hz,
    }


def cpu_share(before: Mapping[str, float], after: Mapping[str, float]) -> dict[str, float]:
    """Seconds of each kind between two :func:`cpu_seconds` readings (summed over CPUs)."""
    return {k: round(after[k] - before[k], 2) for k in before if k in after}


def machine() -> dict[str, object]:
    """What the numbers were measured on."""
    return {
        "python": platform.python_version(),
        "machine": platform.machine(),
        "cpus": os.cpu_count(),
        "kernel": platform.release(),
    }


def bench_site(
    *,
    interface: str = "virtual",
    channel: str = "smdob",
    clock: str = "realtime",
    emulator_timing: str = "realtime",
    options: Mapping[str, object] | None = None,
    generous_overrun_budget: bool = True,
    feedback_deadline_fraction: float = 0.5,
    tick_cpus: tuple[int, ...] = (),
) -> SiteConfig:
    """A copy of the default site with ``tick.clock``, ``emulator.timing`` and the bus set.

    ``generous_overrun_budget`` raises the overrun budget and the drives' RPDO timeout
    (20 -> 200 ms) and heartbeat consumer timeout (150 -> 1000 ms), so that a benchmark
    job on a noisy shared machine runs to its end instead of faulting on the first stall
    (misses are still counted and classified); the job length limit is raised to 1 h.
    ``tick_cpus``: the tick thread's ``realtime.cpu_affinity`` (default: the site's).
    """
    data = default_site_data()
    bus = dict(data["bus"])
    bus["interface"] = interface
    bus["channel"] = channel
    bus["options"] = dict(options or {})
    data["bus"] = bus
    tick = dict(data["tick"])
    tick["clock"] = clock
    tick["feedback_deadline_fraction"] = feedback_deadline_fraction
    data["tick"] = tick
    data["emulator"] = {"timing": emulator_timing}
    data["job_limits"] = {"max_duration_s": 3600.0}
    if tick_cpus:
        data["realtime"] = {**dict(data.get("realtime") or {}), "cpu_affinity": list(tick_cpus)}
    if generous_overrun_budget:
        data["overrun"] = {
            "max_consecutive_misses": 1_000_000,
            "max_misses_per_s": 1_000_000,
            "max_feedback_timeouts": 1_000_000,
        }
        protocol = dict(data["protocol"])
        protocol["rpdo_timeout_ms"] = 200
        protocol["heartbeat_consumer_timeout_ms"] = 1000
        data["protocol"] = protocol
    return parse_site(data, f"<bench site: {interface} {clock}>")


_CONTROLLER: dict[str, object] = {
    "k0": [10, 10],
    "k1": [0.02, 0.06],
    "velocity_filter_cutoff_rad_s": 200,
}


def hold_job(site: SiteConfig, duration_s: float, *, smdob: bool = True) -> JobConfig:
    """Hold the hanging posture for ``duration_s``, with SMDOB (eq. (26)) or without.

    Hanging is the arm's stable rest, so jobs can follow one another in one session (a
    step job leaves the arm at its target, and the next job's zero-torque spin-up lets it
    fall from there).
    """
    data = {
        "name": "bench_hold",
        "duration_s": duration_s,
        "trajectory": {"kind": "hold", "q": ["-pi/2", 0]},
        "controller": _CONTROLLER,
        "observer": _SMDOB if smdob else {"kind": "none"},
    }
    return parse_job(data, "<bench hold job>", site)


def step_job(site: SiteConfig, duration_s: float) -> JobConfig:
    """The paper's step with SMDOB and eq. (26) (``step_smdob_adaptive``), ``duration_s`` long.

    Only the first job of a session (it starts from the hanging rest).
    """
    data = {
        "name": "bench_step",
        "duration_s": duration_s,
        "trajectory": {"kind": "step", "q0": ["-pi/2", 0], "q_target": ["-pi/2 + 1", 1]},
        "controller": _CONTROLLER,
        "observer": _SMDOB,
    }
    return parse_job(data, "<bench step job>", site)


_SMDOB: dict[str, object] = {
    "kind": "smdob",
    "gains": "adaptive",
    "ks0": [0, 0],
    "lambda": [10, 10],
    "eta": [0.12, 0.12],
    "mu": [0.15, 0.05],
    "poles": -30,
    "q_scale": 1000,
    "omega0_rad_s": "20*pi",
    "estimate_filter_cutoff_rad_s": 200,
    "prediction": True,
    "switching": "discrete_equivalent",
}


def run_bench_job(
    sess: Session,
    job: JobConfig,
    results_dir: Path | None,
    *,
    recorder: Recorder | MemoryRecorder | None = None,
    on_start: Callable[[], None] | None = None,
) -> tuple[JobOutcome, Recorder | MemoryRecorder | None]:
    """Run ``job`` as a daemon would: the drives supervised by this thread
    (:func:`daemon.job_runner.supervised`) while a helper builds the job and opens the
    recorder; the heap frozen; then the tick loop on this thread.

    ``results_dir`` set: a :class:`Recorder` writes ``results_dir/<name>.mcap``;
    ``recorder`` given: that one; neither: no recording. ``on_start`` is called just
    before the first tick (to start a concurrent bare loop). Not for the tick.
    """
    proto = sess.drives.protocol
    site = sess.drives.site
    period = site.tick.period_s
    priority = writer_priority(site.tick.clock)  # this thread is the tick's

    def prepare() -> tuple[BuiltJob, Recorder | MemoryRecorder | None]:
        built = build_job(job, site, (proto.positions_rad[0], proto.positions_rad[1]))
        rec = recorder
        if rec is None and results_dir is not None:
            rec = Recorder(
                results_dir / f"{job.name}.mcap",
                {METADATA_JOB: {"name": job.name}},
                # as daemon.job_runner's recorder
                avoid_cpus=site.realtime.cpu_affinity,
                writer_priority=priority,
            )
        return built, rec

    # As the daemon does (daemon.job_runner.supervised): the preparation (scipy's observer
    # design, the recorder's start) on a helper thread, off a pinned tick thread's CPU,
    # while this thread keeps the drives supervised; a few idle exchanges first for fresh
    # positions.
    supervised(proto, period, lambda: time.sleep(0.05))
    built, rec = supervised(proto, period, prepare)
    # Whatever the loop collects before its first tick (freeze_gc) has nothing left to
    # traverse: a full collection holds the GIL for 15-30 ms here, longer than the
    # drives' 20 ms RPDO timeout. gc.freeze() itself is O(1).
    gc.freeze()
    if on_start is not None:
        on_start()
    outcome = sess.drives.loop.run_job(built, threading.Event(), cast("Recorder | None", rec))
    return outcome, rec


class MemoryRecorder:
    """The tick side of :class:`daemon.recording.Recorder` into a preallocated array.

    No writer process, no file: the "recorder off" condition that still yields the tick's
    timing. ``tick_slot``/``commit_tick`` are tick-safe (a memoryview row, an int), and
    ``record_can`` packs each frame into a preallocated ring, as the real recorder's tick
    side does.
    """

    __slots__ = ("_can", "_can_head", "_rows", "_scratch", "head", "path", "rows", "status")

    _CAN_SLOTS = 4096

    def __init__(self, max_ticks: int) -> None:
        storage = bytearray(max_ticks * TICK_WIDTH * 8)
        self.rows = np.frombuffer(storage, dtype=np.float64).reshape(max_ticks, TICK_WIDTH)
        flat: memoryview[float] = memoryview(storage).cast("d")
        self._rows = [flat[i * TICK_WIDTH : (i + 1) * TICK_WIDTH] for i in range(max_ticks)]
        self._scratch: memoryview[float] = memoryview(bytearray(TICK_WIDTH * 8)).cast("d")
        self.head = 0
        self._can = bytearray(self._CAN_SLOTS * CAN_SLOT.size)
        self._can_head = 0
        self.path = Path("<memory>")
        self.status: RecordingStatus | None = None

    def record_can(self, t_s: float, can_id: int, data: bytes | bytearray, direction: int) -> None:
        """Pack one frame into the ring (overwriting the oldest). Tick-safe."""
        slot = self._can_head & (self._CAN_SLOTS - 1)
        CAN_SLOT.pack_into(self._can, slot * CAN_SLOT.size, t_s, can_id, len(data), direction, data)
        self._can_head += 1

    def tick_slot(self) -> memoryview[float]:
        """The next row (a scratch row once full). Tick-safe."""
        return self._rows[self.head] if self.head < len(self._rows) else self._scratch

    def commit_tick(self) -> None:
        """Keep the row. Tick-safe."""
        if self.head < len(self._rows):
            self.head += 1

    def event(self, level: LogLevel, message: str, **_kw: object) -> None:
        """Events are not kept."""

    def finish(self, status: RecordingStatus, reason: str = "") -> None:
        """Remember the status."""
        self.status = status

    def timing(self) -> dict[str, np.ndarray]:
        """The recorded timing columns, as ``read_recording(...).timing`` names them."""
        r = self.rows[: self.head]
        return {
            "tick": r[:, TICK],
            "lateness_us": r[:, LATENESS_US],
            "feedback_latency_us": r[:, FEEDBACK_LATENCY_US],
            "compute_us": r[:, COMPUTE_US],
            "slack_us": r[:, SLACK_US],
            "overruns": r[:, OVERRUNS],
            "cpu_us": r[:, CPU_US],
            "run_wait_us": r[:, RUN_WAIT_US],
        }


class Stalls:
    """Intervals of ``time.monotonic`` during which another process (the bare loop) was
    held up: each of its wake-ups spans ``[deadline, wake]``. Sorted and disjoint."""

    def __init__(self, deadline_mono_s: np.ndarray, wake_mono_s: np.ndarray) -> None:
        order = np.argsort(deadline_mono_s)
        self.start = np.asarray(deadline_mono_s, dtype=np.float64)[order]
        self.end = np.maximum(self.start, np.asarray(wake_mono_s, dtype=np.float64)[order])

    def overlap_s(self, a: float, b: float) -> float:
        """Seconds of ``[a, b]`` inside the intervals."""
        i0 = int(np.searchsorted(self.end, a, side="right"))
        i1 = int(np.searchsorted(self.start, b, side="left"))
        if i1 <= i0:
            return 0.0
        lo = np.maximum(self.start[i0:i1], a)
        hi = np.minimum(self.end[i0:i1], b)
        return float(np.clip(hi - lo, 0.0, None).sum())


def classify_misses(
    timing: Mapping[str, np.ndarray],
    period_us: float,
    sync_mono_s: np.ndarray | None = None,
    stalls: Stalls | None = None,
) -> dict[str, object]:
    """Count missed periods and say, for each tick that woke a period or more late, why.

    A tick whose ``overruns`` count rose woke at least one period late. If the tick before
    it still had slack ≥ 0 (its read, update and write ended before this tick's deadline),
    the wake-up itself was late: ``machine`` (scheduler, another process). Otherwise the
    previous tick's own span ran past the deadline by ``-slack``: that overrun is the
    machine's (``machine_run_queue``) when the tick thread's run-queue wait in that span
    (``run_wait_us``, from its schedstat: ready to run, but the CPU was given to another
    task) covers it, since without the wait the tick would have ended in time. An overrun
    not covered is the loop's own: ``compute`` if that tick's compute exceeded its feedback
    latency, else ``io`` (the read phase: the feedback wait, or a system call that returned
    after its timeout). Without schedstat (``run_wait_us`` NaN) no overrun is credited to
    the machine. For every own miss, ``cpu_us`` and ``run_wait_us`` of its span are listed.

    With ``sync_mono_s`` (the ``time.monotonic`` of each tick's SYNC) and ``stalls`` (when
    a concurrent bare loop was held up), an overrun not covered by the run-queue wait is
    ``machine_stall`` when the bare loop, another process doing nothing, was held up for
    at least the uncovered part of the overrun interval, less one period (the whole
    machine or virtual CPU stopped; the tick thread was then neither running nor queued,
    which schedstat cannot see; the bare loop sleeps between deadlines, so up to one
    period of a stall is invisible to it). Each own miss also lists ``bare_held_us``,
    that overlap, and ``own_bare_held_fraction`` gives its distribution as a fraction of
    the uncovered overrun (near 1: a machine stall that the strict rule missed by less
    than the bare loop's wake-up gaps; near 0: nothing else was held up).
    """
    overruns = np.asarray(timing["overruns"], dtype=np.float64)
    slack = np.asarray(timing["slack_us"], dtype=np.float64)
    compute = np.asarray(timing["compute_us"], dtype=np.float64)
    feedback = np.asarray(timing["feedback_latency_us"], dtype=np.float64)
    nan = np.full(len(overruns), math.nan)
    cpu = np.asarray(timing.get("cpu_us", nan), dtype=np.float64)
    run_wait = np.asarray(timing.get("run_wait_us", nan), dtype=np.float64)
    if len(overruns) == 0:
        return {
            "missed_periods": 0,
            "late_ticks": 0,
            "machine": 0,
            "machine_run_queue": 0,
            "machine_stall": 0,
            "compute": 0,
            "io": 0,
        }
    lateness = np.asarray(timing["lateness_us"], dtype=np.float64)
    steps = np.diff(overruns, prepend=0.0)
    late_idx = np.nonzero(steps > 0)[0]
    machine_n = run_queue_n = stall_n = compute_n = io_n = 0
    worst_own: list[dict[str, float]] = []
    for i in late_idx:
        if i == 0 or slack[i - 1] >= 0.0:
            machine_n += 1
            continue
        j = i - 1
        overrun_us = -slack[j]
        if run_wait[j] >= overrun_us:  # False for NaN
            run_queue_n += 1
            continue
        held_us = math.nan
        if sync_mono_s is not None and stalls is not None:
            end_s = sync_mono_s[j] + (period_us - lateness[j] - slack[j]) * 1e-6
            held_us = stalls.overlap_s(end_s - overrun_us * 1e-6, end_s) * 1e6
            waited_us = run_wait[j] if math.isfinite(run_wait[j]) else 0.0
            # The bare loop sleeps between its deadlines: a stall shows in it only from
            # its next deadline on, so up to one period of a stall is invisible to it.
            if held_us >= overrun_us - waited_us - period_us:
                stall_n += 1
                continue
        if compute[j] > feedback[j]:
            compute_n += 1
        else:
            io_n += 1
        worst_own.append(
            {
                "tick": float(j),
                "slack_us": round(float(slack[j]), 1),
                "compute_us": round(float(compute[j]), 1),
                "feedback_latency_us": round(float(feedback[j]), 1),
                "cpu_us": round(float(cpu[j]), 1),
                "run_wait_us": round(float(run_wait[j]), 1),
                "bare_held_us": round(held_us, 1),
            }
        )
    held_fraction = np.asarray(
        [
            d["bare_held_us"] / max(1.0, -d["slack_us"] - max(0.0, d["run_wait_us"]))
            for d in worst_own
            if math.isfinite(d["bare_held_us"])
        ]
    )
    worst_own.sort(key=lambda d: d["slack_us"])
    return {
        "missed_periods": int(overruns[-1]),
        "late_ticks": len(late_idx),
        "machine": machine_n,
        "machine_run_queue": run_queue_n,
        "machine_stall": stall_n,
        "compute": compute_n,
        "io": io_n,
        "own_examples": worst_own[:5],
        "own_bare_held_fraction": {
            "p10": round(float(np.percentile(held_fraction, 10)), 2),
            "p50": round(float(np.percentile(held_fraction, 50)), 2),
            "p90": round(float(np.percentile(held_fraction, 90)), 2),
            "n": len(held_fraction),
        }
        if len(held_fraction)
        else {"n": 0},
        "period_us": period_us,
    }


def timing_summary(
    timing: Mapping[str, np.ndarray],
    period_us: float,
    sync_mono_s: np.ndarray | None = None,
    stalls: Stalls | None = None,
) -> dict[str, object]:
    """Percentiles of every timing column and the classified misses (see
    :func:`classify_misses` for the optional arguments)."""
    return {
        "lateness_us": describe(timing["lateness_us"]),
        "compute_us": describe(timing["compute_us"]),
        "feedback_latency_us": describe(timing["feedback_latency_us"]),
        "slack_us": describe(timing["slack_us"]),
        "run_wait_us": describe(timing["run_wait_us"]),
        "misses": classify_misses(timing, period_us, sync_mono_s, stalls),
    }


def set_fifo(priority: int) -> str:
    """Put this process under SCHED_FIFO at ``priority`` (0: leave it); returns the policy
    actually in force ("SCHED_FIFO 80", "SCHED_OTHER"). Threads started later inherit it."""
    if priority > 0:
        try:
            os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(priority))
        except OSError as exc:
            return f"SCHED_OTHER (SCHED_FIFO refused: {exc})"
    policy = os.sched_getscheduler(0)
    if policy == os.SCHED_FIFO:
        return f"SCHED_FIFO {os.sched_getparam(0).sched_priority}"
    return "SCHED_OTHER"


def rss_mb() -> float:
    """VmRSS of this process (MB, 10^6 bytes) from ``/proc/self/status``."""
    return _status_kb("VmRSS") / 1000.0


def hwm_mb() -> float:
    """VmHWM (peak RSS) of this process (MB)."""
    return _status_kb("VmHWM") / 1000.0


def _status_kb(key: str) -> float:
    with Path("/proc/self/status").open(encoding="ascii") as f:
        for line in f:
            if line.startswith(key + ":"):
                return float(line.split()[1]) * 1.024  # kB (KiB) -> 10^3 bytes
    return math.nan


def emit(record: Mapping[str, object], as_json: bool) -> None:
    """Print one measurement: a JSON line, or indented human text."""
    if as_json:
        print(json.dumps(record, default=float), flush=True)
        return
    title = record.get("measurement", "result")
    print(f"== {title}")
    _human(record, 1)
    sys.stdout.flush()


def _human(record: Mapping[str, object], depth: int) -> None:
    pad = "  " * depth
    for key, value in record.items():
        if key == "measurement":
            continue
        if isinstance(value, Mapping):
            if all(not isinstance(v, (Mapping, list)) for v in value.values()):
                inner = ", ".join(f"{k} {v}" for k, v in value.items())
                print(f"{pad}{key}: {inner}")
            else:
                print(f"{pad}{key}:")
                _human(value, depth + 1)
        elif isinstance(value, list) and value and isinstance(value[0], Mapping):
            print(f"{pad}{key}:")
            for item in value:
                print(f"{pad}  - " + ", ".join(f"{k} {v}" for k, v in item.items()))
        else:
            print(f"{pad}{key}: {value}")


def ratio(a: float, b: float) -> float:
    """a / b rounded to 0.01 (NaN when b is not positive)."""
    return round(a / b, 2) if b > 0 else math.nan


def ratios(
    ours: Mapping[str, float], base: Mapping[str, float], keys: Sequence[str]
) -> dict[str, float]:
    """``ours[k] / base[k]`` for each key."""
    return {k: ratio(ours[k], base[k]) for k in keys}
