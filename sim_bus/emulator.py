"""The emulated arm on a CAN bus: three CiA 402 drives and the truth plant.

:class:`ArmEmulator` is a peer on a python-can bus (``virtual`` in-process, SocketCAN
``vcan0`` or a real ``can0`` alike). It reads every frame, hands it to the addressed
:class:`~sim_bus.drive.EmulatedDrive`, and sends what the drives answer, through the fault
injector and the bus timing model. It owns the :class:`~sim_bus.plant.ArmPlant`.

Two clocks (:class:`~sim_bus.config.TimingMode`):

- **lockstep**: SYNC k happens at simulated time k·T (T = 0x1006 of the first drive if
  set, else ``period_s``). On SYNC k the drives poll their timers at t_k, latch their RPDOs,
  sample the plant and send TPDO1; then the plant advances over [t_k, t_k + T] under the
  commands now active. Frames between SYNCs are stamped t_k. Deterministic: the same
  master frames give the same answers, bit for bit. Answers go out at once.
- **realtime**: the plant advances on the wall clock (at every event and at least every
  period) whether or not SYNCs come, so late or missing SYNCs and commands have their
  physical effect. Every frame takes effect at its receipt (the bus's receive timestamp),
  not when this process gets round to it. A SYNC is answered first: at a poll
  ``PRE_ADVANCE_LEAD`` of a period before the next SYNC is due (off the receive path),
  the plant is integrated up to the SYNC's expected instant, under the commands the drives
  latched at the last SYNC (which hold until the next one), and the drives sample it
  there (:meth:`ArmEmulator.pre_advance`); the SYNC's instant is the master's grid,
  tracked over the SYNCs. When the SYNC arrives within :data:`SAMPLE_TOLERANCE` of that
  instant, the drives pack their TPDOs from that sample and the statusword as it stands,
  and the TPDOs are handed to the bus timing model at once; only then is the plant
  brought to the receipt, do the drives' timers run and the RPDOs latch, so a TPDO shows
  the drive at the SYNC's instant, before the command it latches (a SYNC farther from
  its instant is sampled at its receipt: ``stats.syncs_sampled_late``).
  :attr:`ArmEmulator.answers` logs how long the answer took
  (:attr:`ArmEmulator.grid_answers` for the SYNCs on the grid). An emulator alone in its
  process waits for a SYNC due within :data:`SYNC_SPIN_S` awake. Lockstep keeps the order
  latch, sample, send (a lockstep master waits for the answer anyway). Answers are queued in a
  :class:`~sim_bus.bus_timing.TransmitScheduler` and released in arbitration order, each
  at the end of its wire time, counted from the SYNC's receipt plus the drive's
  ``processing_delay_s``; a frame whose wire time has ended by the time the emulator has
  it ready is handed on at once, and an emulator alone in its process waits awake for the
  last frame queued over the last :data:`HANDON_SPIN_S` of its wire time, so that the
  feedback's last TPDO is not a wake-up's latency late. A real drive
  samples on every SYNC within microseconds; this process can be descheduled for tens of
  milliseconds and then find a backlog of SYNCs in its socket. Their sampling instants
  have passed, so only the newest SYNC of a backlog is answered (the older ones are
  counted in ``stats.syncs_unanswered``); the RPDOs in between are still handled in
  order, so the drive latches the last command before the SYNC it answers. Answering the
  whole backlog would send a burst of TPDOs that all carry the same, late sample, each
  taken by the master as the answer to one of its later SYNCs. For the same reason a
  TPDO still waiting for the bus is replaced by the drive's next one (a PDO transmit
  buffer holds the newest sample), and a TPDO that the emulator only gets to hand on more
  than ``stale_tpdo_periods`` (2) periods after its SYNC arrived is dropped
  (``stats.tpdos_lost_to_stalls``), so a sample taken before a stall is never sent after
  it as if it were new. A frame a ``DelayFrames`` fault holds back waits in the scheduler
  until its time, under the same rules (the drive's next TPDO replaces a TPDO still
  waiting).

``start()`` / ``stop()`` run the emulator on its own thread; :meth:`ArmEmulator.process`
handles one frame synchronously (for tests that want no thread). :func:`run_emulator_process`
runs it on a site bus until a stop event (the ``smdob sim`` command and the separate-process
tests use it). The truth (:meth:`ArmEmulator.truth`, :attr:`ArmEmulator.on_sync_truth`)
is for in-process tests and never goes on the bus.
"""

from __future__ import annotations

import errno
import gc
import math
import os
import signal
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from types import FrameType
from typing import Final, Protocol, Self

import can

from drivers.bus_io import frame_sender, message_receiver
from drivers.cia402 import objects as o
from drivers.config import BusConfig, DriveRole
from hilcore.errors import ConfigError, SmdobError
from hilcore.timer_slack import REALTIME_TIMER_SLACK_NS, set_timer_slack_ns
from sim_bus.answer_timing import AnswerTimes, HandOnLateness
from sim_bus.bus_timing import BusStatistics, BusTimingModel, TransmitScheduler
from sim_bus.config import DriveIdentity, EmulatorConfig, TimingMode
from sim_bus.drive import EmulatedDrive, profile_for
from sim_bus.faults import (
    FRAME_CORRUPT,
    FRAME_DELAY,
    FRAME_DROP,
    BusOff,
    FaultInjector,
    FreezeEncoder,
    StopHeartbeat,
)
from sim_bus.plant import ArmPlant, SpinVelocityLoop

