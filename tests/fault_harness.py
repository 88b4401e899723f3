"""Shared helpers of the daemon fault tests: the real master and tick loop against the
emulated arm, with faults placed at known job ticks.

A :class:`Rig` is an :func:`smdob_hil.embedded.session` (the daemon's own bring-up) plus an
:class:`EmulatorControl` that can add faults to the running emulator, read its SYNC count
and the per-SYNC log of applied torques and CiA 402 states:

* ``kind="virtual"``: the session's in-process emulator on a private virtual channel;
* ``kind="socketcan"``: an emulator in a separate (spawned) process on vcan0, commanded
  through a pipe; the master runs in this process on its own vcan0 socket.

Placing a fault at job tick k: in lockstep the emulator's SYNC number i happens at
emulator time i·T, counted from the first SYNC of its life (bring-up included). Just
before a job starts the master is idle and the emulator has processed every SYNC, so its
SYNC count S0 is the index of job tick 0's SYNC, and job tick k is SYNC S0 + k at time
(S0 + k)·T. Faults are installed then, with windows starting half a period before that
time (so float rounding of k·T cannot move them by a tick).

Not for production code; no real-time claims.
"""

from __future__ import annotations

import contextlib
import dataclasses
import errno
import math
import multiprocessing
import threading
import time
import uuid
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Protocol

import can

from daemon.config import SiteConfig, TickClock, default_site
from daemon.config_job import JobConfig, parse_job
from daemon.job_build import BuiltJob, build_job
from daemon.job_runner import drive_session
from daemon.recording import Recorder
from daemon.recording_reader import Recording, read_recording
from daemon.stop_request import StopKind, StopRequest
from daemon.tick_loop import SPIN_UP_S, JobOutcome, StopFlag
from drivers.cia402.objects import COB_SYNC, Cia402State
from drivers.config import BusConfig
from sim_bus.config import EmulatorConfig
from sim_bus.drive import K_POS_MAX, K_POS_MIN, profile_for
from sim_bus.emulator import ArmEmulator, TruthSample, open_bus
from sim_bus.faults import FaultSpec
from smdob.trajectory import Trajectory
from smdob_hil.embedded import Session, session
from smdob_hil.site import emulator_config

VCAN = "vcan0"
STOPPED_STATES = frozenset(
    {Cia402State.QUICK_STOP_ACTIVE, Cia402State.SWITCH_ON_DISABLED, Cia402State.FAULT}
)
"""CiA 402 states of a drive whose power stage no longer follows torque commands."""


@dataclass(frozen=True, slots=True)
class SyncRecord:
    """What the emulator did at one SYNC: the torques acting from then on, drive states."""

    index: int
    t_s: float
    tau_nm: tuple[float, float, float]
    states: tuple[Cia402State, ...]
    q_rad: tuple[float, float, float]
    qd_rad_s: tuple[float, float, float] = (0.0, 0.0, 0.0)


def _record(emulator: ArmEmulator, sample: TruthSample) -> SyncRecord:
    return SyncRecord(
        emulator.sync_count - 1,
        sample.t_s,
        sample.tau_nm,
        tuple(d.state for d in emulator.drives),
        sample.q_rad,
        sample.qd_rad_s,
    )


class EmulatorControl(Protocol):
    """What the tests may do to the emulator while the daemon runs."""

    def sync_count(self) -> int: ...
    def add_fault(self, spec: FaultSpec) -> None: ...
    def clear_faults(self) -> None: ...
    def log(self, since: int = 0) -> list[SyncRecord]: ...
    def states(self) -> tuple[Cia402State, ...]: ...
    def errors(self) -> list[str]: ...


class InProcessControl:
    """Control of an emulator running in this process."""

    def __init__(self, emulator: ArmEmulator) -> None:
        self.emulator = emulator
        self._log: list[SyncRecord] = []
        emulator.on_sync_truth = lambda sample: self._log.append(_record(emulator, sample))

    def sync_count(self) -> int:
        with self.emulator.lock:  # waits for a SYNC being handled to finish
            return self.emulator.sync_count

    def add_fault(self, spec: FaultSpec) -> None:
        self.emulator.faults.add(spec)

    def clear_faults(self) -> None:
        self.emulator.faults.clear()

    def log(self, since: int = 0) -> list[SyncRecord]:
        with self.emulator.lock:
            return [r for r in self._log if r.index >= since]

    def states(self) -> tuple[Cia402State, ...]:
        with self.emulator.lock:
            return tuple(d.state for d in self.emulator.drives)

    def errors(self) -> list[str]:
        return [repr(e) for e in self.emulator.errors]


