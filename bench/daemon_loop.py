"""The daemon's tick loop at 1 kHz against the emulator, next to a bare sleep loop.

``--mode realtime`` (default): the benchmark site (a copy of the default site with
``tick.clock: realtime`` and ``emulator: {timing: realtime}``; the overrun budget raised so
that a miss is counted, not turned into a fault) runs a hold job of ``--duration-s``
(nominal controller, eq. (4)) through :meth:`daemon.tick_loop.TickLoop.run_job` with a
:class:`daemon.recording.Recorder` on (via :func:`daemon.job_runner.run_job`); the
timing is read back from the recording (``read_recording(...).timing``): wake-up lateness,
compute, feedback latency (SYNC → last TPDO), slack, as p50/p99/p99.9/max (µs), and the
missed periods, each late wake-up classified by :func:`_loop_common.classify_misses`
(machine: the wake-up itself was late; machine_run_queue: the previous tick overran, but
the tick thread's run-queue wait in that tick covers the overrun; machine_stall: the
bare loop was held up over the rest of it; compute / io: an overrun none of that
explains). In the same invocation a bare absolute-deadline sleep loop
(``bench/bare_loop.py``) runs **concurrently in a separate process** for the same time
(started at the same instant as the job), so both see the same machine load; the report
gives the ratio of our p99 lateness to the bare loop's over the job's own window (target
≤ 1.3), and applies the same run-queue rule to the bare loop's late wake-ups as a
control (``late_wake_ups_not_covered_by_run_queue_wait``). The machine's CPU time during
the job (busy, idle, steal, from ``/proc/stat``) is reported too.

Buses (``--bus``):

* ``virtual``: python-can's in-process bus, the emulator on a thread of this process;
* ``udp``: python-can ``udp_multicast`` on group 239.74.163.2, the emulator in a separate
  (spawned) process; must run inside ``tools/netns-run`` (a private namespace with only
  ``lo``). A udp_multicast bus receives its own frames: the master and the emulator see
  (and ignore) their own;
* ``socketcan``: vcan0, the emulator in a separate process; run under ``tools/uml-run``
  (system calls there cost ~8–15 µs each: the numbers describe UML, not the daemon).

``--mode lockstep``: the 5 s SMDOB step through the bus in lockstep (default site,
emulator lockstep, fresh session per run), wall time and real-time factor
(ticks · T / wall), median of ``--runs``, in three conditions taken in rotating order:
recorder on and recorder off with the tick and the emulator sharing one CPU (as
``smdob run`` does, :mod:`smdob_hil.co_schedule`), and recorder on with the two threads
left to the scheduler; the report gives the ratio of the first to the third.

    .venv/bin/python bench/daemon_loop.py --bus virtual [--duration-s 60] [--json]
    tools/netns-run .venv/bin/python bench/daemon_loop.py --bus udp [--duration-s 60] [--json]
    tools/uml-run -- .venv/bin/python bench/daemon_loop.py --bus socketcan [--json]
    .venv/bin/python bench/daemon_loop.py --mode lockstep [--runs 3] [--json]
"""

from __future__ import annotations

import argparse
import math
import statistics
import sys
import tempfile
import threading
import time
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

import numpy as np
from _loop_common import (
    MCAST_GROUP,
    Stalls,
    bench_site,
    cpu_seconds,
    cpu_share,
    describe,
    emit,
    hold_job,
    machine,
    ratio,
    run_bench_job,
    set_fifo,
    step_job,
    timing_summary,
)
from bare_loop import start_process

from daemon.config import SiteConfig
from daemon.job_build import build_job
from daemon.job_runner import run_job
from daemon.realtime import apply_tick_thread
from daemon.recording import read_recording
from daemon.tick_loop import SPIN_UP_S, JobStatus
from sim_bus.emulator_process import emulator_process
from smdob_hil.co_schedule import shared_cpu
from smdob_hil.embedded import Session, lockstep_emulator_thread, session
from smdob_hil.site import emulator_config

BUS_CHANNELS = {
    "virtual": ("virtual", "smdob"),
    "udp": ("udp_multicast", MCAST_GROUP),
    "socketcan": ("socketcan", "vcan0"),
}