LOCKSTEP_RECV_TIMEOUT_S: Final = 0.05
"""How long the lockstep thread blocks in ``recv`` before checking for stop."""
REALTIME_MAX_WAIT_S: Final = 0.01
BRAKE_STEP_S: Final = 0.001
"""Longest plant step over which a dynamic brake's torque −b·q̇ is held (b·T/J ≤ 0.011 for
the three joints: the hold costs about 1 % of the brake's effect per step)."""
PRE_ADVANCE_LEAD: Final = 0.4
"""Real time: the period's integration, up to the next SYNC's expected instant, and the
drives' samples there run this fraction of a period before that instant
(:meth:`ArmEmulator.pre_advance`), so that nothing is integrated before a SYNC's answer.
At 0.2 the integration ran where the master's RPDOs are handled, shortly before the next
SYNC, and a stall of the process during it made the emulator late to that SYNC; 0.4 had
fewer late feedbacks in the smoke test's layout (docs/BENCHMARKS.md)."""
SAMPLE_TOLERANCE: Final = 0.1
"""Real time: how far (a fraction of the period) a SYNC may arrive from the instant the
drives sampled the plant for it and still be answered with that sample; farther, they
sample again at its receipt. The master's SYNC leaves 30-90 µs after its grid instant on
this project's VM (docs/BENCHMARKS.md), so the sample is taken within about that of the
SYNC, as a drive whose sampling clock follows the SYNC's mean phase would."""
SYNC_TRACKING_GAIN: Final = 0.125
"""Real time: the weight of one SYNC's arrival in the estimate of the master's grid, from
which the next pre-advance and sampling instant are scheduled (a first-order tracker:
jitter averaged over about eight SYNCs; a SYNC off by a quarter period or more re-anchors
it)."""
HANDON_SPIN_S: Final = 100e-6
"""Real time, the emulator alone in its process under SCHED_FIFO: the last stretch before
a frame's wire time ends, waited for awake instead of asleep
(:attr:`ArmEmulator.handon_spin_s`). A wake-up from ``select`` comes 30-60 µs late on
this project's VM (docs/BENCHMARKS.md); the feedback's last TPDO would reach the master
that much after its wire time."""
SYNC_SPIN_S: Final = 100e-6
"""Real time, the emulator alone in its process under SCHED_FIFO: how long before a SYNC's
expected instant it waits for the SYNC awake (:attr:`ArmEmulator.sync_spin_s`). Asleep, the SYNC's
handling began 70-80 µs after its receipt at the median on this project's VM (its
wake-up from ``select``), which was most of the answer time (docs/BENCHMARKS.md)."""
TIMER_SLACK_NS: Final = REALTIME_TIMER_SLACK_NS
"""Real time: the emulator process's timer slack (``PR_SET_TIMERSLACK``; Linux's default is
50 µs), so that a TPDO is handed on within microseconds of the end of its wire time."""

LINK_DOWN_RETRY_S = 0.01
"""How long the emulator waits before reading again from an interface that is down."""


class StopFlag(Protocol):
    """``threading.Event`` or ``multiprocessing.Event``."""

    def is_set(self) -> bool:  # pragma: no cover
        """True once the event is set."""
        ...

    def wait(self, timeout: float | None = None) -> bool:  # pragma: no cover
        """Block until the event is set or ``timeout`` s pass; True if it is set."""
        ...


@dataclass(frozen=True, slots=True)
class TruthSample:
    """The plant's true state at one instant (in-process tests only).

    ``tau_nm`` are the drives' joint torques acting from this instant on (a dynamic brake's
    torque, when a power stage is off, is not among them: it is part of what acts on the
    joint besides the drive); ``disturbance_nm`` is the lumped disturbance d of eq. (1) on
    joints 1-2 under those torques.
    """

    t_s: float
    q_rad: tuple[float, float, float]
    qd_rad_s: tuple[float, float, float]
    tau_nm: tuple[float, float, float]
    disturbance_nm: tuple[float, float]


Handler = Callable[[bytes | bytearray, float], None]