def emulator_process_main(bus_config: BusConfig, config: EmulatorConfig, conn: Any) -> None:
    """Target of the separate emulator process: run it and answer ``conn``'s commands."""
    bus = open_bus(bus_config)
    # The emulator itself rides out the interface going down (ENETDOWN while vcan0 is
    # down), as real drives do: they do not see the master host's link state.
    emulator = ArmEmulator(bus, config)
    control = InProcessControl(emulator)
    emulator.start()
    conn.send("ready")
    try:
        while True:
            command, arg = conn.recv()
            if command == "stop":
                break
            if command == "sync_count":
                conn.send(control.sync_count())
            elif command == "add":
                control.add_fault(arg)
                conn.send(None)
            elif command == "clear":
                control.clear_faults()
                conn.send(None)
            elif command == "log":
                conn.send(control.log(arg))
            elif command == "states":
                conn.send(control.states())
            elif command == "errors":
                conn.send(control.errors())
    finally:
        emulator.stop()
        bus.shutdown()
        conn.send("stopped")


class ProcessControl:
    """Control of an emulator in a spawned process on vcan0, through a pipe."""

    def __init__(self, config: EmulatorConfig) -> None:
        ctx = multiprocessing.get_context("spawn")
        self._conn, child = ctx.Pipe()
        self._process = ctx.Process(
            target=emulator_process_main,
            args=(BusConfig("socketcan", VCAN), config, child),
            daemon=True,
        )
        self._process.start()
        if not self._conn.poll(30.0) or self._conn.recv() != "ready":
            self._process.kill()
            raise RuntimeError("emulator process did not start")

    def _ask(self, command: str, arg: object = None) -> Any:
        self._conn.send((command, arg))
        if not self._conn.poll(10.0):
            raise RuntimeError(f"emulator process did not answer {command!r}")
        return self._conn.recv()

    def sync_count(self) -> int:
        return int(self._ask("sync_count"))

    def add_fault(self, spec: FaultSpec) -> None:
        self._ask("add", spec)

    def clear_faults(self) -> None:
        self._ask("clear")

    def log(self, since: int = 0) -> list[SyncRecord]:
        records: list[SyncRecord] = self._ask("log", since)
        return records

    def states(self) -> tuple[Cia402State, ...]:
        states: tuple[Cia402State, ...] = self._ask("states")
        return states

    def errors(self) -> list[str]:
        errors: list[str] = self._ask("errors")
        return errors

    def close(self) -> None:
        with contextlib.suppress(OSError, EOFError):
            self._conn.send(("stop", None))
        self._process.join(10.0)
        if self._process.is_alive():
            self._process.kill()


# --------------------------------------------------------------------------------------
# sites and jobs
# --------------------------------------------------------------------------------------


def make_site(
    kind: str,
    *,
    clock: TickClock = TickClock.LOCKSTEP,
    rate_hz: float | None = None,
    nodes: Sequence[Any] | None = None,
) -> SiteConfig:
    """The default site on bus ``kind`` (virtual: private channel; socketcan: vcan0)."""
    site = default_site()
    tick = dataclasses.replace(
        site.tick, clock=clock, rate_hz=rate_hz if rate_hz is not None else site.tick.rate_hz
    )
    site = dataclasses.replace(site, tick=tick)
    if nodes is not None:
        site = dataclasses.replace(site, nodes=tuple(nodes))
    if kind == "socketcan":
        bus = dataclasses.replace(site.bus, interface="socketcan", channel=VCAN)
        site = dataclasses.replace(site, bus=bus)
    elif kind != "virtual":
        raise ValueError(kind)
    return site


