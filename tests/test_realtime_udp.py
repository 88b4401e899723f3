"""Real-time smoke test: a 5 s hold job in real time against the emulator in its own
process, over python-can ``udp_multicast``, at the shipped overrun budget.

It runs in a private network namespace (``tools/run-realtime-smoke``; CI runs it through
``make test``) and is skipped elsewhere. The site is the shipped ``configs/site-vcan0.yaml``
(SCHED_FIFO 80 for the tick, CPU affinity, locked memory; the overrun budget of 3
consecutive misses, 20 per second and 3 consecutive feedback timeouts), with the bus
swapped for ``udp_multicast`` and the feedback deadline at 0.65 T: the three TPDOs end
470 µs after the SYNC starts on a 1 Mbit/s bus with worst-case stuffing, and 650 µs leaves
the three RPDOs (305 µs) and the tick's compute room before the next SYNC. The emulated
drives run under SCHED_FIFO too: they stand in for hardware. The job goes through
``daemon.job_runner.run_job``, as ``smdob run`` does (supervised preparation, recording).
"""

from __future__ import annotations

import os
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

import pytest
import yaml

from daemon.config import SiteConfig, load_site, parse_site
from daemon.config_job import load_job
from daemon.job_runner import run_job
from daemon.kernel_rt import kernel_preemption, kernel_threads_running
from daemon.realtime import apply_tick_thread, demote_current_thread
from daemon.tick_loop import JobStatus
from sim_bus.emulator_process import emulator_process
from smdob_hil.embedded import session
from smdob_hil.site import emulator_config

REPO = Path(__file__).resolve().parent.parent
MCAST_GROUP = "239.74.163.2"
FEEDBACK_DEADLINE_FRACTION = 0.65
FIFO_PRIORITY = 80


def smoke_site(tmp_path: Path) -> SiteConfig:
    """configs/site-vcan0.yaml on udp_multicast, emulator in real time, deadline 0.65 T."""
    data = yaml.safe_load((REPO / "configs" / "site-vcan0.yaml").read_text())
    data["bus"]["interface"] = "udp_multicast"
    data["bus"]["channel"] = MCAST_GROUP
    data["tick"]["feedback_deadline_fraction"] = FEEDBACK_DEADLINE_FRACTION
    data["results_dir"] = str(tmp_path / "results")
    data["control_socket"] = {"path": str(tmp_path / "control.sock"), "mode": "0660"}
    data["emulator"] = {"timing": "realtime"}
    return parse_site(data, "<real-time smoke site: site-vcan0.yaml on udp_multicast>")


def steal_s() -> float:
    """The machine's cumulative steal time (``/proc/stat``, all CPUs, s): time the
    hypervisor ran something else while a virtual CPU wanted to run."""
    fields = Path("/proc/stat").read_text().split("\n", 1)[0].split()
    return int(fields[8]) / os.sysconf("SC_CLK_TCK") if len(fields) > 8 else 0.0


def kernel_facts() -> str:
    """The kernel's preemption model and long-running kernel threads (daemon.kernel_rt):
    a failing run's log then says whether a kernel thread could have held the tick off."""
    threads = ", ".join(kernel_threads_running()) or "none"
    return f"preemption {kernel_preemption().value}; long-running kernel threads: {threads}"


@contextmanager
def tick_thread_realtime(site: SiteConfig) -> Iterator[None]:
    """The site's real-time settings on this thread (as the daemon's tick gets them)."""
    cpus = os.sched_getaffinity(0)
    report = apply_tick_thread(site.realtime)
    try:
        assert not report.errors, f"real-time settings refused: {report.errors}"
        yield
    finally:
        demote_current_thread()
        os.sched_setaffinity(0, cpus)


@pytest.mark.realtime_udp
@pytest.mark.slow
def test_5_s_hold_in_real_time_completes_at_the_shipped_budget(tmp_path: Path) -> None:
    site = smoke_site(tmp_path)
    shipped = load_site(REPO / "configs" / "site-vcan0.yaml")
    assert site.overrun == shipped.overrun  # the shipped budget, not a raised one
    assert site.protocol == shipped.protocol  # the drives' watchdogs as shipped
    assert site.realtime.sched_fifo_priority == FIFO_PRIORITY
    job = load_job(REPO / "configs" / "jobs" / "hold.yaml", site)
    assert job.duration_s == 5.0
    # As the daemon does: the real-time settings first (mlockall takes tens of ms, longer
    # than the drives' RPDO timeout once they are enabled), then bring-up.
    all_cpus = set(os.sched_getaffinity(0))
    steal_before = steal_s()
    with (
        tick_thread_realtime(site),
        emulator_process(
            site.bus,
            emulator_config(site),
            sched_fifo_priority=FIFO_PRIORITY,
            # two SCHED_FIFO tasks of one priority on one CPU would wait for each other
            cpus=frozenset(all_cpus - set(site.realtime.cpu_affinity)),
        ) as emulator_stats,
        session(site, emulate=False) as sess,
    ):
        outcome = run_job(sess.drives, job, tmp_path / "results")
    period = site.tick.period_s
    answers = {
        k: v
        for k, v in emulator_stats.items()
        if k.startswith(("wake", "answer", "grid_", "handon", "syncs_", "tpdos_lost", "cpu_us"))
    }
    detail = (
        f"{outcome.status.value}: {outcome.reason} after {outcome.ticks} ticks; "
        f"{outcome.missed_deadlines} missed periods, {outcome.feedback_timeouts} late feedbacks; "
        f"emulator: {answers}; the hypervisor took {steal_s() - steal_before:.3f} s of CPU "
        f"from this VM during the test (steal); kernel: {kernel_facts()}"
    )
    print(f"smoke: {detail}")  # noqa: T201 (the figures in the log of a passing run too)
    assert outcome.status is JobStatus.COMPLETED, detail
    # spin-up, the 5 s hold, the return to rest: every period ran, or was counted missed
    assert outcome.ticks + outcome.missed_deadlines >= round(5.5 / period), detail
    assert outcome.recording is not None
    assert Path(outcome.recording).exists()