class ArmEmulator:
    """Three emulated drives and the arm's physics on one python-can bus."""

    def __init__(self, bus: can.BusABC, config: EmulatorConfig | None = None) -> None:
        """Build drives and plant (not for the tick). Drives boot on :meth:`start`."""
        self.bus = bus
        self._send_frame = frame_sender(bus)  # lean on virtual, SocketCAN, udp_multicast
        self._recv = message_receiver(bus)
        self.config = cfg = config if config is not None else EmulatorConfig()
        self.drives = tuple(sorted(_drives(cfg), key=lambda d: d.node_id))
        by_joint: list[EmulatedDrive | None] = [None, None, None]
        for drive in self.drives:
            by_joint[drive.joint - 1] = drive
        self._j1, self._j2, self._j3 = by_joint
        cpr = tuple(d.config.counts_per_rev if d is not None else 65536 for d in by_joint)
        self.plant = ArmPlant(
            q0=cfg.initial_state.q_rad,
            qd0=cfg.initial_state.qd_rad_s,
            max_substep_s=cfg.max_substep_s,
            counts_per_rev=(cpr[0], cpr[1], cpr[2]),
        )
        self.spin = self._j3.spin if self._j3 is not None else None
        self.faults = FaultInjector(cfg.faults, cfg.seed)
        self.timing = BusTimingModel(cfg.bitrate_bps, cfg.stuffing)
        self.stats = BusStatistics()
        self.scheduler = TransmitScheduler(self.timing)
        self.lock = threading.RLock()
        self.realtime = cfg.timing is TimingMode.REALTIME
        self.wall_clock: Callable[[], float] = time.time
        """The clock of the bus's receive timestamps, against which a TPDO's age is judged
        (:meth:`deliver_due`); replaceable in thread-less tests."""
        self.now_s = 0.0
        self.sync_count = 0
        self._sync_arrived_s = 0.0
        """``time.time()`` at which the SYNC being answered arrived (its receive timestamp)."""
        self.answers = AnswerTimes()
        """Real time: per answered SYNC, its receipt to handling and to the last TPDO handed
        to the bus timing model (:mod:`sim_bus.answer_timing`)."""
        self.grid_answers = AnswerTimes()
        """Real time: the same for the SYNCs that came on the master's grid (within
        :data:`SAMPLE_TOLERANCE` of their instant: a job's ticks), without those of the
        bring-up and the idle supervision, whose pace is irregular by design."""
        self.handons = HandOnLateness()
        """Real time: per TPDO handed on, how long after the end of its wire time."""
        self._next_poll_s = 0.0
        """Real time: emulator-clock time of the next poll (timers and the integration)."""
        self._sampled_for_s = -math.inf
        """Real time: the SYNC instant the drives last sampled the plant for (-inf: none
        since the last SYNC)."""
        self._sync_due_s = -math.inf
        """Real time: the instant the next SYNC is expected at (the master's grid as
        tracked over the SYNCs: :data:`SYNC_TRACKING_GAIN`)."""
        self._answered_wall_s = 0.0
        """Real time: ``time.time()`` when the last SYNC's TPDOs were queued."""
        self._last_event_s = 0.0
        """Real time: the latest event time handed to the drives (event times never go back)."""
        self.sync_spin_s = 0.0
        """Real time: how long before a SYNC's expected instant the emulator's thread stops
        sleeping and waits for it awake, until it arrives or is a :data:`SAMPLE_TOLERANCE`
        late (0: it sleeps). Only while the SYNCs come on their grid, and only for an
        emulator alone in its process under SCHED_FIFO (:func:`run_emulator_process` sets
        :data:`SYNC_SPIN_S`): the wait holds the GIL and a CPU."""
        self._sync_on_grid = False
        """Real time: whether the last SYNC came within the tolerance of its instant."""
        self._tolerance_s = SAMPLE_TOLERANCE * cfg.period_s
        self.handon_spin_s = 0.0
        """Real time: how long before a frame's wire time ends the emulator's thread stops
        sleeping and waits for it awake (0: it sleeps until then). Only for an emulator
        alone in its process under SCHED_FIFO (:func:`run_emulator_process` sets
        :data:`HANDON_SPIN_S`): the spin holds the GIL."""
        self.first_sync_cpu_s: float | None = None
        """Real time: the process's CPU time (``time.process_time``) at the first SYNC."""
        self.applied_torque_nm: tuple[float, float, float] = (0.0, 0.0, 0.0)
        self.on_sync_truth: Callable[[TruthSample], None] | None = None
        self.errors: list[BaseException] = []
        self.link_down_errors = 0
        self._delayed: list[tuple[float, int, bytes | bytearray, bool]] = []
        self._routes: dict[int, Handler] = {}
        self._sync_cobs: frozenset[int] = frozenset({o.COB_SYNC})
        self._tpdo_cobs: frozenset[int] = frozenset()
        self._routes_dirty = True
        self._node_faults_seen = False
        self._lock_base_s = 0.0
        self._lock_k = 0
        self._lock_period_s = cfg.period_s
        self._t0 = 0.0
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._booted = False
        for drive in self.drives:
            drive.on_routes_changed = self._mark_routes
            drive.sdo.refuse = self._refusal_hook(drive)

    # ------------------------------------------------------------------ life cycle

    def boot(self) -> None:
        """Power the drives on: each sends its boot-up frame (done by :meth:`start`)."""
        with self.lock:
            if self.realtime:
                self._t0 = time.perf_counter()
            now = self._clock()
            for drive in self.drives:
                drive.boot(now)
            self._booted = True
            self._flush(now)

    def start(self) -> None:
        """Boot the drives and run the emulator on its own thread."""
        if self._thread is not None:
            raise RuntimeError("emulator already started")
        self.boot()
        self._stop.clear()
        target = self._run_realtime if self.realtime else self._run_lockstep
        self._thread = threading.Thread(target=target, name="sim_bus-emulator", daemon=True)
        self._thread.start()

    @property
    def native_thread_id(self) -> int | None:
        """The kernel's id of the emulator's thread (for ``os.sched_setaffinity``), or None
        when it is not running."""
        thread = self._thread
        return thread.native_id if thread is not None and thread.is_alive() else None

    def request_stop(self) -> None:
        """Ask the emulator's thread to stop, without waiting for it (any thread)."""
        self._stop.set()

    def wait(self, timeout_s: float | None = None) -> bool:
        """Wait until the emulator's thread has ended (stopped, or ended on an error: see
        :attr:`errors`); True if it has (or never ran). Not for the tick."""
        thread = self._thread
        if thread is None:
            return True
        thread.join(timeout_s)
        return not thread.is_alive()

    def stop(self, timeout_s: float = 2.0) -> None:
        """Stop the thread (the bus stays open: its owner shuts it down)."""
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout_s)
            self._thread = None

    def __enter__(self) -> Self:
        self.start()
        return self

    def __exit__(self, *_exc: object) -> None:
        self.stop()

    def _receive(self, timeout_s: float) -> can.Message | None:
        """The next frame, or None. The interface going down (ENETDOWN, ENXIO) is not the
        drives' business (real drives do not see the master host's link state): it is
        counted in ``link_down_errors`` and the emulator waits for the link to return."""
        try:
            return self._recv(timeout_s)
        except can.CanOperationError as exc:
            if exc.error_code not in (errno.ENETDOWN, errno.ENXIO):
                raise
            self.link_down_errors += 1
            self._stop.wait(max(timeout_s, LINK_DOWN_RETRY_S))
            return None

    def _run_lockstep(self) -> None:
        recv = self._receive
        stop = self._stop
        try:
            while not stop.is_set():
                msg = recv(LOCKSTEP_RECV_TIMEOUT_S)
                if msg is not None:
                    self.process(msg)
        except (SmdobError, can.CanError, ValueError, ArithmeticError) as exc:
            self.errors.append(exc)

    def _run_realtime(self) -> None:
        recv = self._receive
        stop = self._stop
        clock = time.perf_counter
        spin_s = 0.0
        frame_next = False
        self._next_poll_s = 0.0
        batch: list[can.Message] = []
        msg: can.Message | None = None
        try:
            while not stop.is_set():
                # Frames that arrived while this thread was not running (descheduled, or
                # another thread held the GIL) are handled before the watchdogs look at
                # their age, as a real drive's receive interrupt would have handled them
                # on arrival; of a backlog of SYNCs only the newest is answered.
                if msg is not None:  # and whatever arrived with it
                    batch.append(msg)
                    msg = recv(0.0)
                    while msg is not None:
                        batch.append(msg)
                        msg = recv(0.0)
                if batch:
                    self.process_backlog(batch)
                    batch.clear()
                if self.faults.timed_faults:
                    stall_s = self.faults.due_stall_s(clock() - self._t0)
                    if stall_s > 0.0:
                        time.sleep(stall_s)  # the injected stall: nothing runs, frames queue
                        continue
                now = clock() - self._t0
                if now >= self._next_poll_s:
                    # The watchdogs may look only once every frame that arrived before
                    # ``now`` has been handled: this thread may have lost the CPU after
                    # its last read (it has, for tens of milliseconds, under load).
                    msg = recv(0.0)
                    if msg is not None:
                        continue
                with self.lock:
                    self.deliver_due(now)
                    if now >= self._next_poll_s:
                        now = self.pre_advance(now)
                    wake = self._next_poll_s
                    if self.sync_spin_s > 0.0 and self._sync_on_grid:
                        due = self._sampled_for_s  # -inf unless a sample waits for its SYNC
                        if due - self.sync_spin_s <= now <= due + self._tolerance_s:
                            wake = now  # the SYNC is due within the spin: wait awake
                        elif now < due - self.sync_spin_s:
                            wake = min(wake, due - self.sync_spin_s)
                    event = self.scheduler.next_event_s(now)
                    frame_next = event is not None and event <= wake
                    if frame_next:
                        wake = event  # type: ignore[assignment]
                        # only the last frame queued (the feedback's last TPDO) is worth
                        # the CPU time of a spin; an earlier one is followed by it anyway
                        spin_s = self.handon_spin_s if len(self.scheduler) == 1 else 0.0
                remaining = wake - (clock() - self._t0)
                if frame_next and remaining <= spin_s:
                    # a frame's wire time ends within the spin: wait for it awake and hand
                    # it on, at its end rather than a wake-up's latency after it
                    until = wake + self._t0
                    while clock() < until:
                        pass
                    with self.lock:
                        self.deliver_due(clock() - self._t0)
                    continue
                if frame_next:
                    remaining -= spin_s
                msg = recv(min(REALTIME_MAX_WAIT_S, max(0.0, remaining)))
        except (SmdobError, can.CanError, ValueError, ArithmeticError) as exc:
            self.errors.append(exc)

    # ------------------------------------------------------------------ clock and plant

    def _clock(self) -> float:
        if self.realtime:
            return time.perf_counter() - self._t0
        return self.now_s

    def _period(self) -> float:
        first = self.drives[0].cycle_period_s if self.drives else 0.0
        return first if first > 0.0 else self.config.period_s

    def _advance(self, duration_s: float, min_substeps: int = 2) -> None:
        """Advance the plant under the drives' torques; a dynamic brake's torque (which
        follows the joint's speed) is re-evaluated at least every
        :data:`BRAKE_STEP_S`."""
        j1, j2 = self._j1, self._j2
        j3 = self._j3
        braking = (
            (j1 is not None and j1.braking)
            or (j2 is not None and j2.braking)
            or (j3 is not None and j3.braking)
        )
        if not braking or duration_s <= BRAKE_STEP_S:
            self._advance_held(duration_s, min_substeps)
            return
        end_s = self.plant.t_s + duration_s  # what one step would end at
        steps = math.ceil(duration_s / BRAKE_STEP_S)
        for _ in range(steps):
            self._advance_held(duration_s / steps, min_substeps)
        self.plant.t_s = end_s  # the steps' sum without its rounding: time as without a brake

    def _advance_held(self, duration_s: float, min_substeps: int) -> None:
        j1, j2, j3 = self._j1, self._j2, self._j3
        plant = self.plant
        tau1 = j1.applied_torque_nm(plant.qd1) if j1 is not None else 0.0
        tau2 = j2.applied_torque_nm(plant.qd2) if j2 is not None else 0.0
        if j3 is not None and j3.spin_active:
            plant.advance(duration_s, tau1, tau2, None, self.spin, min_substeps=min_substeps)
        else:
            tau3 = j3.applied_torque_nm(plant.qd3) if j3 is not None else 0.0
            plant.advance(duration_s, tau1, tau2, tau3, min_substeps=min_substeps)
        self.applied_torque_nm = (tau1, tau2, plant.last_tau3_nm)

    def pre_advance(self, now_s: float) -> float:
        """Real time, off the receive path, :data:`PRE_ADVANCE_LEAD` of a period before the
        next SYNC is due: integrate the plant up to that SYNC's expected instant under the
        commands the drives latched at the last one (they hold until the next), let the
        drives sample it there (their TPDOs are packed from it when the SYNC comes:
        :meth:`_answer_sync`), and run the drives' timers at ``now_s``. Schedules the next
        poll a period on. Returns the event time used. Tick-safe (the emulator's thread, under
        :attr:`lock`; public for thread-less tests and benchmarks)."""
        now = self._event_time(now_s)
        period = self._period()
        sync_due_s = self._next_poll_s + PRE_ADVANCE_LEAD * period
        self._sync_due_s = sync_due_s
        if sync_due_s > now:
            self._advance_to(sync_due_s)
            plant = self.plant
            for drive in self.drives:
                drive.read_actuals(plant)
            self._sampled_for_s = sync_due_s
        else:  # the SYNC is overdue (this process was not running): it samples on arrival
            self._advance_to(now)
            self._sampled_for_s = -math.inf
        self._poll(now)
        self._flush(now)
        next_poll = self._next_poll_s + period
        self._next_poll_s = next_poll if next_poll > now else now + period
        return now

    def _advance_to(self, t_s: float, min_substeps: int = 2) -> None:
        dt = t_s - self.plant.t_s
        if dt > 0.0:
            self._advance(dt, min_substeps)

    def _event_time(self, t_s: float) -> float:
        """``t_s``, or the last event's time if that is later (real time). Tick-safe."""
        if t_s < self._last_event_s:
            return self._last_event_s
        self._last_event_s = t_s
        return t_s

    def _receipt_time(
        self, received_wall_s: float, handled_wall_s: float, handled_s: float
    ) -> float:
        """The emulator-clock time at which a frame stamped ``received_wall_s`` (its receive
        timestamp) arrived, seen at ``handled_wall_s`` (wall clock) = ``handled_s``
        (emulator clock, read beside it): then, less its wait of up to one period (an older
        frame waited behind a stall and takes effect now). Tick-safe."""
        now = handled_s
        waited = handled_wall_s - received_wall_s
        if received_wall_s > 0.0 and 0.0 < waited <= self._period():
            now -= waited
        return self._event_time(now)

    # ------------------------------------------------------------------ receive

    def process_backlog(self, frames: list[can.Message]) -> None:
        """Handle frames received together, in order, answering only the newest SYNC.

        A SYNC followed later in ``frames`` by another SYNC of the same COB-id is counted
        in ``stats.syncs_unanswered`` and otherwise ignored: its instant has passed (see
        the module docstring). Every other frame goes through :meth:`process`.
        """
        sync_cobs = self._sync_cobs
        newest: dict[int, int] = {}
        for index, frame in enumerate(frames):
            if frame.arbitration_id in sync_cobs and not frame.is_remote_frame:
                newest[frame.arbitration_id] = index
        for index, frame in enumerate(frames):
            cob = frame.arbitration_id
            if cob in sync_cobs and newest.get(cob, index) > index and self._booted:
                with self.lock:  # it still took its time on the wire
                    self.stats.record(self.timing.frame_time_s(cob, frame.data), False)
                    self.stats.syncs_unanswered += 1
                continue
            self.process(frame)

    def process(self, msg: can.Message) -> None:
        """Handle one received frame (bus thread; public for thread-less tests)."""
        if msg.is_error_frame or msg.is_remote_frame or msg.is_extended_id:
            return
        cob = msg.arbitration_id
        data: bytes | bytearray = msg.data
        with self.lock:
            if not self._booted:
                return
            handled_wall = time.time()
            handled = self._clock()
            received = msg.timestamp  # the bus's receive timestamp (0: a test made the frame)
            is_sync = cob in self._sync_cobs
            if is_sync:
                self._sync_arrived_s = received if received > 0.0 else self.wall_clock()
            self.stats.record(self.timing.frame_time_s(cob, data), False)
            if self.realtime:
                now = self._receipt_time(received, handled_wall, handled)
                self.scheduler.bus_seen_busy_until(now)
            else:
                now = self._clock()
            if self.faults.frame_faults:
                action, delay, data = self.faults.frame_action(cob, data, now, False)
                if action == FRAME_DROP:
                    self.stats.frames_dropped += 1
                    return
                if action == FRAME_DELAY:
                    self._delayed.append((now + delay, cob, bytes(data), False))
                    return
            self._dispatch(cob, data, now)
            self._flush(now)
            if is_sync and self.realtime and received > 0.0:
                wake_s = handled_wall - received
                answer_s = self._answered_wall_s - received
                self.answers.record(wake_s, answer_s)
                if self._sync_on_grid:
                    self.grid_answers.record(wake_s, answer_s)

    def _dispatch(self, cob: int, data: bytes | bytearray, now: float) -> None:
        if self._routes_dirty:
            self._rebuild_routes()
        if cob in self._sync_cobs:
            self._on_sync(cob, now, data[0] if len(data) >= 1 else 0)
            return
        handler = self._routes.get(cob)
        if handler is not None:
            handler(data, now)
        elif cob == o.COB_NMT:
            if len(data) >= 2:
                if self.realtime:
                    self._advance_to(now)
                for drive in self.drives:
                    if data[1] in (0, drive.node_id) and not drive.bus_off:
                        drive.on_nmt(data[0], now)
        elif o.COB_HEARTBEAT_BASE < cob <= o.COB_HEARTBEAT_BASE + 0x7F:
            node = cob - o.COB_HEARTBEAT_BASE
            for drive in self.drives:
                if not drive.bus_off:
                    drive.on_heartbeat(node, now)
        if self._routes_dirty:
            self._rebuild_routes()

    def _on_sync(self, cob: int, now: float, counter: int = 0) -> None:
        if self.realtime:
            self._answer_sync(cob, now, counter)
            return
        now = self._lock_base_s + self._lock_k * self._lock_period_s
        self.now_s = now
        self.stats.close_tick(now)
        self._poll(now)
        plant = self.plant
        for drive in self.drives:
            if not drive.bus_off and drive.sync_cob == cob:
                drive.on_sync(now, plant, counter)
        self.sync_count += 1
        if self.on_sync_truth is not None:
            # Before the answers go out: a lockstep master is still waiting for them, so
            # the truth is handed on while that master is in the tick of this SYNC.
            self.on_sync_truth(self._truth(now))
        self._flush(now)
        period = self._period()
        if period != self._lock_period_s:
            self._lock_base_s = now
            self._lock_k = 0
            self._lock_period_s = period
        self._advance(period)
        self._lock_k += 1
        # frames received before the next SYNC are stamped with the time of this one
        self.now_s = now

    def _answer_sync(self, cob: int, now: float, counter: int) -> None:
        """Real time: answer a SYNC received at ``now`` first, then let it act.

        The drives sampled the plant at the SYNC's expected instant (:meth:`pre_advance`);
        if it arrived within :data:`SAMPLE_TOLERANCE` of a period of that instant, their
        TPDOs are packed from that sample and queued at once, with nothing integrated
        before. Otherwise (a late SYNC, or no pre-advance since the last one) the plant is
        integrated to the receipt and sampled there first (``stats.syncs_sampled_late``).
        Then the plant is brought to the receipt, the drives' timers run, the RPDOs latch,
        and the next poll is scheduled from the SYNC's instant on the master's grid, which
        is tracked over the SYNCs (:data:`SYNC_TRACKING_GAIN`). Tick-safe.
        """
        if self.first_sync_cpu_s is None:
            self.first_sync_cpu_s = time.process_time()
        period = self._period()
        plant = self.plant
        drives = self.drives
        expected = self._sampled_for_s
        tolerance = SAMPLE_TOLERANCE * period
        self._tolerance_s = tolerance
        self._sync_on_grid = on_grid = abs(now - expected) <= tolerance
        if not on_grid:
            self._advance_to(now, min_substeps=1)
            for drive in drives:
                drive.read_actuals(plant)
            self.stats.syncs_sampled_late += 1
        for drive in drives:
            if not drive.bus_off and drive.sync_cob == cob:
                drive.answer_sync(counter)
        self._flush(now)
        self._answered_wall_s = time.time()
        self._sampled_for_s = -math.inf
        # what the SYNC does to the drives, after the answer
        self._advance_to(now, min_substeps=1)
        offset = now - self._sync_due_s
        grid_s = now - offset * (1.0 - SYNC_TRACKING_GAIN) if abs(offset) < 0.25 * period else now
        self._next_poll_s = grid_s + (1.0 - PRE_ADVANCE_LEAD) * period
        self.stats.close_tick(now)
        self._poll(now)
        for drive in drives:
            if not drive.bus_off and drive.sync_cob == cob:
                drive.latch_sync(now, plant)
        self.sync_count += 1
        if self.on_sync_truth is not None:
            self.on_sync_truth(self._truth(now))
        self._flush(now)

    def _poll(self, now: float) -> None:
        if self._delayed:
            self._release_delayed(now)
        for drive in self.drives:
            drive.poll(now)
        faults = self.faults
        if faults.timed_faults:
            for spec in faults.due_drive_faults(now):
                for drive in self.drives:
                    if drive.node_id == spec.node:
                        drive.raise_fault(spec.emcy_code)
        if faults.by_node or self._node_faults_seen:
            self._node_faults_seen = bool(faults.by_node)
            for drive in self.drives:
                node = drive.node_id
                drive.freeze_encoder(faults.node_active(FreezeEncoder, node, now))
                drive.heartbeat_muted = faults.node_active(StopHeartbeat, node, now)
                off = faults.node_active(BusOff, node, now)
                if drive.bus_off and not off:
                    drive.bus_off = False
                    drive.recovered_from_bus_off()
                else:
                    drive.bus_off = off
                    if off:
                        drive.outbox.clear()

    def _release_delayed(self, now: float) -> None:
        due = [item for item in self._delayed if item[0] <= now + 1e-12]
        if not due:
            return
        self._delayed = [item for item in self._delayed if item[0] > now + 1e-12]
        for _t, cob, data, tx in due:
            if tx:
                self._transmit(cob, data, now)
            else:
                self._dispatch(cob, data, now)

    # ------------------------------------------------------------------ routing

    def _mark_routes(self) -> None:
        self._routes_dirty = True

    def _rebuild_routes(self) -> None:
        routes: dict[int, Handler] = {}
        for drive in self.drives:
            routes[o.cob_sdo_rx(drive.node_id)] = self._sdo_handler(drive)
            if drive.rpdo_cob is not None:
                routes[drive.rpdo_cob] = self._rpdo_handler(drive)
        self._routes = routes
        self._sync_cobs = frozenset(d.sync_cob for d in self.drives) or frozenset({o.COB_SYNC})
        self._tpdo_cobs = frozenset(d.tpdo_cob for d in self.drives)
        self._routes_dirty = False

    def _sdo_handler(self, drive: EmulatedDrive) -> Handler:
        def handle(data: bytes | bytearray, now: float) -> None:
            if drive.bus_off:
                return
            if self.realtime:
                self._advance_to(now)
            drive.read_actuals(self.plant)
            drive.on_sdo(data, now)

        return handle

    def _rpdo_handler(self, drive: EmulatedDrive) -> Handler:
        def handle(data: bytes | bytearray, now: float) -> None:
            if not drive.bus_off:
                drive.on_rpdo(data, now)

        return handle

    def _refusal_hook(self, drive: EmulatedDrive) -> Callable[[int, int], int | None]:
        def refuse(index: int, subindex: int) -> int | None:
            if not self.faults.by_node:
                return None
            return self.faults.sdo_refusal(drive.node_id, index, subindex, drive.now_s)

        return refuse

    # ------------------------------------------------------------------ transmit

    def _flush(self, now: float) -> None:
        faults = self.faults
        for drive in self.drives:
            outbox = drive.outbox
            if not outbox:
                continue
            if drive.bus_off:
                self.stats.frames_dropped += len(outbox)
                outbox.clear()
                continue
            for cob, data in outbox:
                if faults.frame_faults:
                    action, delay, out = faults.frame_action(cob, data, now, True)
                    if action == FRAME_DROP:
                        self.stats.frames_dropped += 1
                        continue
                    if action == FRAME_DELAY:
                        if self.realtime:  # the transmit scheduler holds it until its time
                            self._transmit(cob, out, now + delay)
                        else:
                            self._delayed.append((now + delay, cob, out, True))
                        continue
                    if action == FRAME_CORRUPT:
                        self._transmit(cob, out, now)
                        continue
                self._transmit(cob, data, now)
            outbox.clear()

    def _transmit(self, cob: int, data: bytes | bytearray, now: float) -> None:
        if self.realtime:
            if self._routes_dirty:
                self._rebuild_routes()
            self.scheduler.queue(
                now + self.config.processing_delay_s,
                cob,
                data,
                cob in self._tpdo_cobs,
                self._sync_arrived_s,
            )
            return
        self.stats.record(self.timing.frame_time_s(cob, data), True)
        self._send_frame(cob, data)

    def deliver_due(self, now: float) -> None:
        """Real time: hand python-can the frames whose wire time has ended by ``now``
        (emulator clock). The emulator's thread calls it; public for thread-less tests."""
        scheduler = self.scheduler
        tpdo_cobs = self._tpdo_cobs
        max_age_s = self.config.stale_tpdo_periods * self._period()
        while True:
            frame = scheduler.due(now)
            if frame is None:
                return
            cob, data, end, sync_arrived_s = frame
            self.stats.record(self.timing.frame_time_s(cob, data), True)
            is_tpdo = cob in tpdo_cobs
            if (
                max_age_s > 0.0
                and is_tpdo
                and sync_arrived_s > 0.0
                and self.wall_clock() - sync_arrived_s > max_age_s
            ):
                # Checked just before the hand-on: the SYNC this answers arrived too long
                # ago (the process was not running). A real drive would have delivered it
                # long before, and the master could mistake so old a sample for a new one
                # (its SYNC echo repeats every 8 SYNCs). It is lost instead.
                self.stats.tpdos_lost_to_stalls += 1
                continue
            if is_tpdo:
                self.handons.record(now - end)
            self._send_frame(cob, data)

    # ------------------------------------------------------------------ truth

    def _truth(self, now: float) -> TruthSample:
        p = self.plant
        j1, j2, j3 = self._j1, self._j2, self._j3
        tau1 = j1.torque_nm if j1 is not None else 0.0
        tau2 = j2.torque_nm if j2 is not None else 0.0
        if j3 is not None and j3.spin_active and self.spin is not None:
            tau3 = self.spin.last_torque_nm
        else:
            tau3 = j3.torque_nm if j3 is not None else 0.0
        d = p.true_disturbance_nm(tau1, tau2, tau3)
        return TruthSample(now, (p.q1, p.q2, p.q3), (p.qd1, p.qd2, p.qd3), (tau1, tau2, tau3), d)

    def truth(self) -> TruthSample:
        """The plant's state now and the true disturbance under the active torques."""
        with self.lock:
            return self._truth(self._clock())

    def drive(self, node_id: int) -> EmulatedDrive:
        """The emulated drive with ``node_id``."""
        for drive in self.drives:
            if drive.node_id == node_id:
                return drive
        raise KeyError(f"no emulated drive with node id {node_id}")


