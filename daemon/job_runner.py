"""Running jobs on the site's drives: bring-up, supervision, and one job from start to end.

This is the daemon's side of a session, the same for every bus. Whoever composes the
layers (the command line, :mod:`smdob_hil.embedded`) opens the site's bus and puts on it
whatever shares it with the drives (the in-process emulator), and then:

* :func:`drive_session` builds the drive protocol on that bus, warms the libraries up and
  freezes the heap (so that a job's first tick pays for neither), brings the drives up and
  yields a :class:`DriveSession`; on exit it shuts the drives down (the bus stays open);
* :func:`run_job` runs one job in it: it enables the drives if the previous job's normal
  end left them disabled (:meth:`daemon.tick_loop.TickLoop.enable_after_servo_off`),
  measures where the arm is with a few supervised
  exchanges, builds the job and opens its recording on a helper thread while this thread
  keeps the drives supervised (:func:`supervised`), then runs the job on the tick loop,
  inside the session's ``around_job`` context (the composition's co-scheduling), and
  closes the recording while the drives stay supervised. In lockstep
  (:attr:`drivers.base.DriveProtocol.lockstep`) nothing before the first tick depends on
  the wall clock: a fixed number of exchanges that wait for the answers, none while the
  job is built (the drives' time stands still without SYNCs).

A job parameter's path goes down the layers and never back up: its YAML file is parsed
by :mod:`daemon.config_job`, built into the math's objects by :mod:`daemon.job_build`,
and run tick by tick by :mod:`daemon.tick_loop` on the :class:`drivers.base.DriveProtocol`.
Nothing here imports :mod:`sim_bus`, and nothing here runs inside a tick.
"""

from __future__ import annotations

import contextlib
import gc
import os
import sys
import threading
import time
import uuid
from collections.abc import Callable, Iterator, Mapping
from contextlib import AbstractContextManager, contextmanager, nullcontext
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, TypeVar

from daemon.clock import LOCKSTEP_FEEDBACK_TIMEOUT_S, Clock, LockstepClock, RealtimeClock
from daemon.config import RealtimeConfig, SiteConfig, TickClock
from daemon.config_job import JobConfig
from daemon.cpu_placement import cpus_beside_calling_thread, move_calling_thread
from daemon.job_build import build_job, warm_up
from daemon.realtime import thread_policy
from daemon.recording import Recorder
from daemon.recording_child import WriterPriority
from daemon.recording_layout import METADATA_JOB, METADATA_SITE
from daemon.tick_loop import JobOutcome, StopFlag, TickLoop
from drivers.base import DriveProtocol, create_protocol
from hilcore.errors import SmdobError
from hilcore.yaml_file import load_yaml_file

if TYPE_CHECKING:
    import can

T = TypeVar("T")

MEASURE_PERIODS = 5
"""Tick periods of supervised exchanges before a job, to measure where the arm is."""
LOCKSTEP_RING_WAIT_S = 0.4
"""In lockstep, how long a producer waits for the recording's writer when a ring is full
(daemon.recording.Recorder's ``full_ring_wait_s``): well below the lockstep feedback
timeout (daemon.clock), so a waiting emulator never looks dead to the master."""

JobContext = Callable[[JobConfig, Recorder], AbstractContextManager[object]]
"""Entered around a job's ticks (after it was built and its recorder made ready, before its
first tick); the composition's hook, e.g. putting the tick and an in-process emulator on
one CPU, or feeding an emulator's truth to the job's recorder (``smdob_hil.truth``)."""


def no_job_context(_job: JobConfig, _recorder: Recorder) -> AbstractContextManager[object]:
    """The default :data:`JobContext`: nothing around the job."""
    return nullcontext()


@dataclass(slots=True)
class DriveSession:
    """Brought-up drives on the site's bus and the tick loop that runs jobs on them."""

    site: SiteConfig
    bus: can.BusABC
    protocol: DriveProtocol
    loop: TickLoop
    around_job: JobContext = no_job_context


def make_clock(site: SiteConfig) -> Clock:
    """The clock policy the site asks for."""
    if site.tick.clock is TickClock.LOCKSTEP:
        return LockstepClock()
    return RealtimeClock(spin_s=tick_spin_s(site.realtime))