def step_job(
    site: SiteConfig,
    duration_s: float = 0.4,
    name: str = "fault_step",
    amplitude_rad: float = 1.0,
) -> JobConfig:
    """A step of both joints from the hanging posture with the nominal controller (large,
    clearly non-zero torques from the first run tick)."""
    a = repr(amplitude_rad)
    return parse_job(
        {
            "name": name,
            "duration_s": duration_s,
            "trajectory": {"kind": "step", "q0": ["-pi/2", 0], "q_target": [f"-pi/2 + {a}", a]},
            "controller": {"k0": [10, 10], "k1": [0.02, 0.06]},
            "observer": {"kind": "none"},
        },
        "<fault test>",
        site,
    )


# --------------------------------------------------------------------------------------
# the rig
# --------------------------------------------------------------------------------------


@dataclass
class Rig:
    """A brought-up daemon session and the emulator's control."""

    kind: str
    site: SiteConfig
    sess: Session
    control: EmulatorControl
    results_dir: Path

    @property
    def period_s(self) -> float:
        """The tick period (s)."""
        return self.site.tick.period_s

    def open_side_bus(self) -> can.BusABC:
        """Another handle on the session's bus (for a test that plays another node)."""
        if self.kind == "virtual":
            bus_ = self.sess.emulator_bus
            assert bus_ is not None
            channel = getattr(bus_, "channel_id")  # noqa: B009 - VirtualBus only
            bus: can.BusABC = can.Bus(interface="virtual", channel=channel)
            return bus
        return can.Bus(interface="socketcan", channel=VCAN)

    def advance_drive_time(self, n_syncs: int) -> None:
        """Let ``n_syncs`` periods pass at the drives while the master is silent.

        A lockstep emulator's clock moves only with SYNC; on a real bus the drives' clocks
        run on. To show what the drives' own watchdogs do while the master cannot talk, the
        test sends bare SYNCs from another handle (no RPDO, no heartbeat of the master).
        """
        target = self.control.sync_count() + n_syncs
        bus = self.open_side_bus()
        try:
            msg = can.Message(arbitration_id=COB_SYNC, data=b"", is_extended_id=False)
            for _ in range(n_syncs):
                count = self.control.sync_count()
                bus.send(msg)
                end = time.monotonic() + 2.0
                while self.control.sync_count() == count and time.monotonic() < end:
                    time.sleep(0.0005)
        finally:
            bus.shutdown()
        assert self.control.sync_count() >= target

    def recover(self) -> None:
        """What the service does after a fault: clear the faults, then enable again."""
        self.sess.drives.protocol.fault_reset()
        self.sess.drives.protocol.enable()


@contextlib.contextmanager
def rig(
    kind: str,
    results_dir: Path,
    site: SiteConfig | None = None,
    *,
    drive_limits: SiteConfig | None = None,
) -> Iterator[Rig]:
    """Start the emulator on ``kind`` and bring the daemon's drives up (see module doc).

    ``drive_limits``: a site whose position limits the emulated drives monitor themselves
    (default: ``site``'s), for a test of the daemon's own limit check."""
    site = site if site is not None else make_site(kind)
    limits = drive_limits if drive_limits is not None else site
    if kind == "virtual":
        with session(site) as sess:
            assert sess.emulator is not None
            for node in limits.nodes:
                profile = profile_for(node)
                drive = sess.emulator.drive(node.node_id)
                drive.values[K_POS_MIN] = profile.position_min_counts
                drive.values[K_POS_MAX] = profile.position_max_counts
            yield Rig(kind, site, sess, InProcessControl(sess.emulator), results_dir)
        return
    proc = ProcessControl(emulator_config(limits))
    try:
        with session(site, emulate=False) as sess:
            yield Rig(kind, site, sess, proc, results_dir)
    finally:
        proc.close()


# --------------------------------------------------------------------------------------
# running a job with faults
# --------------------------------------------------------------------------------------

FaultAt = tuple[int, Callable[[float], FaultSpec]]
"""(job tick k, spec factory given the emulator time of half a period before tick k)."""


