"""The long-running daemon: drives kept safe between jobs, a job queue, a control socket.

Threads (each with one job):

* the **tick thread** (``smdob-tick``) owns the bus. It asks for the site's real-time
  settings (:mod:`daemon.realtime`), opens a session through the factory it was given
  (which brings the drives up), and then alternates between *idle* — one
  ``protocol.service_idle(now)`` per tick period, so that the drives' RPDO and heartbeat
  watchdogs stay quiet — and *jobs*, run one at a time by the job runner
  (:func:`daemon.job_runner.run_job`, then the tick loop). After a fault or either
  stop (which leave the drives disabled, dynamically braked) it recovers the drives at
  once (:mod:`daemon.recovery`: wait for rest, then ``fault_reset`` and ``enable`` with
  retries); after a job's normal end (the drives disabled too, the servo off) it waits
  for rest and enables them, unless a job is queued, whose start enables them; the
  control objects of
  every job are built from the measured posture (``build_job`` and
  ``ControlStep.reset``). If the drives cannot be brought up or recovered, the daemon
  goes ``unavailable``, refuses jobs with the reason and retries.
* the **control socket** thread (:mod:`daemon.control_socket`) validates submitted jobs
  against the site *there* (never on the tick thread) and hands the validated
  :class:`~daemon.config_job.JobConfig` to the tick thread through the
  :class:`~daemon.job_queue.JobQueue`.
* the **supervisor** (the thread that calls :meth:`Service.run`, the main thread under
  ``smdob daemon``) handles signals, sends ``READY=1`` after bring-up, ``STATUS=`` lines
  and ``WATCHDOG=1`` — the latter only when the tick loop's ``watchdog_tick`` (during a
  job) or the idle loop's progress counter (between jobs) moved since the previous ping,
  so a stuck tick thread stops the pings and systemd restarts the service — and polls the
  tick loop's throttled warnings.
* a short-lived **analysis** thread per job waits for a child process, at a lower
  priority, that reads the recording back (e_rms_job, lateness percentiles;
  :mod:`daemon.recording_analysis`): the next job does not wait for it, and it never
  holds this process's interpreter lock.

SIGTERM/SIGINT (:meth:`Service.signal`): the running job gets a controlled stop (the tick
loop moves the arm to rest, then ramps the torque to zero), queued jobs are cancelled, the
session is closed (drives disabled and shut down) and :meth:`Service.run` returns 0. If the process
is killed outright, the drives stop by themselves: their RPDO timeout and heartbeat
consumer were set at bring-up.

``daemon`` never imports ``sim_bus``: the command line gives the service a session factory
(the site's bus and, for a virtual bus, the in-process emulator, composed by
:func:`smdob_hil.embedded.session` around :func:`daemon.job_runner.drive_session`); the
service runs each job itself (:func:`daemon.job_runner.run_job`). Nothing here runs inside
a tick.
"""

from __future__ import annotations

import math
import os
import threading
import time
from collections.abc import Callable, Iterator
from contextlib import AbstractContextManager, contextmanager, suppress
from dataclasses import dataclass
from enum import Enum
from pathlib import Path
from typing import Final

from daemon.config import SiteConfig
from daemon.config_job import parse_job
from daemon.control_socket import ControlServer, Request, RequestError, Response
from daemon.job_queue import JobQueue, JobRecord, JobState, QueuedJob
from daemon.job_runner import DriveSession, run_job
from daemon.logs import get_logger
from daemon.preflight import check_job
from daemon.realtime import RealtimeReport, apply_tick_thread, demote_current_thread, read_back
from daemon.recording_analysis import AnalysisError, analyse_in_child
from daemon.recovery import RecoveryFailed, reset_and_enable, wait_for_rest
from daemon.sdnotify import Notifier
from daemon.socket_path import resolve_socket_path
from daemon.stop_request import StopKind
from daemon.tick_loop import JobOutcome, JobStatus, TickLoop
from drivers.base import DriveEvent, DriveEventKind, DriveProtocol, DriveState, EmcyEvent
from hilcore.errors import DaemonError, SmdobError
from hilcore.yaml_file import parse_yaml_text