def writer_priority(clock: TickClock) -> WriterPriority:
    """How the recorder's writer yields the CPU to the calling thread (the tick's): at
    SCHED_IDLE for a real-time tick that runs SCHED_OTHER (a nice +10 writer held such a
    tick off its CPU for up to 2.4 ms: :class:`~daemon.recording_child.WriterPriority`),
    at nice +10 otherwise (SCHED_FIFO preempts it anyway; lockstep waits for it). Not for
    the tick."""
    if clock is TickClock.LOCKSTEP:
        return WriterPriority.NICE
    policy, _priority = thread_policy()
    if policy in ("SCHED_FIFO", "SCHED_RR"):
        return WriterPriority.NICE
    return WriterPriority.IDLE


def tick_spin_s(config: RealtimeConfig) -> float:
    """``realtime.spin_wait_us`` in seconds if the calling thread (the tick's) runs pinned
    to the site's ``cpu_affinity`` on a machine with other CPUs, else 0: a busy wait on a
    CPU shared with the drives' emulator or the daemon's other work would take their time
    (in a one-CPU user-mode-linux guest the pinning is refused). Not for the tick."""
    wanted = frozenset(config.cpu_affinity)
    if config.spin_wait_us <= 0.0 or not wanted:
        return 0.0
    try:
        mine = frozenset(os.sched_getaffinity(0))
    except OSError:
        return 0.0
    if not mine <= wanted or len(mine) >= (os.cpu_count() or 1):
        return 0.0
    return config.spin_wait_us * 1e-6


def freeze_baseline_heap() -> None:
    """Collect once and move every object alive now to the GC's permanent generation.

    Call it before the drives are brought up (no watchdog runs yet): afterwards a
    collection only scans what was created since, instead of every object of the imported
    libraries, which takes longer than a drive's RPDO watchdog (docs/BENCHMARKS.md,
    "Around jobs"). Not for the tick.
    """
    gc.collect()
    gc.freeze()


@contextmanager
def drive_session(
    site: SiteConfig, bus: can.BusABC, *, around_job: JobContext = no_job_context
) -> Iterator[DriveSession]:
    """Bring the site's drives up on ``bus`` (open); on exit shut them down.

    Before bring-up, one job of every kind is built (:func:`daemon.job_build.warm_up`) and
    the heap is frozen (:func:`freeze_baseline_heap`). An error of the bring-up propagates
    (the caller closes the bus). Blocking; not for the tick.
    """
    protocol = create_protocol(
        site.bus_protocol.value,
        bus,
        site.nodes,
        site.protocol,
        site.tick.period_s,
        site_file=site.file,
        bitrate_bps=site.bus.bitrate_bps,
    )
    protocol.lockstep = site.tick.clock is TickClock.LOCKSTEP
    warm_up(site)
    freeze_baseline_heap()
    protocol.bring_up()
    yield DriveSession(site, bus, protocol, TickLoop(protocol, site, make_clock(site)), around_job)
    protocol.shutdown()


def recording_path(results_dir: Path, job: JobConfig) -> Path:
    """``results_dir/<UTC time>_<job name>_<random>.mcap``."""
    stamp = time.strftime("%Y%m%dT%H%M%SZ", time.gmtime())
    return results_dir / f"{stamp}_{job.name}_{uuid.uuid4().hex[:6]}.mcap"


def run_job(
    sess: DriveSession,
    job: JobConfig,
    results_dir: Path,
    stop: StopFlag | None = None,
    metadata: Mapping[str, Mapping[str, str]] | None = None,
) -> JobOutcome:
    """Run one job in ``sess``, recorded to ``results_dir``; returns its outcome. Blocking.

    ``metadata`` adds records to the recording's metadata (the daemon's ``realtime`` and
    ``daemon`` records); a record named like a default one (``job``, ``site``) updates it.
    The job's ticks run inside ``sess.around_job(job, recorder)``.
    """
    proto = sess.protocol
    period = sess.site.tick.period_s
    lockstep = sess.site.tick.clock is TickClock.LOCKSTEP
    priority = writer_priority(sess.site.tick.clock)  # the calling thread is the tick's
    sess.loop.enable_after_servo_off()  # the previous job's normal end disabled them
    measure_exchanges(proto, period, lockstep=lockstep)
    q_now = (
        proto.positions_rad[sess.site.joint_drive(0).joint_index],
        proto.positions_rad[sess.site.joint_drive(1).joint_index],
    )

    def open_recorder() -> Recorder:
        # the metadata too: reading and parsing the job and site files took longer than
        # the drives' 20 ms RPDO timeout on a loaded machine
        records = recording_metadata(sess.site, job, metadata)
        # lockstep may wait for the writer rather than drop the newest samples
        wait_s = LOCKSTEP_RING_WAIT_S if lockstep else 0.0
        return Recorder(
            recording_path(results_dir, job),
            records,
            full_ring_wait_s=wait_s,
            avoid_cpus=sess.site.realtime.cpu_affinity,
            writer_priority=priority,
        )

    def finish_supervised(finish: Callable[[], None]) -> None:
        # the writer's last flush: often 20-40 ms. A bus that fails meanwhile is the
        # session's to find (its next exchange raises again); the job's outcome stands.
        with contextlib.suppress(SmdobError, OSError):
            supervised(proto, period, finish)

    if lockstep:
        # The drives' time stands still without SYNCs (no watchdog of theirs can run out),
        # and no exchange is made, so that the job starts from the same emulated instant
        # each run.
        built, recorder = build_job(job, sess.site, q_now), open_recorder()
    else:
        built, recorder = supervised(
            proto, period, lambda: (build_job(job, sess.site, q_now), open_recorder())
        )
    finish_with = None if lockstep else finish_supervised
    with sess.around_job(job, recorder):
        return sess.loop.run_job(
            built, stop or threading.Event(), recorder, finish_with=finish_with
        )