@dataclass
class FaultRun:
    """One faulted (or not) job: the outcome, its recording, and the emulator's view."""

    outcome: JobOutcome
    recording: Recording
    s0: int
    """Emulator SYNC index of job tick 0."""
    log: list[SyncRecord]
    """The emulator's SYNCs from job tick 0 on (including the safe-state exchanges)."""
    final_states: tuple[Cia402State, ...]
    inject_tick: int | None = None
    built: BuiltJob | None = None
    extra: dict[str, object] = field(default_factory=dict)

    def sync(self, job_tick: int) -> SyncRecord:
        """The emulator's record of job tick ``job_tick``'s SYNC (lockstep)."""
        for record in self.log:
            if record.index == self.s0 + job_tick:
                return record
        raise KeyError(job_tick)

    def torque_zero_from(self) -> int | None:
        """The first SYNC index from which joints 1-2 carry zero torque to the end of the log."""
        first: int | None = None
        for record in self.log:
            if record.tau_nm[0] == 0.0 and record.tau_nm[1] == 0.0:
                if first is None:
                    first = record.index
            else:
                first = None
        return first

    def first_stopped(self, node: int) -> int | None:
        """The first SYNC index at which drive ``node`` is in a stopped state."""
        for record in self.log:
            if record.states[node - 1] in STOPPED_STATES:
                return record.index
        return None


def prepare(rig_: Rig, job: JobConfig) -> BuiltJob:
    """What ``daemon.job_runner.run_job`` does before a job: the drives enabled if the
    previous job's normal end disabled them, a few idle exchanges to measure where the arm
    is, then the job built from the measured posture."""
    proto = rig_.sess.drives.protocol
    rig_.sess.drives.loop.enable_after_servo_off()
    for _ in range(3):
        proto.begin_tick()
        proto.collect_feedback(time.monotonic() + 0.5)
        proto.send_commands()
    return build_job(job, rig_.site, (proto.positions_rad[0], proto.positions_rad[1]))


def run(
    rig_: Rig,
    job: JobConfig,
    faults: Sequence[FaultAt] = (),
    *,
    wrap: Callable[[BuiltJob, float], None] | None = None,
    before: Callable[[int], None] | None = None,
    stop: StopFlag | None = None,
    spin_up_s: float = SPIN_UP_S,
) -> FaultRun:
    """Run ``job`` with ``faults`` placed at job ticks; return what happened.

    ``wrap(built, period_s)`` may replace the job's trajectory (test hooks); ``before(s0)``
    runs after S0 is known and before the first tick (e.g. arming a bus wrapper).
    """
    built = prepare(rig_, job)
    if wrap is not None:
        wrap(built, rig_.period_s)
    s0 = rig_.control.sync_count()
    period = rig_.period_s
    inject: int | None = None
    for tick, factory in faults:
        rig_.control.add_fault(factory((s0 + tick - 0.5) * period))
        inject = tick if inject is None else min(inject, tick)
    if before is not None:
        before(s0)
    path = rig_.results_dir / f"{job.name}_{s0}.mcap"
    recorder = Recorder(path, {})
    outcome = rig_.sess.drives.loop.run_job(
        built, stop or threading.Event(), recorder, spin_up_s=spin_up_s
    )
    recording = read_recording(path)
    return FaultRun(
        outcome,
        recording,
        s0,
        rig_.control.log(s0),
        rig_.control.states(),
        inject,
        built,
    )


def set_trajectory(built: BuiltJob, trajectory: Trajectory) -> None:
    """Make ``trajectory`` the job's (the control step reads it, the recorder too)."""
    built.trajectory = trajectory
    built.step.trajectory = trajectory


class HookTrajectory:
    """A job trajectory with a test hook: ``hook(t_s)`` runs before each update of the
    wrapped one; ``nan_from_s`` makes q_des1 NaN from that job time on."""

    def __init__(
        self,
        inner: Trajectory,
        hook: Callable[[float], None] | None = None,
        nan_from_s: float = math.inf,
    ) -> None:
        self.inner = inner
        self.hook = hook
        self.nan_from_s = nan_from_s
        self.duration_hint_s = inner.duration_hint_s
        self.q_des1 = self.q_des2 = 0.0
        self.qd_des1 = self.qd_des2 = 0.0
        self.qdd_des1 = self.qdd_des2 = 0.0

    def update(self, t_s: float) -> None:
        """Hook, then the wrapped trajectory's values (q_des1 NaN after ``nan_from_s``)."""
        if self.hook is not None:
            self.hook(t_s)
        inner = self.inner
        inner.update(t_s)
        self.q_des1 = math.nan if t_s >= self.nan_from_s else inner.q_des1
        self.q_des2 = inner.q_des2
        self.qd_des1 = inner.qd_des1
        self.qd_des2 = inner.qd_des2
        self.qdd_des1 = inner.qdd_des1
        self.qdd_des2 = inner.qdd_des2