MAX_DRIVE_FAULTS: Final = 16
"""Drive faults kept for ``status``."""
METADATA_REALTIME: Final = "realtime"
METADATA_DAEMON: Final = "daemon"
IDLE_CALLS_PER_PERIOD: Final = 2
"""``service_idle`` calls per tick period between jobs. The master sends at most one SYNC
per period and schedules the next one a period after the call that sent it, so one call
per period falls short of one SYNC per period; two calls per period come closer
(docs/BENCHMARKS.md, "Around jobs", ``bench/startup_costs.py``). In lockstep the rate
only paces the emulated time between jobs: the drives' heartbeats are supervised in SYNCs
there (:attr:`drivers.base.DriveProtocol.lockstep`), so a slower rate is no false loss."""


class DaemonState(Enum):
    """What the daemon is doing."""

    STARTING = "starting"
    """Opening the bus and bringing the drives up."""
    IDLE = "idle"
    """Ready for a job, the drives supervised: enabled at zero torque, or disabled (braked)
    while the arm comes to rest after a job's normal end."""
    RUNNING = "running"
    """A job runs on the tick thread."""
    RECOVERING = "recovering"
    """Clearing a drive fault (fault reset, enable) before the next job."""
    UNAVAILABLE = "unavailable"
    """The bus or the drives could not be brought up or recovered; jobs are refused, the
    daemon retries."""
    STOPPING = "stopping"
    """Shutting down: the running job ramps down, the drives are disabled."""


SessionFactory = Callable[[], AbstractContextManager[DriveSession]]
"""Opens the site's bus and brings the drives up on enter
(:func:`daemon.job_runner.drive_session`); shuts them down on exit."""


@dataclass(frozen=True, slots=True)
class ServiceOptions:
    """Timings of the service (not of the tick)."""

    retry_interval_s: float = 5.0
    """Wait between attempts to bring an unavailable bus/drives back."""
    supervisor_period_s: float = 0.05
    """How often the supervisor looks at progress, warnings and status."""
    analysis_timeout_s: float = 60.0
    """Longest a recording's analysis may take (its process is then killed and the job's
    result says so); the next job never waits for it."""
    blocking_grace_s: float = 30.0
    """Watchdog grace during bounded blocking steps (bring-up, recovery, job start)."""
    apply_realtime: bool = True
    """Ask for the site's real-time settings on the tick thread (tests may turn it off)."""


class _Unrecoverable(DaemonError):
    """The drives could not be recovered: leave the session, go unavailable."""


def operator_text(exc: BaseException) -> str:
    """An error as an operator reads it: the project's and the system's errors by their
    message alone; anything else is a bug, named as such with its type."""
    if isinstance(exc, SmdobError | OSError):
        return str(exc)
    return f"internal error ({type(exc).__name__}: {exc})"


def _all_enabled(protocol: DriveProtocol) -> bool:
    return all(state is DriveState.ENABLED for state in protocol.states)


def outcome_result(outcome: JobOutcome) -> dict[str, object]:
    """The numbers of a tick-loop outcome, JSON-ready."""
    return {
        "recording": outcome.recording,
        "fault": outcome.fault.value if outcome.fault is not None else None,
        "ticks": outcome.ticks,
        "missed_deadlines": outcome.missed_deadlines,
        "feedback_timeouts": outcome.feedback_timeouts,
        "fault_tick": outcome.fault_tick,
        "safe_state_tick": outcome.safe_state_tick,
        "wall_s": round(outcome.wall_s, 6),
        "job_time_s": round(outcome.job_time_s, 6),
    }