def measure_exchanges(protocol: DriveProtocol, period_s: float, *, lockstep: bool) -> None:
    """Exchanges before a job that measure where the arm is: :data:`MEASURE_PERIODS` of
    them. In lockstep each one waits for the drives' answers
    (:meth:`~drivers.base.DriveProtocol.exchange`), so their number, and the emulated
    time they take, is the same every run; in real time ``service_idle`` for that many
    periods of the wall clock. Blocking; not for the tick."""
    if lockstep:
        for _ in range(MEASURE_PERIODS):
            protocol.exchange(LOCKSTEP_FEEDBACK_TIMEOUT_S)
        return
    deadline = time.monotonic() + MEASURE_PERIODS * period_s
    while time.monotonic() < deadline:
        protocol.service_idle(time.monotonic())
        time.sleep(period_s / 4)


def recording_metadata(
    site: SiteConfig, job: JobConfig, extra: Mapping[str, Mapping[str, str]] | None = None
) -> dict[str, dict[str, str]]:
    """The metadata records of a job's recording: the job and site files (name and text),
    updated by ``extra``'s records."""
    records: dict[str, dict[str, str]] = {
        METADATA_JOB: {"file": job.file, "name": job.name, "yaml": _text(job.file)},
        METADATA_SITE: {"file": site.file, "yaml": _text(site.file)},
    }
    for name, record in (extra or {}).items():
        records[name] = {**records.get(name, {}), **record}
    return records


def supervised(protocol: DriveProtocol, period_s: float, work: Callable[[], T]) -> T:
    """Run ``work`` on a helper thread while this thread keeps the drives supervised
    (``service_idle`` every half period); return its result or raise its exception. If
    the supervision itself fails (the bus), the work is waited for before that error is
    raised.

    The helper leaves this thread's CPUs when this thread is pinned (the tick thread with
    its ``cpu_affinity``): a thread inherits its creator's pinning, and on the tick's CPU
    the helper's system calls (the recorder's shared segment, locked and faulted in page
    by page under ``mlockall``) and its run time compete with the supervising exchanges.
    Blocking; not for the tick."""
    box: list[T] = []
    failure: list[BaseException] = []
    helper_cpus = cpus_beside_calling_thread()  # empty unless this thread is pinned

    def target() -> None:
        move_calling_thread(helper_cpus)
        try:
            box.append(work())
        except BaseException as exc:  # handed to the caller below
            failure.append(exc)

    worker = threading.Thread(target=target, name="smdob-job-prepare", daemon=True)
    switch_interval = sys.getswitchinterval()
    sys.setswitchinterval(min(switch_interval, period_s / 4))  # the worker yields the GIL often
    try:
        worker.start()
        while worker.is_alive():
            protocol.service_idle(time.monotonic())
            worker.join(period_s / 2)
    except BaseException:
        worker.join()  # the supervision failed (the bus): the work still ends first
        raise
    finally:
        sys.setswitchinterval(switch_interval)
    if failure:
        raise failure[0]
    return box[0]


def run_idle(protocol: DriveProtocol, stop: threading.Event, period_s: float) -> None:
    """Supervise the drives between jobs until ``stop`` is set (heartbeats, RPDO keep-alive)."""
    while not stop.is_set():
        protocol.service_idle(time.monotonic())
        stop.wait(period_s)


def _text(file: str) -> str:
    try:
        return load_yaml_file(file)[1]
    except Exception:  # the embedded site has no file; metadata is best effort
        return ""