@contextmanager
def bench_session(
    site: SiteConfig,
    bus: str,
    fifo: int = 0,
    emulator_stats: dict[str, float] | None = None,
    *,
    co_schedule: bool = True,
    emulator_cpus: frozenset[int] = frozenset(),
) -> Iterator[Session]:
    """A brought-up session: the emulator in this process (virtual) or in another one
    (under SCHED_FIFO ``fifo`` if > 0, on ``emulator_cpus`` if given). ``emulator_stats``
    is filled with the emulator's statistics (bus, SYNC answer times) when the session
    ends."""
    out = emulator_stats if emulator_stats is not None else {}
    if bus == "virtual":
        with session(site, co_schedule=co_schedule) as sess:
            try:
                yield sess
            finally:
                if sess.emulator is not None:
                    out.update(sess.emulator.stats.summary())
                    out.update(sess.emulator.answers.summary_us())
                    out.update(sess.emulator.grid_answers.summary_us(prefix="grid_"))
    else:
        with (
            emulator_process(
                site.bus, emulator_config(site), sched_fifo_priority=fifo, cpus=emulator_cpus
            ) as stats,
            session(site, emulate=False) as sess,
        ):
            yield sess
        out.update(stats)  # filled once the emulator has stopped


def realtime_run(
    bus: str,
    duration_s: float,
    bare: bool,
    feedback_fraction: float,
    fifo: int = 0,
    keep_dir: Path | None = None,
    shipped_budget: bool = False,
    tick_cpu: int | None = None,
    emulator_cpu: int | None = None,
    bare_cpu: int | None = None,
) -> dict[str, object]:
    """One real-time job with the recorder on, and the bare loop next to it (all processes
    under SCHED_FIFO ``fifo`` when > 0). ``keep_dir``: write the recording there and keep
    it (default: a temporary directory). ``shipped_budget``: the shipped overrun budget
    and drive timeouts, so that a stall faults the job as it would in service.
    ``tick_cpu`` / ``emulator_cpu``: pin the tick thread (the site's
    ``realtime.cpu_affinity``) / the emulator's process to that CPU."""
    policy = set_fifo(fifo)
    interface, channel = BUS_CHANNELS[bus]
    site = bench_site(
        interface=interface,
        channel=channel,
        feedback_deadline_fraction=feedback_fraction,
        generous_overrun_budget=not shipped_budget,
        tick_cpus=(tick_cpu,) if tick_cpu is not None else (),
    )
    period = site.tick.period_s
    job = hold_job(site, duration_s, smdob=False)
    wall_s = duration_s + SPIN_UP_S + 0.05
    bare_cpus = frozenset({bare_cpu}) if bare_cpu is not None else frozenset()
    bare_proc = start_process(period, wall_s, fifo, bare_cpus) if bare else None
    emulator_stats: dict[str, float] = {}
    with (
        tempfile.TemporaryDirectory() as tmp,
        bench_session(
            site,
            bus,
            fifo,
            emulator_stats,
            emulator_cpus=frozenset({emulator_cpu}) if emulator_cpu is not None else frozenset(),
        ) as sess,
    ):
        # the site's real-time settings on the tick thread (this one), as the service
        # applies them (daemon.service): after the emulator and the bare loop started,
        # which would otherwise inherit the tick's CPU pinning
        tick_realtime = apply_tick_thread(site.realtime)
        cpu_before = cpu_seconds()
        outcome, _ = run_bench_job(
            sess,
            job,
            keep_dir if keep_dir is not None else Path(tmp),
            on_start=bare_proc.go if bare_proc is not None else None,
        )
        cpu_used = cpu_share(cpu_before, cpu_seconds())
        origin_mono_s = sess.drives.loop.clock.to_wall(0.0)  # this job's clock origin
        if outcome.recording is None:
            raise RuntimeError("no recording")
        rec = read_recording(outcome.recording)
    # The monotonic time of each tick's SYNC: job time t_s counts from the first tick's
    # deadline (t_first), which the first tick's SYNC followed by its lateness.
    t_s = np.asarray(rec.ticks["t_s"], dtype=np.float64)
    t_first = t_s[0] - rec.timing["lateness_us"][0] * 1e-6 if len(t_s) else 0.0
    sync_mono_s = origin_mono_s + (t_s - t_first)
    bare_result = bare_proc.result() if bare_proc is not None else None
    stalls = (
        Stalls(bare_result.deadline_mono_s, bare_result.wake_mono_s)
        if bare_result is not None
        else None
    )
    record: dict[str, object] = {
        "measurement": f"daemon_loop_{bus}_realtime",
        "bus": f"{interface} {channel}",
        "emulator": "this process (thread)" if bus == "virtual" else "separate process",
        "job": f"hold {duration_s:g} s, nominal controller, recorder on",
        "feedback_deadline_us": round(site.tick.feedback_deadline_s * 1e6),
        "overrun_budget": {
            "max_consecutive_misses": site.overrun.max_consecutive_misses,
            "max_misses_per_s": site.overrun.max_misses_per_s,
            "max_feedback_timeouts": site.overrun.max_feedback_timeouts,
        },
        "late_feedback_fraction": round(outcome.feedback_timeouts / max(1, outcome.ticks), 5),
        "scheduling": policy,
        "tick_cpu": tick_cpu,
        "tick_realtime": tick_realtime.summary(),
        "emulator_cpu": emulator_cpu,
        "bare_cpu": bare_cpu,
        "status": outcome.status.value,
        "reason": outcome.reason,
        "ticks": outcome.ticks,
        "missed_deadlines": outcome.missed_deadlines,
        "feedback_timeouts": outcome.feedback_timeouts,
        "recorder_dropped_ticks": (rec.summary or {}).get("dropped_ticks"),
        **timing_summary(rec.timing, period * 1e6, sync_mono_s, stalls),
        "emulator_stats": emulator_stats,
        "ticks_charged_over_1ms_cpu": int(np.sum(rec.timing["cpu_us"] > 1000.0)),
        "machine_cpu_s_during_job": cpu_used,
    }
    if bare_result is not None:
        # Compared over the job's own window: a job that ended early (a fault) is set
        # against the bare loop's wake-ups up to the job's last tick only.
        window_end_s = sync_mono_s[-1] + period if len(sync_mono_s) else math.inf
        inside = bare_result.wake_mono_s <= window_end_s
        late_total_s = bare_result.wake_mono_s[inside] - bare_result.deadline_mono_s[inside]
        bare_stats = describe(bare_result.lateness_us[inside])
        ours = record["lateness_us"]
        assert isinstance(ours, dict)
        record["bare_loop"] = {
            "how": "concurrently, separate process, same period and clock, same window",
            "lateness_us": bare_stats,
            "missed_periods": int(np.floor(late_total_s / period).sum()),
            "cpu_us": describe(bare_result.cpu_us[inside]),
            "run_wait_us": describe(bare_result.run_wait_us[inside]),
            "periods_charged_over_1ms_cpu": int(np.sum(bare_result.cpu_us[inside] > 1000.0)),
            # The tick loop's rule applied to the bare loop: a wake-up a period or more
            # late whose overrun past the next deadline its run-queue wait does not cover.
            "late_wake_ups_not_covered_by_run_queue_wait": int(
                np.sum(
                    (late_total_s >= period)
                    & (bare_result.run_wait_us[inside] * 1e-6 < late_total_s - period)
                )
            ),
        }
        record["lateness_ratio_to_bare"] = {
            k: ratio(ours[k], bare_stats[k]) for k in ("p50", "p99", "p99.9", "max")
        }
    record["machine"] = machine()
    return record