class Service:
    """The daemon: see the module docstring. Build, then call :meth:`run` (blocks)."""

    def __init__(
        self,
        site: SiteConfig,
        open_session: SessionFactory,
        *,
        notifier: Notifier | None = None,
        options: ServiceOptions | None = None,
        socket_path: str | Path | None = None,
        idle_hook: Callable[[], None] | None = None,
    ) -> None:
        self.site = site
        self.options = options or ServiceOptions()
        self.queue = JobQueue()
        self.notifier = notifier if notifier is not None else Notifier()
        self._open_session = open_session
        self._idle_hook = idle_hook
        control = site.control_socket
        path = resolve_socket_path(socket_path, control.path)
        control = type(control)(path=path, group=control.group, mode=control.mode)
        self.server = ControlServer(control, self.handle, site_file=site.file)
        self.log = get_logger("smdob.daemon")
        self.state = DaemonState.STARTING
        self.state_reason = "bringing the drives up"
        self.realtime: RealtimeReport | None = None
        self.idle_progress = 0
        """Incremented by every idle iteration of the tick thread (watchdog evidence)."""
        self.watchdog_pings = 0
        self.started_epoch_s = time.time()
        self.bring_ups = 0
        self.recoveries = 0
        self.last_fault = ""
        self.drive_faults: list[dict[str, object]] = []
        """The drives' latest faults (``status``), oldest first."""
        self._loop: TickLoop | None = None
        self._session: DriveSession | None = None
        self._needs_recovery = False
        self._recover_before_job = False
        self._settling = False
        """The last job ended normally, its drives disabled (servo off, braked): they are
        enabled once the arm is at rest (:meth:`_settle`), or by the next job's start."""
        self._grace_until = 0.0
        self._grace_counter = 0
        self._shutdown = threading.Event()
        self._shutdown_reason = ""
        self._signal_name: str | None = None
        self._ready = threading.Event()
        self._tick_thread: threading.Thread | None = None
        self._total_missed = 0
        self._exit_code = 0
        self._process_cpus = os.sched_getaffinity(0)

    # ================================================================== supervisor

    def run(self) -> int:
        """Serve until shutdown (:meth:`request_shutdown` or a signal); returns the exit code.

        Binds the control socket first (an error there is raised: nothing has started).
        """
        demoted = demote_current_thread()
        if demoted is not None:
            self.log.warning("could not put the supervisor on SCHED_OTHER", error=demoted)
        self.server.bind()
        self.server.start()
        self.log.info(
            "daemon starting",
            site=self.site.file,
            socket=str(self.server.path),
            pid=os.getpid(),
            watchdog_interval_s=self.notifier.watchdog_interval_s(),
        )
        self._tick_thread = threading.Thread(target=self._tick_main, name="smdob-tick")
        self._tick_thread.start()
        try:
            self._supervise()
        finally:
            self.request_shutdown(self._shutdown_reason or "supervisor ended")
            self._tick_thread.join()
            self.server.close()
            self.notifier.close()
            self.log.info("daemon stopped", exit_code=self._exit_code)
        return self._exit_code

    def signal(self, name: str) -> None:
        """Note a termination signal (safe in a signal handler: one assignment)."""
        self._signal_name = name

    def request_shutdown(self, reason: str) -> None:
        """Begin a graceful shutdown (any thread, not a signal handler: use :meth:`signal`)."""
        if not self._shutdown.is_set():
            self._shutdown_reason = reason
            self._shutdown.set()
        self.queue.stop_running(f"daemon shutting down ({reason})")
        self.queue.cancel_all(f"daemon shut down ({reason})")

    def wait_ready(self, timeout_s: float) -> bool:
        """Wait until bring-up has finished (successfully or not); for tests and tools."""
        return self._ready.wait(timeout_s)

    def _watchdog_counter(self) -> int:
        loop = self._loop
        return self.idle_progress + (loop.watchdog_tick if loop is not None else 0)

    def _supervise(self) -> None:
        notifier = self.notifier
        interval = notifier.watchdog_interval_s()
        period = self.options.supervisor_period_s
        if interval is not None:
            period = min(period, interval / 4.0)
        ready_sent = False
        stopping_sent = False
        last_counter: int | None = None
        next_ping = 0.0
        last_status = ""
        tick_thread = self._tick_thread
        assert tick_thread is not None
        while tick_thread.is_alive():
            if self._signal_name is not None and not self._shutdown.is_set():
                self.log.info("signal received", signal=self._signal_name)
                self.request_shutdown(self._signal_name)
            if self._shutdown.is_set() and not stopping_sent:
                notifier.stopping(f"stopping: {self._shutdown_reason}")
                stopping_sent = True
            if not ready_sent and self._ready.is_set():
                last_status = self.status_text()
                notifier.ready(last_status)
                ready_sent = True
                self.log.info("ready", state=self.state.value, reason=self.state_reason)
            loop = self._loop
            if loop is not None:
                loop.poll_warnings()
            now = time.monotonic()
            if interval is not None and ready_sent and now >= next_ping:
                counter = self._watchdog_counter()
                if counter != last_counter or self._in_grace(now, counter):
                    if notifier.watchdog():
                        self.watchdog_pings += 1
                    last_counter = counter
                    next_ping = now + interval
            text = self.status_text()
            if ready_sent and text != last_status:
                notifier.status(text)
                last_status = text
            tick_thread.join(period)

    @contextmanager
    def _blocking(self) -> Iterator[None]:
        """Let the watchdog be pinged during a bounded blocking step of the tick thread.

        The grace lasts ``blocking_grace_s`` at most and ends as soon as the progress
        counter moves (the first tick of a job, the first idle iteration after bring-up):
        from then on only progress keeps the pings going.
        """
        self._grace_counter = self._watchdog_counter()
        self._grace_until = time.monotonic() + self.options.blocking_grace_s
        try:
            yield
        finally:
            self._grace_until = 0.0

    def _in_grace(self, now: float, counter: int) -> bool:
        return now < self._grace_until and counter == self._grace_counter

    # ================================================================== tick thread

    def _tick_main(self) -> None:
        if self.options.apply_realtime:
            self.realtime = apply_tick_thread(self.site.realtime)
        else:
            report = RealtimeReport(
                requested_priority=0,
                requested_cpus=(),
                requested_lock_memory=False,
                freeze_gc=self.site.realtime.freeze_gc,
                thread=threading.current_thread().name,
            )
            report.errors["not_requested"] = "real-time set-up turned off for this service"
            read_back(report)
            self.realtime = report
        log_rt = self.log.info if self.realtime.complete else self.log.warning
        log_rt("real-time set-up", summary=self.realtime.summary(), **self.realtime.as_dict())
        if self.realtime.requested_priority > 0 and self.realtime.kernel_warning:
            self.log.warning("real-time kernel", detail=self.realtime.kernel_warning)
        try:
            while not self._shutdown.is_set():
                if self._session_once():
                    break
                self._wait_retry()
        finally:
            self._loop = None
            self._session = None
            self._ready.set()
            self.queue.cancel_all(f"daemon shut down ({self._shutdown_reason})")

    def _session_once(self) -> bool:
        """One session: bring-up, serve, shut down. True when the daemon is to exit."""
        self._set_state(DaemonState.STARTING, "bringing the drives up")
        in_session = False
        try:
            with self._blocking(), self._open_session() as sess:
                in_session = True
                self.bring_ups += 1
                self._session = sess
                self._loop = sess.loop
                self._needs_recovery = False
                self._recover_before_job = False
                self._settling = False
                self._set_state(DaemonState.IDLE, "drives enabled, zero torque")
                self._ready.set()
                self._serve(sess)
                self._set_state(DaemonState.STOPPING, "disabling the drives")
                self._grace_counter = self._watchdog_counter()
                self._grace_until = time.monotonic() + self.options.blocking_grace_s
            self.log.info("drives shut down", reason=self._shutdown_reason)
            return True  # noqa: TRY300 (the supervised block ends here; the handler below recovers)
        except Exception as exc:  # the daemon must survive whatever the bus does
            self._loop = None
            self._session = None
            if self._shutdown.is_set():
                self.log.error(
                    "shutdown of the drives failed", error=f"{type(exc).__name__}: {exc}"
                )
                return True
            what = "the drives failed" if in_session else "bring-up failed"
            reason = f"{what}: {operator_text(exc)}"
            self._set_state(DaemonState.UNAVAILABLE, reason)
            self.log.error("drives unavailable", reason=reason)
            self._ready.set()
            self.queue.cancel_all(f"refused: {reason}", state=JobState.REFUSED)
            return False

    def _wait_retry(self) -> None:
        """Wait for the next bring-up attempt while showing progress (not stuck)."""
        deadline = time.monotonic() + self.options.retry_interval_s
        while not self._shutdown.is_set() and time.monotonic() < deadline:
            self.idle_progress += 1
            if self._idle_hook is not None:
                self._idle_hook()
            self._shutdown.wait(0.05)

    def _serve(self, sess: DriveSession) -> None:
        """Idle supervision and jobs until shutdown (the tick thread's main loop)."""
        proto = sess.protocol
        period = self.site.tick.period_s / IDLE_CALLS_PER_PERIOD
        monotonic = time.monotonic
        shutdown = self._shutdown
        queue = self.queue
        next_t = monotonic()
        while not shutdown.is_set():
            proto.service_idle(monotonic())
            self.idle_progress += 1
            if proto.events_pending:
                self._idle_events(proto.poll_events())
            if self._idle_hook is not None:
                self._idle_hook()
            if self._needs_recovery or not (self._settling or _all_enabled(proto)):
                self._recover(proto)  # at once: a queued job then finds the drives ready
                self._set_state(DaemonState.IDLE, "drives recovered, zero torque")
                next_t = monotonic()
                continue
            if queue.pending:
                item = queue.start_next()
                if item is not None:
                    self._run_one(sess, item)
                    next_t = monotonic()
                    continue
            elif self._settling:
                self._settle(proto)
                next_t = monotonic()
                continue
            next_t += period
            delay = next_t - monotonic()
            if delay > 0.0:
                shutdown.wait(delay)
            else:
                next_t = monotonic()

    def _idle_events(self, events: list[DriveEvent], *, recovering: bool = False) -> None:
        """Log the drives' events between jobs; a fault is noted for status and, unless
        the drives are being recovered already, makes the daemon recover them."""
        for ev in events:
            if ev.is_fault:
                self.note_drive_fault(ev)
                if not recovering:
                    # a lost heartbeat alone leaves the drives enabled: they are
                    # recovered before the next job; a drive's fault at once
                    if ev.kind is DriveEventKind.HEARTBEAT_LOST:
                        self._recover_before_job = True
                    else:
                        self._needs_recovery = True
                    self.last_fault = f"node {ev.node_id}: {ev.kind.value}: {ev.detail}"
                self.log.warning(
                    "drive fault while idle", node=ev.node_id, kind=ev.kind.value, detail=ev.detail
                )
            else:
                self.log.info("drive event", node=ev.node_id, kind=ev.kind.value, detail=ev.detail)

    def _idle_for(self, seconds: float) -> None:
        """Keep the drives supervised for ``seconds`` (tick thread, outside jobs)."""
        proto = self._session.protocol if self._session is not None else None
        period = self.site.tick.period_s / IDLE_CALLS_PER_PERIOD
        end = time.monotonic() + seconds
        while proto is not None and not self._shutdown.is_set():
            now = time.monotonic()
            if now >= end:
                return
            proto.service_idle(now)
            self.idle_progress += 1
            if proto.events_pending:
                self._idle_events(proto.poll_events(), recovering=True)
            self._shutdown.wait(min(period, end - now))

    def _recover(self, proto: DriveProtocol) -> None:
        """After a fault or either stop (:mod:`daemon.recovery`): wait for the arm to come to
        rest, then fault reset and enable with retries; raise _Unrecoverable if not."""
        fault = f" after {self.last_fault}" if self.last_fault else ""
        self._set_state(DaemonState.RECOVERING, "waiting for the arm to come to rest" + fault)
        self.log.info("recovering the drives", last_fault=self.last_fault)
        with self._blocking():
            waited = wait_for_rest(
                proto, range(proto.n_joints), self._idle_for, period_s=self.site.tick.period_s
            )
            if waited is None:
                self.log.warning("the arm still moved when the faults were reset")
            self._set_state(DaemonState.RECOVERING, "resetting the drive faults" + fault)
            try:
                attempts = reset_and_enable(proto, self._idle_for)
            except RecoveryFailed as exc:
                raise _Unrecoverable(str(exc)) from exc
        if proto.events_pending:
            self._idle_events(proto.poll_events(), recovering=True)
        self._needs_recovery = False
        self._recover_before_job = False
        for entry in self.drive_faults:
            entry["cleared"] = True
        self.recoveries += 1
        self.log.info(
            "drives recovered",
            rest_wait_s=round(waited, 3) if waited is not None else None,
            attempts=attempts,
        )

    def _settle(self, proto: DriveProtocol) -> None:
        """After a job's normal end (servo off): supervise until the arm is at rest
        (:func:`daemon.recovery.wait_for_rest`), then enable the drives at zero torque.
        A queued job ends the wait at once (its start enables the drives); a drive that
        cannot be enabled makes the daemon recover them. Not a recovery: no fault."""
        last = self.state_reason  # "last job N completed": status keeps saying it
        self._set_state(DaemonState.IDLE, f"{last}; the arm coming to rest (drives disabled)")
        with self._blocking():
            waited = wait_for_rest(
                proto,
                range(proto.n_joints),
                self._idle_for,
                period_s=self.site.tick.period_s,
                give_up=lambda: self.queue.pending or self._shutdown.is_set(),
            )
            if self.queue.pending or self._shutdown.is_set():
                return
            self._settling = False
            if waited is None:
                self.log.warning("the arm still moved when the drives were enabled")
            try:
                proto.enable()
            except (SmdobError, OSError) as exc:
                self._needs_recovery = True
                self.last_fault = f"enabling the drives after the job failed: {exc}"
                return
        self._set_state(DaemonState.IDLE, last)

    def note_drive_fault(self, event: DriveEvent) -> None:
        """Keep a drive's fault for ``status`` (node, name, kind, code, text; ``cleared``
        once a recovery has reset it); the last :data:`MAX_DRIVE_FAULTS` are kept."""
        names = {n.node_id: n.name for n in self.site.nodes}
        code = event.code if isinstance(event, EmcyEvent) else None
        self.drive_faults.append(
            {
                "node": event.node_id,
                "name": names.get(event.node_id, "bus"),
                "kind": event.kind.value,
                "code": f"0x{code:04X}" if code is not None else None,
                "text": event.detail,
                "cleared": False,
            }
        )
        del self.drive_faults[:-MAX_DRIVE_FAULTS]

    def _run_one(self, sess: DriveSession, item: QueuedJob) -> None:
        record = item.record
        proto = sess.protocol
        if self._recover_before_job:
            try:
                self._recover(proto)
            except _Unrecoverable as exc:
                self.queue.refuse(item, str(exc))
                raise
        self._settling = False  # the job's start enables the drives (TickLoop)
        self._set_state(DaemonState.RUNNING, f"job {record.id} {record.name}")
        self.log.info("job started", job=record.id, name=record.name, file=record.file)
        metadata = self._metadata(item)
        try:
            with self._blocking():
                outcome = run_job(sess, item.config, self.site.results_dir, record.stop, metadata)
        except Exception as exc:
            # Nothing of the job ran (recording, build or measurement failed): torque is 0.
            reason = f"the job could not start: {operator_text(exc)}"
            try:
                proto.zero_torque()
            except (SmdobError, OSError) as zexc:
                reason += f"; zero torque failed: {zexc}"
                self._needs_recovery = True
            self.queue.finish(record, JobState.FAULTED, reason, {})
            self.log.error("job failed to start", job=record.id, reason=reason)
            self._set_state(DaemonState.IDLE, f"last job {record.id} faulted")
            return
        state = JobState(outcome.status.value)
        reason = outcome.reason
        if outcome.status is JobStatus.STOPPED and record.stop_reason:
            reason = record.stop_reason
        result = outcome_result(outcome)
        result["analysis"] = "pending" if outcome.recording else "no recording"
        self._total_missed += outcome.missed_deadlines
        for event in sess.loop.fault_events:
            self.note_drive_fault(event)
        if outcome.status is JobStatus.FAULTED:
            self._needs_recovery = True
            self.last_fault = reason
        elif outcome.status is JobStatus.COMPLETED and sess.loop.braked_after_job:
            self._settling = True  # servo off at the end: enabled once the arm is at rest
        elif not _all_enabled(proto):  # a stop: disabled (a stop now: quick-stopped first)
            self._needs_recovery = True
            self.last_fault = f"job {record.id} {reason}"
        self.queue.finish(record, state, reason, result)
        log = self.log.error if outcome.status is JobStatus.FAULTED else self.log.info
        log(
            "job ended",
            job=record.id,
            status=state.value,
            reason=reason,
            ticks=outcome.ticks,
            missed_deadlines=outcome.missed_deadlines,
            recording=outcome.recording,
        )
        if outcome.recording:  # its own thread and process: the next job does not wait
            threading.Thread(
                target=self._analyse,
                args=(record, outcome.recording),
                name="smdob-analysis",
                daemon=True,
            ).start()
        self._set_state(DaemonState.IDLE, f"last job {record.id} {state.value}")

    def _analyse(self, record: JobRecord, path: str) -> None:
        # Started by the tick thread: SCHED_OTHER by reset-on-fork, but its CPU pinning is
        # inherited: unpin it (back to the process's CPU set).
        with suppress(OSError):
            os.sched_setaffinity(0, self._process_cpus)
        try:
            figures = analyse_in_child(
                path,
                record.duration_s,
                self.site.tick.period_s,
                self.options.analysis_timeout_s,
                avoid_cpus=self.site.realtime.cpu_affinity,
            )
        except (AnalysisError, OSError) as exc:
            record.result["analysis"] = f"failed: {exc}"
            self.log.warning("recording analysis failed", job=record.id, error=str(exc))
            return
        record.result.update(figures)
        record.result["analysis"] = "done"

    def _metadata(self, item: QueuedJob) -> dict[str, dict[str, str]]:
        record = item.record
        rt = self.realtime.metadata() if self.realtime is not None else {}
        return {
            "job": {"file": record.file, "name": record.name, "yaml": item.yaml_text},
            METADATA_REALTIME: rt,
            METADATA_DAEMON: {
                "job_id": record.id,
                "pid": str(os.getpid()),
                "site": self.site.file,
                "submitted_epoch_s": f"{record.submitted_epoch_s:.3f}",
            },
        }

    def _set_state(self, state: DaemonState, reason: str) -> None:
        self.state = state
        self.state_reason = reason

    # ================================================================== requests

    def handle(self, request: Request) -> Response:
        """Answer one control request (the control socket's thread; short, no tick work)."""
        op = request.get("op")
        if op == "status":
            return {"ok": True, **self.status()}
        if op == "jobs":
            return {"ok": True, **self.jobs()}
        if op == "submit":
            file = request.get("file")
            text = request.get("yaml")
            if not isinstance(file, str) or not isinstance(text, str):
                raise RequestError('submit needs "file" (the job file name) and "yaml" (its text)')
            return {"ok": True, "job": self.submit_text(file, text).as_dict()}
        if op == "stop":
            now = request.get("now", False)
            if not isinstance(now, bool):
                raise RequestError('stop takes "now": true or false')
            if now:
                running = self.queue.stop_running(
                    "stopped at once by the operator (smdob stop --now)", StopKind.NOW
                )
            else:
                running = self.queue.stop_running("stopped by the operator (smdob stop)")
            cancelled = self.queue.cancel_all("cancelled by smdob stop")
            return {
                "ok": True,
                "stopping": running.as_dict() if running is not None else None,
                "cancelled": [r.id for r in cancelled],
            }
        if op == "cancel":
            job_id = request.get("id")
            if not isinstance(job_id, str):
                raise RequestError('cancel needs "id" (a job id, see smdob jobs)')
            record = self.queue.cancel(job_id, "cancelled by the operator (smdob cancel)")
            return {"ok": True, "job": record.as_dict()}
        raise RequestError(f"unknown op {op!r} (status, jobs, submit, stop, cancel)")

    def submit_text(self, file: str, text: str) -> JobRecord:
        """Validate a job file's text against the site and queue it (control thread).

        Raises ConfigError (the file is wrong; nothing queued) or DaemonError (the daemon
        cannot take jobs now, with the reason).
        """
        if self._shutdown.is_set():
            raise DaemonError("the daemon is shutting down")
        if self.state is DaemonState.UNAVAILABLE:
            raise DaemonError(f"the drives are unavailable, job refused: {self.state_reason}")
        config = parse_job(parse_yaml_text(text, file), file, self.site)
        check_job(config, self.site)  # pre-flight: a job the sampled loop cannot run
        record = self.queue.submit(config, text)
        self.log.info("job queued", job=record.id, name=record.name, file=file)
        return record

    def status(self) -> dict[str, object]:
        """The daemon's state, current job, progress, timing health, real time."""
        loop = self._loop
        running = self.queue.running
        queued, _, history = self.queue.snapshot()
        last = self.queue.last_finished()
        current: dict[str, object] | None = None
        if running is not None:
            current = running.as_dict()
            if loop is not None:
                current["phase"] = loop.phase.value
                current["progress"] = round(loop.progress, 4)
                current["tick"] = loop.current_tick
        timing: dict[str, object] = {"missed_deadlines_total": self._total_missed}
        if last is not None:
            r = last.result
            timing["last_job"] = {
                "id": last.id,
                "missed_deadlines": r.get("missed_deadlines"),
                "feedback_timeouts": r.get("feedback_timeouts"),
                "lateness_p99_us": r.get("lateness_p99_us"),
                "lateness_max_us": r.get("lateness_max_us"),
            }
        if loop is not None:
            timing["late_warnings"] = loop.late_warning.hits
            timing["feedback_warnings"] = loop.feedback_warning.hits
        return {
            "state": self.state.value,
            "reason": self.state_reason,
            "current_job": current,
            "queued": len(queued),
            "finished": len(history),
            "last_job": last.as_dict() if last is not None else None,
            "timing": timing,
            "realtime": self.realtime.as_dict() if self.realtime is not None else None,
            "watchdog": {
                "interval_s": self.notifier.watchdog_interval_s(),
                "pings": self.watchdog_pings,
            },
            "drive_faults": list(self.drive_faults),
            "bring_ups": self.bring_ups,
            "recoveries": self.recoveries,
            "site": self.site.file,
            "socket": str(self.server.path),
            "pid": os.getpid(),
            "uptime_s": round(time.time() - self.started_epoch_s, 3),
        }

    def jobs(self) -> dict[str, object]:
        """The queue, the running job and the history (oldest first) with results."""
        queued, running, history = self.queue.snapshot()
        return {
            "queued": [r.as_dict() for r in queued],
            "running": running.as_dict() if running is not None else None,
            "history": [r.as_dict() for r in history],
        }

    def status_text(self) -> str:
        """The ``STATUS=`` line: state, current job (phase, progress to 10 %), queue."""
        text = f"{self.state.value}: {self.state_reason}"
        running = self.queue.running
        loop = self._loop
        if running is not None and loop is not None:
            pct = math.floor(loop.progress * 10.0) * 10
            text = f"running {running.id} {running.name} ({loop.phase.value}, {pct}%)"
        queued = len(self.queue.snapshot()[0])
        if queued:
            text += f"; {queued} queued"
        return text
