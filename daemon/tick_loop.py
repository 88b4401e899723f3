"""The real-time tick loop: one job, tick by tick, on absolute deadlines.

Each tick runs stages built before the job, as ros2_control's read → update → write:

* wake-up (:mod:`daemon.tick_overrun`): the clock policy's wait for the tick's deadline;
  a late tick skips the periods it missed (counted, warned about by another thread) and
  the overrun budget turns too many of them into a fault;
* phases (:mod:`daemon.tick_phases`): spin-up, approach, run, return, ramp-down, and the
  two stops (:mod:`daemon.stop_request`): a controlled one moves the arm to rest first,
  a stop now zeroes the torque at that tick and quick-stops like a fault; after the last
  tick of a normal end, as of a controlled stop, the drives are disabled (servo off: the
  dynamic brakes hold the hanging arm), and the next job's start enables them if nobody
  did meanwhile;
* **read** (:mod:`daemon.tick_read`): SYNC, then every drive's feedback before the
  deadline kept on the tick's grid, and the drives' events;
* **estimate and update** (:mod:`daemon.tick_control`): joint positions (a joint whose
  feedback is missing is extrapolated, a late sample used at its own instant), link 3's
  speed, the velocity filter, trajectory, nominal controller (eq. (4)), observer, limits
  (:class:`smdob.control_step.ControlStep`);
* **safety** (:mod:`daemon.tick_safety`): drive states, finite values, the site's limits;
* **write** (:mod:`daemon.tick_write`): the RPDOs, ramped down or zeroed on a fault;
* **record** (:mod:`daemon.tick_record`): one slot of the recording.

Each stage returns a :class:`~daemon.tick_outcome.StageStatus` and reports a fault into
the job's :class:`~daemon.tick_outcome.FaultLatch`. Any fault (feedback timeout, EMCY or
statusword fault, lost heartbeat, overrun budget, NaN or inf, a limit, a bus error)
zeroes the torque in the same tick's write stage (so it acts from the next SYNC), then
quick stop and disable through the drive protocol. The job ends FAULTED with its reason
and the tick at which the safe state was commanded; the recording is closed with the
fault.

Nothing in the loop formats strings or logs per tick: it fills preallocated numbers and
sets flags; the throttled warnings are emitted by another thread (``poll_warnings``).
"""

from __future__ import annotations

import functools
import gc
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Protocol

from daemon.clock import Clock, ClockKind
from daemon.config import SiteConfig
from daemon.job_build import BuiltJob
from daemon.logs import ThrottledWarning, get_logger
from daemon.recording import Recorder
from daemon.recording_layout import LogLevel, RecordingStatus
from daemon.sched_probe import ThreadSchedProbe
from daemon.stop_request import StopRequest
from daemon.tick_control import ControlStage, JointFeedback, SpinSpeed
from daemon.tick_outcome import FaultKind, FaultLatch, JobOutcome, JobStatus, StageStatus
from daemon.tick_overrun import OverrunPolicy
from daemon.tick_phases import RAMP_DOWN_TICKS, SPIN_UP_S, JobPhases, Phase
from daemon.tick_read import ReadStage
from daemon.tick_record import RecordStage
from daemon.tick_safety import SafetyStage
from daemon.tick_state import TickState
from daemon.tick_write import WriteStage
from drivers.base import DriveEvent, DriveProtocol, DriveState
from hilcore.errors import BusError

__all__ = [
    "RAMP_DOWN_TICKS",
    "SPIN_UP_S",
    "FaultKind",
    "FinishWith",
    "JobOutcome",
    "JobStatus",
    "Phase",
    "StopFlag",
    "TickLoop",
]

STOPPED_NOW_REASON = "stopped at once by the operator: torque off, quick stop"

SWITCH_INTERVAL_S = 0.0002
"""The interpreter's thread switch interval while a job runs (default 5 ms): another
thread holding the GIL then delays a waking tick by at most this much."""


FinishWith = Callable[[Callable[[], None]], None]
"""``finish_with(finish)`` calls ``finish`` (which closes the job's recording and never
raises) the caller's way, e.g. while the drives stay supervised (daemon.job_runner)."""