def lockstep_once(bus: str, recorder: bool, co_schedule: bool = True) -> dict[str, float]:
    """One 5 s step in lockstep in a fresh session; wall time of the job (bring-up excluded).

    ``co_schedule``: the tick and the in-process emulator share one CPU, as ``smdob run``
    does (:mod:`smdob_hil.co_schedule`); False lets the scheduler place them."""
    interface, channel = BUS_CHANNELS[bus]
    site = bench_site(
        interface=interface,
        channel=channel,
        clock="lockstep",
        emulator_timing="lockstep",
        generous_overrun_budget=False,
    )
    job = step_job(site, 5.0)
    with (
        tempfile.TemporaryDirectory() as tmp,
        bench_session(site, bus, co_schedule=co_schedule) as sess,
    ):
        start = time.perf_counter()
        if recorder:
            outcome = run_job(sess.drives, job, Path(tmp))
        else:
            proto = sess.drives.protocol
            for _ in range(3):  # as daemon.job_runner.run_job does
                proto.begin_tick()
                proto.collect_feedback(time.monotonic() + 0.1)
                proto.send_commands()
            built = build_job(job, site, (proto.positions_rad[0], proto.positions_rad[1]))
            thread_id = lockstep_emulator_thread(sess.emulator) if co_schedule else None
            with shared_cpu(thread_id):
                outcome = sess.drives.loop.run_job(built, threading.Event(), None)
        wall = time.perf_counter() - start
    if outcome.status is not JobStatus.COMPLETED:
        raise RuntimeError(f"job {outcome.status.value}: {outcome.reason}")
    job_s = outcome.ticks * site.tick.period_s
    return {"wall_s": wall, "ticks": float(outcome.ticks), "rtf": job_s / wall}