def _drives(cfg: EmulatorConfig) -> list[EmulatedDrive]:
    drives: list[EmulatedDrive] = []
    for dc in cfg.drives:
        spin = None
        if dc.role is DriveRole.SPIN_VELOCITY:
            if dc.joint_index != 2:
                raise ConfigError(
                    "<emulator>",
                    f"drives[{dc.name}].joint_index",
                    dc.joint_index,
                    "2 (the spinning link 3) for a spin_velocity drive",
                )
            spin = SpinVelocityLoop(torque_limit_nm=dc.max_torque_nm, target_rad_s=0.0)
        ident = cfg.identity
        if ident == DriveIdentity():  # the default: each drive reports its own EDS's identity
            profile = profile_for(dc, ident.serial_base)
        else:
            profile = profile_for(
                dc, ident.serial_base, ident.vendor_id, ident.product_code, ident.revision
            )
        drives.append(EmulatedDrive(dc, profile, spin))
    return drives


# --------------------------------------------------------------------------------------
# Running on a site bus (the CLI's `smdob sim`, separate-process tests)
# --------------------------------------------------------------------------------------


def open_bus(bus_config: BusConfig) -> can.BusABC:
    """Open the site's bus as python-can does (interface, channel, options)."""
    options: dict[str, object] = dict(bus_config.options)
    bus: can.BusABC = can.Bus(
        interface=bus_config.interface,
        channel=bus_config.channel,
        **options,  # type: ignore[arg-type]
    )
    return bus