class StopFlag(Protocol):
    """What the loop polls to stop early: a :class:`~daemon.stop_request.StopRequest`
    (either stop), or a :class:`threading.Event` (a controlled stop)."""

    def is_set(self) -> bool:  # pragma: no cover
        """True once the loop is asked to stop."""
        ...


def _never() -> bool:
    return False


class _CanTap:
    """Feeds every frame of the master's tick path to the recording's ``/can`` channel,
    stamped with the current tick's job time. Tick-safe: one call and one
    ``struct.pack_into`` per frame, no allocation."""

    __slots__ = ("_record", "t_s")

    def __init__(self, recorder: Recorder) -> None:
        self._record = recorder.record_can
        self.t_s = 0.0

    def __call__(self, can_id: int, data: bytes | bytearray, direction: int) -> None:
        self._record(self.t_s, can_id, data, direction)


@dataclass(slots=True)
class _Pipeline:
    """The stages of one job's tick, built before its first tick."""

    state: TickState
    latch: FaultLatch
    phases: JobPhases
    overrun: OverrunPolicy
    read: ReadStage
    control: ControlStage
    safety: SafetyStage
    write: WriteStage
    record: RecordStage | None
    t_first_s: float


class TickLoop:
    """Runs jobs on one drive protocol with one clock policy.

    The protocol must be brought up (drives enabled). The loop owns nothing else: the
    daemon supplies jobs, recorders and the stop flag. The controller's joints 1–2 are the
    site's torque drives of joints 0 and 1, the spinning link its velocity drive.
    """

    def __init__(self, protocol: DriveProtocol, site: SiteConfig, clock: Clock) -> None:
        self.protocol = protocol
        self.site = site
        self.clock = clock
        self.period_s = site.tick.period_s
        self.feedback_deadline_s = site.tick.feedback_deadline_s
        self.joint_indices = (
            site.joint_drive(0).joint_index,
            site.joint_drive(1).joint_index,
            site.spin_drive.joint_index,
        )
        """Protocol indices of the controller's joints 1 and 2 and of the spinning link."""
        log = get_logger("smdob.tick")
        self.late_warning = ThrottledWarning(log, "tick deadline missed", interval_s=1.0)
        self.feedback_warning = ThrottledWarning(log, "tick feedback incomplete", interval_s=1.0)
        self._live: _Pipeline | None = None
        """The running job's stages (None between jobs): what the properties below read."""
        self._ticks_before = 0
        self._last_ticks = 0
        self._last_progress = 0.0
        self._sched_probe = ThreadSchedProbe()
        self.fault_events: list[DriveEvent] = []
        """The drives' fault events of the current (else the last) job."""
        self.braked_after_job = False
        """Whether the last job ended normally and left the drives disabled (servo off:
        their dynamic brakes stop the hanging arm): the next job enables them at its start
        (:meth:`enable_after_servo_off`), unless the daemon has done so meanwhile."""

    # Read by other threads (status, progress, the watchdog) while the tick writes: each
    # reads the running job's state, nothing is written per tick for them.

    @property
    def phase(self) -> Phase:
        """Where the current job is (DONE between jobs)."""
        live = self._live
        return live.phases.phase if live is not None else Phase.DONE

    @property
    def progress(self) -> float:
        """Fraction of the current (else the last) job's ticks done."""
        live = self._live
        return live.phases.progress(live.state.k) if live is not None else self._last_progress

    @property
    def current_tick(self) -> int:
        """Ticks run so far by the current (else the last) job."""
        live = self._live
        return live.state.ticks if live is not None else self._last_ticks

    @property
    def watchdog_tick(self) -> int:
        """Ticks run by this loop in all jobs: the systemd watchdog pings only while it moves."""
        live = self._live
        return self._ticks_before + (live.state.ticks if live is not None else 0)

    def poll_warnings(self) -> None:
        """Emit the throttled tick warnings (call from a non-tick thread)."""
        self.late_warning.poll()
        self.feedback_warning.poll()

    # ------------------------------------------------------------------ a job

    def run_job(
        self,
        built: BuiltJob,
        stop: StopFlag,
        recorder: Recorder | None = None,
        *,
        spin_up_s: float = SPIN_UP_S,
        finish_with: FinishWith | None = None,
    ) -> JobOutcome:
        """Run one job to its end; returns how it ended. Blocking (this is the tick thread).

        Raises nothing for faults of the arm or the bus (they end the job FAULTED); a
        programming error is turned into a FAULTED job too, after the safe state. The
        recording is closed after the last tick through ``finish_with`` if given (the job
        runner's: the drives stay supervised while the writer finishes the file).
        """
        wall0 = time.perf_counter()
        switch_interval = sys.getswitchinterval()
        gc_disabled = False
        if self.site.realtime.freeze_gc and gc.isenabled():
            # No collection here: a full one takes longer than the drives' RPDO watchdog
            # with scipy and matplotlib loaded (docs/BENCHMARKS.md). The heap is frozen once
            # before bring-up (``daemon.job_runner.freeze_baseline_heap``); a job only
            # disables the GC.
            gc.disable()
            gc_disabled = True
        sys.setswitchinterval(SWITCH_INTERVAL_S)
        outcome = JobOutcome(JobStatus.FAULTED, "not run", FaultKind.INTERNAL)
        interrupted: BaseException | None = None
        try:
            self._drain_stale_events(recorder)
            can_tap = None
            if recorder is not None:
                can_tap = _CanTap(recorder)
                self.protocol.frame_tap = can_tap
            outcome = self._run(built, stop, recorder, can_tap, spin_up_s)
        except Exception as exc:  # outside the tick body (set-up, safe state): still safe
            outcome = JobOutcome(
                JobStatus.FAULTED, f"{type(exc).__name__}: {exc}", FaultKind.INTERNAL
            )
            self._safe_state(recorder)
        except BaseException as exc:  # KeyboardInterrupt, SystemExit: safe state, re-raise
            outcome = JobOutcome(
                JobStatus.FAULTED, f"interrupted: {type(exc).__name__}", FaultKind.INTERNAL
            )
            interrupted = exc
            self._safe_state(recorder)
        finally:
            sys.setswitchinterval(switch_interval)
            if gc_disabled:
                gc.enable()
            self._retire()
            self.protocol.frame_tap = None
            outcome.wall_s = time.perf_counter() - wall0
            if recorder is not None:
                finish = functools.partial(self._finish_recording, recorder, built, outcome)
                if finish_with is not None:
                    finish_with(finish)
                else:
                    finish()
        if interrupted is not None:
            raise interrupted
        return outcome

    def _retire(self) -> None:
        """The job is over: keep its last tick count and progress, count its ticks."""
        live = self._live
        if live is not None:
            self._last_ticks = live.state.ticks
            self._last_progress = live.phases.progress(live.state.k)
            self._live = None
            self._ticks_before += live.state.ticks

    def _pipeline(
        self, built: BuiltJob, recorder: Recorder | None, deadline_s: float, spin_up_s: float
    ) -> _Pipeline:
        """Build every stage of the job's tick (before its first tick; not tick-safe)."""
        proto = self.protocol
        clock = self.clock
        period = self.period_s
        i1, i2, i3 = self.joint_indices
        self.fault_events.clear()
        t_first = -(built.approach_s + spin_up_s)
        t_prev = t_first - period
        state = TickState(deadline_s, t_prev, proto.positions_rad[i1], proto.positions_rad[i2])
        latch = FaultLatch()
        phases = JobPhases(built, period, spin_up_s, functools.partial(proto.spin, False))
        fb_deadline = clock.feedback_timeout_s(self.feedback_deadline_s)
        overrun = OverrunPolicy(
            self.site.overrun,
            period,
            fb_deadline,
            latch,
            self.late_warning,
            self.feedback_warning,
        )
        control = ControlStage(
            built.step,
            phases,
            JointFeedback(proto, i1),
            JointFeedback(proto, i2),
            SpinSpeed(proto, i3, t_prev),
            period_s=period,
            t_first_s=t_first,
            realtime=clock.kind is ClockKind.REALTIME,
            protocol=proto,
        )
        record = None
        if recorder is not None:
            record = RecordStage(
                recorder,
                proto,
                (i1, i2, i3),
                control,
                overrun,
                self._sched_probe,
                period,
                lockstep=clock.kind is ClockKind.LOCKSTEP,
            )
        return _Pipeline(
            state=state,
            latch=latch,
            phases=phases,
            overrun=overrun,
            read=ReadStage(
                proto, clock, fb_deadline, deadline_s, overrun, latch, recorder, self.fault_events
            ),
            control=control,
            safety=SafetyStage(self.site, proto, control, built.step.observer, latch),
            write=WriteStage(proto, (i1, i2), phases, latch),
            record=record,
            t_first_s=t_first,
        )

    def _run(
        self,
        built: BuiltJob,
        stop: StopFlag,
        recorder: Recorder | None,
        can_tap: _CanTap | None,
        spin_up_s: float,
    ) -> JobOutcome:
        """The job's ticks: start the spin, build the stages, tick until the end or a fault."""
        proto = self.protocol
        i1, i2, _ = self.joint_indices
        self.enable_after_servo_off()
        # Start: spin link 3, zero torque on joints 1–2, the filter at the measured posture.
        proto.spin(True)
        proto.command_torque_nm[i1] = 0.0
        proto.command_torque_nm[i2] = 0.0
        built.step.filter.reset(proto.positions_rad[i1], proto.positions_rad[i2])
        # Every stage is built before the job's time axis starts, whose origin is the first
        # tick's deadline (job time 0, what Clock.start returns): building them took about
        # 0.5 ms, and started before, the job's first ticks woke that much late and up to
        # four in a row missed their feedback deadline (docs/BENCHMARKS.md, "Sixth pass").
        p = self._pipeline(built, recorder, 0.0, spin_up_s)
        self._live = p
        p.state.deadline_s = self.clock.start()
        state = p.state
        latch = p.latch
        try:
            self._ticks(p, stop, can_tap)
        except BusError as exc:
            latch.set(FaultKind.BUS_ERROR, f"bus error: {exc}")
        except Exception as exc:  # any bug must still end in the safe state
            latch.set(FaultKind.INTERNAL, f"{type(exc).__name__}: {exc}")
        self._sched_probe.close()
        outcome = JobOutcome(
            JobStatus.COMPLETED,
            ticks=state.ticks,
            missed_deadlines=p.overrun.missed,
            feedback_timeouts=p.overrun.feedback_timeouts,
            job_time_s=state.t_job_s,
        )
        if latch.kind is not None:
            outcome.status = JobStatus.FAULTED
            outcome.fault = latch.kind
            outcome.reason = latch.reason
            outcome.fault_tick = state.k
            outcome.safe_state_tick = state.k
            self._safe_state(recorder)
        elif p.phases.halted:
            outcome.status = JobStatus.STOPPED
            outcome.reason = STOPPED_NOW_REASON
            outcome.safe_state_tick = state.k
            self._safe_state(recorder)
        else:
            proto.spin(False)
            if p.phases.stopping:
                outcome.status = JobStatus.STOPPED
                outcome.reason = "stopped by the operator"
            self._servo_off(recorder)
            self.braked_after_job = not p.phases.stopping
        return outcome

    def _ticks(self, p: _Pipeline, stop: StopFlag, can_tap: _CanTap | None) -> None:
        """Tick until the ramp-down ends or a fault is latched.

        The loop body: wake-up (the overrun policy, on a late tick or when its window
        ends), phases (where they can change), read, estimate and update, safety, stop,
        write, record. The stages' statuses steer it: a fault of the wake-up holds the
        phases, a stop is taken only after a safe tick, a faulted write or a stop now
        ends the job.
        Tick-safe by construction: every stage is.
        """
        clock = self.clock
        period = self.period_s
        state = p.state
        phases = p.phases
        overrun = p.overrun
        on_wake = overrun.on_wake
        read = p.read.run
        control = p.control.run
        safety = p.safety.run
        write = p.write.run
        record = p.record.run if p.record is not None else None
        t_first = p.t_first_s
        stop_is_set = stop.is_set
        stop_now = stop.now if isinstance(stop, StopRequest) else _never
        ok = StageStatus.OK
        fault = StageStatus.FAULT
        while True:
            wake = clock.wait_until(state.deadline_s)
            late = state.late_s = wake - state.deadline_s
            if can_tap is not None:
                can_tap.t_s = t_first + wake  # the frames of this tick
            woke = ok
            if late >= period or state.k >= overrun.next_check_k:
                woke = on_wake(state)
            if state.k >= phases.next_change_k:
                phases.at_tick(state.k, woke is fault)
            read(state)
            control(state)
            if safety(state) is not fault and stop_is_set():
                if stop_now():
                    phases.halt()
                else:
                    phases.stop(state.k, state.t_job_s)
            written = write(state)
            state.ticks += 1
            if record is not None:
                record(state)
            if written is fault or phases.halted or (phases.ramp_left >= 0 and phases.end_tick()):
                return
            state.k += 1
            state.deadline_s += period

    # Helpers below are not called inside the tick.

    @staticmethod
    def _finish_recording(recorder: Recorder, built: BuiltJob, outcome: JobOutcome) -> None:
        """Close the recording with the job's status and reason (never raises)."""
        outcome.recording = str(recorder.path)
        try:
            recorder.event(
                LogLevel.ERROR if outcome.fault else LogLevel.INFO,
                f"job {built.config.name} {outcome.status.value}"
                + (f": {outcome.reason}" if outcome.reason else ""),
                name="smdob.tick",
            )
            recorder.finish(RecordingStatus(outcome.status.value), outcome.reason)
        except Exception as exc:  # the outcome matters more than its record
            note = f"recording not closed cleanly: {type(exc).__name__}: {exc}"
            outcome.reason = f"{outcome.reason}; {note}" if outcome.reason else note

    def _drain_stale_events(self, recorder: Recorder | None) -> None:
        """Record the drive events queued before this job (between jobs nobody polls them).

        They are history (e.g. the EMCYs of a previous fault and its reset), not faults of
        this job: a drive that is still not enabled faults the job at its first tick
        through the state check. Not for the tick.
        """
        proto = self.protocol
        if not proto.events_pending:
            return
        for ev in proto.poll_events():
            if recorder is not None:
                recorder.event(
                    LogLevel.WARNING if ev.is_fault else LogLevel.INFO,
                    f"before the job: node {ev.node_id}: {ev.kind.value}: {ev.detail}",
                    name="smdob.drives",
                )

    def _servo_off(self, recorder: Recorder | None) -> None:
        """The end of a job or of a controlled stop: the arm is back at rest under control
        and the torque ramped off, now the drives are disabled, so that their dynamic brakes
        bring the hanging arm to rest (at zero torque it would swing on, undamped, with
        whatever motion the controller left: 0.11 rad/s on joint 2 after the 1 rad step).
        The daemon enables them again once the arm is at rest (:mod:`daemon.recovery`), or
        the next job at its start. Blocking; after the job's last tick."""
        try:
            self.protocol.disable()
        except Exception as exc:  # the job is over either way; recovery will see the states
            if recorder is not None:
                recorder.event(
                    LogLevel.ERROR, f"disable after the job failed: {exc}", name="smdob.safety"
                )

    def enable_after_servo_off(self) -> None:
        """Enable the drives (zero torque) if the previous job's normal end disabled them
        and nobody enabled them since; a drive in fault is left for the first tick's state
        check to report. The job runner calls it before it measures the arm's posture;
        :meth:`run_job` again (then a no-op) for callers that do not. Blocking; before the
        job's first tick, not inside it."""
        if not self.braked_after_job:
            return
        self.braked_after_job = False
        states = self.protocol.states
        if DriveState.FAULT in states or all(s is DriveState.ENABLED for s in states):
            return
        self.protocol.enable()

    def _safe_state(self, recorder: Recorder | None) -> None:
        """Zero torque, quick stop, disable — each attempted even if the one before failed."""
        proto = self.protocol
        for what, action in (
            ("zero torque", proto.zero_torque),
            ("quick stop", proto.quick_stop),
            ("disable", proto.disable),
        ):
            try:
                action()
            except Exception as exc:  # every step is attempted, whatever the one before did
                if recorder is not None:
                    recorder.event(
                        LogLevel.ERROR,
                        f"{what} failed: {type(exc).__name__}: {exc}",
                        name="smdob.safety",
                    )
        try:
            proto.spin(False)
        except Exception as exc:
            if recorder is not None:
                recorder.event(
                    LogLevel.ERROR, f"stopping the spin failed: {exc}", name="smdob.safety"
                )