def lockstep_runs(bus: str, runs: int) -> dict[str, object]:
    """Median of ``runs`` lockstep step jobs in each condition (see the module docstring)."""
    conditions = {
        "recorder_on": (True, True),
        "recorder_off": (False, True),
        "recorder_on_not_co_scheduled": (True, False),
    }
    results: dict[str, list[dict[str, float]]] = {name: [] for name in conditions}
    names = list(conditions)
    for i in range(runs):
        for name in names[i % len(names) :] + names[: i % len(names)]:  # rotate the order
            recorder, co_schedule = conditions[name]
            results[name].append(lockstep_once(bus, recorder, co_schedule))
    record: dict[str, object] = {
        "measurement": f"daemon_loop_{bus}_lockstep",
        "job": "step 5 s (+0.5 s spin-up), SMDOB eq. (26)",
        "runs": runs,
    }
    for name, items in results.items():
        walls = [r["wall_s"] for r in items]
        rtfs = [r["rtf"] for r in items]
        record[name] = {
            "wall_s_median": round(statistics.median(walls), 3),
            "rtf_median": round(statistics.median(rtfs), 2),
            "wall_s_all": " ".join(f"{w:.3f}" for w in walls),
            "ticks": int(items[0]["ticks"]),
        }
    on = statistics.median(r["rtf"] for r in results["recorder_on"])
    apart = statistics.median(r["rtf"] for r in results["recorder_on_not_co_scheduled"])
    record["rtf_ratio_co_scheduled_to_not"] = round(on / apart, 2)
    record["machine"] = machine()
    return record


def main(argv: list[str] | None = None) -> int:
    """Command line."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--mode", choices=("realtime", "lockstep"), default="realtime")
    parser.add_argument("--bus", choices=tuple(BUS_CHANNELS), default="virtual")
    parser.add_argument("--duration-s", type=float, default=60.0)
    parser.add_argument("--runs", type=int, default=3, help="lockstep: runs per condition")
    parser.add_argument("--no-bare", action="store_true", help="realtime: skip the bare loop")
    parser.add_argument(
        "--feedback-deadline-fraction",
        type=float,
        default=0.5,
        help="realtime: tick.feedback_deadline_fraction of the site (default site: 0.5)",
    )
    parser.add_argument(
        "--fifo", type=int, default=0, help="realtime: SCHED_FIFO priority of every process"
    )
    parser.add_argument(
        "--keep-recording", type=Path, default=None, help="realtime: keep the MCAP in this dir"
    )
    parser.add_argument(
        "--shipped-budget",
        action="store_true",
        help="realtime: the shipped overrun budget and drive timeouts (default: raised)",
    )
    parser.add_argument(
        "--tick-cpu", type=int, default=None, help="realtime: pin the tick thread to this CPU"
    )
    parser.add_argument(
        "--emulator-cpu",
        type=int,
        default=None,
        help="realtime, udp/socketcan: pin the emulator's process to this CPU",
    )
    parser.add_argument(
        "--bare-cpu", type=int, default=None, help="realtime: pin the bare loop to this CPU"
    )
    parser.add_argument("--json", action="store_true")
    args = parser.parse_args(argv)
    if args.mode == "lockstep":
        emit(lockstep_runs(args.bus, args.runs), args.json)
    else:
        emit(
            realtime_run(
                args.bus,
                args.duration_s,
                not args.no_bare,
                args.feedback_deadline_fraction,
                args.fifo,
                args.keep_recording,
                args.shipped_budget,
                args.tick_cpu,
                args.emulator_cpu,
                args.bare_cpu,
            ),
            args.json,
        )
    return 0


if __name__ == "__main__":
    sys.exit(main())