def run_emulator_process(
    bus_config: BusConfig,
    config: EmulatorConfig,
    stop_event: StopFlag,
    ready_event: threading.Event | None = None,
    sched_fifo_priority: int = 0,
) -> dict[str, float]:
    """Run the emulator on the site bus until ``stop_event`` is set; return bus statistics,
    (real time) the SYNC answer times in µs (:meth:`AnswerTimes.summary_us`), and the
    process's CPU time, in all and per tick (SYNC to SYNC).

    Usable as a ``multiprocessing.Process`` target (all arguments pickle). ``ready_event``
    (any object with ``set()``) is set once the drives have booted. ``sched_fifo_priority``
    > 0 puts the process under SCHED_FIFO first (the drives it stands in for are hardware;
    raises OSError when refused). Raises the emulator's first error, if it stopped on one.
    """
    if sched_fifo_priority > 0:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(sched_fifo_priority))
    if config.timing is TimingMode.REALTIME:
        set_timer_slack_ns(TIMER_SLACK_NS)
    bus = open_bus(bus_config)
    try:
        emulator = ArmEmulator(bus, config)
        # What exists now (modules, the drives' dictionaries) is never garbage: freeze it,
        # so that a collection, which the per-frame allocations trigger, traverses only
        # young objects instead of holding the GIL for milliseconds mid-answer.
        gc.collect()
        gc.freeze()
        if sched_fifo_priority > 0:  # a CPU of its own: under SCHED_OTHER a spin takes
            emulator.handon_spin_s = HANDON_SPIN_S  # the CPU the master needs
            emulator.sync_spin_s = SYNC_SPIN_S
        cpu_start_s = time.process_time()
        emulator.start()
        if ready_event is not None:
            ready_event.set()
        # This thread sleeps until the emulator's thread ends (on a stop, or an error), and
        # a helper until the stop: no periodic wake-up competes with the emulator's thread
        # for the CPU and the GIL (under SCHED_FIFO both have its priority).
        threading.Thread(
            target=_stop_when_set, args=(stop_event, emulator), name="emulator-stop", daemon=True
        ).start()
        emulator.wait()
        emulator.stop()
        if emulator.errors:
            raise emulator.errors[0]
        return _process_summary(emulator, cpu_start_s)
    finally:
        bus.shutdown()