class StallOnce:
    """A hook that sleeps ``stall_s`` once, at the first update at or after ``at_s``."""

    def __init__(self, at_s: float, stall_s: float) -> None:
        self.at_s = at_s
        self.stall_s = stall_s
        self.done = False

    def __call__(self, t_s: float) -> None:
        if not self.done and t_s >= self.at_s:
            self.done = True
            time.sleep(self.stall_s)


class EnobufsBus(can.BusABC):
    """A python-can bus wrapping another, whose ``send`` fails with ENOBUFS (as SocketCAN's
    does when the transmit queue is full because nothing acknowledges frames) once armed.

    The master must be built on this object (the drivers bypass ``send`` of a plain
    virtual bus, so patching the inner bus would not reach them). ``arm_after_syncs(n)``
    lets ``n`` more SYNC frames through, then every send fails until :meth:`restore`.
    """

    def __init__(self, inner: can.BusABC) -> None:
        self.inner = inner
        self.syncs_left = -1
        self.failures = 0
        self.channel_info = f"enobufs({inner.channel_info})"
        self._is_shutdown = False
        self._filters = None
        self._periodic_tasks = []

    def arm_after_syncs(self, n: int) -> None:
        """Fail every send after ``n`` more SYNCs went out."""
        self.syncs_left = n

    def restore(self) -> None:
        """Sends work again."""
        self.syncs_left = -1

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        if self.syncs_left == 0:
            self.failures += 1
            raise can.CanOperationError(
                "Failed to transmit: No buffer space available", errno.ENOBUFS
            )
        if self.syncs_left > 0 and msg.arbitration_id == COB_SYNC:
            self.syncs_left -= 1
        self.inner.send(msg, timeout)

    def _recv_internal(self, timeout: float | None) -> tuple[can.Message | None, bool]:
        return self.inner.recv(timeout), False

    def shutdown(self) -> None:
        self.inner.shutdown()
        self._is_shutdown = True


@contextlib.contextmanager
def enobufs_rig(results_dir: Path, site: SiteConfig | None = None) -> Iterator[Rig]:
    """Like :func:`rig` (virtual bus), with the master on an :class:`EnobufsBus`.

    Composes as :func:`smdob_hil.embedded.session` does, with its own bus.
    """
    site = site if site is not None else make_site("virtual")
    channel = f"enobufs-{uuid.uuid4().hex[:8]}"
    emulator_bus = can.Bus(interface="virtual", channel=channel)
    emulator = ArmEmulator(emulator_bus, emulator_config(site))
    emulator.start()
    bus = EnobufsBus(can.Bus(interface="virtual", channel=channel))
    try:
        with drive_session(site, bus) as drives:
            sess = Session(drives, emulator, emulator_bus)
            yield Rig("virtual", site, sess, InProcessControl(emulator), results_dir)
    finally:
        emulator.stop()
        bus.shutdown()
        emulator_bus.shutdown()


def sync_index_of_job_tick(run_: FaultRun, tick: int) -> int:
    """SYNC index of job tick ``tick`` (lockstep, no skipped periods)."""
    return run_.s0 + tick


def job_tick_of_time(site: SiteConfig, spin_up_s: float, approach_s: float, t_s: float) -> int:
    """The job tick at which job time ``t_s`` is reached (t = 0: the trajectory starts)."""
    return round((t_s + spin_up_s + approach_s) / site.tick.period_s)


def stopped_step(rig_: Rig, kind: StopKind, at_s: float, duration_s: float = 2.0) -> FaultRun:
    """The 1 rad :func:`step_job` stopped (``kind``) at job time ``at_s``: the stop is asked
    for from the trajectory's update of the first tick at or after it."""
    stop = StopRequest()

    def hook(t_s: float) -> None:
        if t_s >= at_s:
            stop.set(kind)

    def wrap(built: BuiltJob, _period_s: float) -> None:
        set_trajectory(built, HookTrajectory(built.trajectory, hook=hook))

    return run(rig_, step_job(rig_.site, duration_s), wrap=wrap, stop=stop)