def _stop_when_set(stop_event: StopFlag, emulator: ArmEmulator) -> None:
    stop_event.wait()
    emulator.request_stop()


def _process_summary(emulator: ArmEmulator, cpu_start_s: float) -> dict[str, float]:
    """The emulator process's statistics: bus, answer times and CPU time (since
    ``cpu_start_s``), in all, up to the first SYNC (the drives' boot and configuration)
    and per tick from the first SYNC on (SYNC to SYNC; before, the bring-up's CPU time
    was counted in, which made a short run's figure look twice its steady value)."""
    cpu_end_s = time.process_time()
    first = emulator.first_sync_cpu_s
    ticks = float(emulator.stats.ticks)
    summary = {
        **emulator.stats.summary(),
        **emulator.answers.summary_us(),
        **emulator.grid_answers.summary_us(prefix="grid_"),
        **emulator.handons.summary_us(),
        "cpu_s": round(cpu_end_s - cpu_start_s, 3),
    }
    if first is not None and ticks > 0.0:
        summary["cpu_s_to_first_sync"] = round(first - cpu_start_s, 3)
        summary["cpu_us_per_tick"] = round((cpu_end_s - first) / ticks * 1e6, 1)
    return summary


def run_until_signal(bus_config: BusConfig, config: EmulatorConfig) -> dict[str, float]:
    """Run on the site bus until SIGINT or SIGTERM (main thread only); return statistics."""
    stop = threading.Event()

    def _handler(_signum: int, _frame: FrameType | None) -> None:
        stop.set()

    previous = {sig: signal.signal(sig, _handler) for sig in (signal.SIGINT, signal.SIGTERM)}
    try:
        return run_emulator_process(bus_config, config, stop)
    finally:
        for sig, handler in previous.items():
            signal.signal(sig, handler)
