"""Unit tests of the tick loop against a small deterministic fake drive protocol.

No bus and no emulator: the fake answers every tick at once, with a fixed posture (or a
scripted failure), and a fake real-time clock injects lateness at chosen ticks, so the
overrun policy, the ramp-down, the phases, the recording slots and the per-tick
allocations can be checked exactly.

String formatting per tick: the loop's f-strings sit only in fault branches. Rather than
inspect bytecode, the gc test below runs the steady state (no fault) and finds no
gc-tracked allocation per tick; a formatted string is not gc-tracked, so that part is
argued by construction (review), not measured here.
"""

from __future__ import annotations

import dataclasses
import gc
import os
import threading
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest
from fault_harness import HookTrajectory, set_trajectory

from daemon.clock import ClockKind, LockstepClock, RealtimeClock
from daemon.config import SiteConfig, default_site
from daemon.config_job import JobConfig, parse_job
from daemon.job_build import REST_POSTURE_RAD, build_job
from daemon.job_runner import tick_spin_s
from daemon.recording import Recorder
from daemon.recording_layout import RecordingStatus
from daemon.recording_reader import read_recording
from daemon.sched_probe import SCHEDSTAT_PATH
from daemon.stop_request import StopKind, StopRequest
from daemon.tick_loop import (
    RAMP_DOWN_TICKS,
    STOPPED_NOW_REASON,
    FaultKind,
    JobStatus,
    Phase,
    TickLoop,
)
from daemon.tick_phases import SPIN_DOWN_S
from drivers.base import DriveEvent, DriveProtocol, DriveState
from hilcore.errors import BusError

Q0 = (-1.5707963267948966, 0.0)


class FakeDrives(DriveProtocol):
    """Three drives that answer every tick at once with a fixed posture."""

    def __init__(self) -> None:
        super().__init__(3)
        self.positions_rad[0], self.positions_rad[1] = Q0
        for i in range(3):
            self.states[i] = DriveState.ENABLED
        self.ticks = 0
        self.fail_send_at = -1
        self.incomplete_at: frozenset[int] = frozenset()
        self.sent_torque_1: list[float] = []
        self.record_torque = False
        self.safe_calls: list[str] = []
        self.spin_rad_s = 0.0
        self.spinning = False
        self.spin_off_at = -1
        """The SYNC count at which the spin was last turned off."""

    def bring_up(self) -> None:
        pass

    def begin_tick(self) -> None:
        self.ticks += 1

    def collect_feedback(self, deadline_s: float) -> bool:
        complete = self.ticks not in self.incomplete_at
        for i in range(3):
            self.feedback_received[i] = complete
        if complete:
            self.positions_rad[2] += self.spin_rad_s * 0.001
        return complete

    def send_commands(self) -> None:
        if self.ticks == self.fail_send_at:
            raise BusError("test: send failed")
        if self.record_torque:
            self.sent_torque_1.append(self.command_torque_nm[0])

    def service_idle(self, now_s: float) -> None:
        pass

    def spin(self, on: bool) -> None:
        if self.spinning and not on:
            self.spin_off_at = self.ticks
        self.spinning = on

    def zero_torque(self) -> None:
        self.safe_calls.append("zero")

    def quick_stop(self) -> None:
        self.safe_calls.append("quick_stop")

    def enable(self) -> None:
        pass

    def disable(self) -> None:
        self.safe_calls.append("disable")
        raise BusError("test: disable failed too")

    def fault_reset(self) -> None:
        pass

    def shutdown(self) -> None:
        pass

    def poll_events(self) -> list[DriveEvent]:
        self.events_pending = False
        return []

    def bus_time_per_tick_s(self, worst_case: bool = True) -> float:
        return 0.0


class LateClock(RealtimeClock):
    """A real-time clock in simulated time: each wait returns at its deadline, except at the
    chosen loop iterations, which wake ``late`` seconds after it."""

    __slots__ = ("_late", "_n", "_t")
    kind = ClockKind.REALTIME

    def __init__(self, late: dict[int, float]) -> None:
        super().__init__()
        self._late = late
        self._n = 0
        self._t = 0.0

    def start(self) -> float:
        self._t = 0.0
        return 0.0

    def now(self) -> float:
        return self._t

    def wait_until(self, deadline_s: float) -> float:
        self._n += 1
        self._t = max(self._t, deadline_s + self._late.get(self._n, 0.0))
        return self._t


def hold_job(site: SiteConfig, duration_s: float = 0.1) -> JobConfig:
    return parse_job(
        {
            "name": "unit",
            "duration_s": duration_s,
            "trajectory": {"kind": "step", "q0": ["-pi/2", 0], "q_target": ["-pi/2 + 0.5", 0.5]},
            "controller": {"k0": [10, 10], "k1": [0.02, 0.06]},
            "observer": {"kind": "smdob", "gains": "adaptive"},
        },
        "<unit>",
        site,
    )


def site_no_gc_freeze() -> SiteConfig:
    site = default_site()
    return dataclasses.replace(site, realtime=dataclasses.replace(site.realtime, freeze_gc=False))


def run(
    proto: FakeDrives,
    clock: RealtimeClock | LockstepClock,
    duration_s: float = 0.1,
    *,
    spin_up_s: float = 0.01,
    recorder: Recorder | None = None,
    stop: threading.Event | None = None,
    site: SiteConfig | None = None,
) -> tuple[TickLoop, object]:
    site = site if site is not None else default_site()
    loop = TickLoop(proto, site, clock)
    built = build_job(hold_job(site, duration_s), site, Q0)
    out = loop.run_job(built, stop or threading.Event(), recorder, spin_up_s=spin_up_s)
    return loop, out


def test_missed_periods_skipped_and_counted_with_true_elapsed_time(tmp_path: Path) -> None:
    """A wake-up 5.5 periods late skips 5 periods (no burst), counts them, and the recorded
    job time (what the controller got) jumps by the true elapsed time."""
    proto = FakeDrives()
    rec = Recorder(tmp_path / "r.mcap")
    _, out = run(proto, LateClock({30: 0.0055}), recorder=rec)
    assert out.status is JobStatus.COMPLETED  # type: ignore[attr-defined]
    assert out.missed_deadlines == 5  # type: ignore[attr-defined]
    r = read_recording(tmp_path / "r.mcap")
    k = r.ticks["tick"]
    jump = int((k[1:] - k[:-1]).argmax())
    assert k[jump + 1] - k[jump] == 6
    assert r.ticks["t_s"][jump + 1] - r.ticks["t_s"][jump] == pytest.approx(0.0065)
    assert r.timing["overruns"][-1] == 5
    assert len(k) == proto.ticks  # one loop iteration per SYNC, no catch-up burst


class SlowSetupClock(LateClock):
    """:class:`LateClock` whose simulated time also passes outside the waits
    (:meth:`spend`), as the wall clock does while the loop builds a job's stages."""

    __slots__ = ()

    def spend(self, seconds: float) -> None:
        self._t += seconds


def test_building_the_stages_does_not_make_the_first_ticks_late(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """Building the job's stages takes wall time (about 0.5 ms here, more under load). The
    job's time axis starts after it, so the first tick is on time: started before, the
    first ticks woke that much late, and in real time against the emulator up to four in a
    row missed their feedback deadline, which faulted jobs at their start."""
    clock = SlowSetupClock({})
    build = TickLoop._pipeline

    def slow_build(self: TickLoop, *args: object, **kwargs: object) -> object:
        pipeline = build(self, *args, **kwargs)  # type: ignore[arg-type]
        clock.spend(0.0055)  # 5.5 periods
        return pipeline

    monkeypatch.setattr(TickLoop, "_pipeline", slow_build)
    rec = Recorder(tmp_path / "r.mcap")
    _, out = run(FakeDrives(), clock, recorder=rec)
    assert out.status is JobStatus.COMPLETED, out  # type: ignore[attr-defined]
    assert out.missed_deadlines == 0  # type: ignore[attr-defined]
    timing = read_recording(tmp_path / "r.mcap").timing
    assert timing["tick"][0] == 0
    assert timing["lateness_us"][0] == 0.0


class MovingDrives(FakeDrives):
    """Joint 1 moves at ``speed_rad_s``: one period's worth at every tick with complete
    feedback, as the lockstep emulator's plant steps one period per SYNC (so it does not
    move while the master is held up)."""

    def __init__(self, speed_rad_s: float) -> None:
        super().__init__()
        self.speed_rad_s = speed_rad_s

    def collect_feedback(self, deadline_s: float) -> bool:
        complete = super().collect_feedback(deadline_s)
        if complete:
            self.positions_rad[0] += self.speed_rad_s * 0.001
        return complete


def test_torque_starts_from_a_measurement_after_a_late_end_of_spin_up(tmp_path: Path) -> None:
    """The first tick after spin-up wakes 15 periods late and its feedback is missing: its
    position is an extrapolation over the whole gap. Torque must not start from it (the
    controller and the velocity filter would be re-initialised from a position that was
    never measured, and the next sample differenced against it: a velocity spike, seen as
    a velocity-limit fault in real time on a loaded machine); it starts at the next tick,
    from that tick's measurement, and the estimate stays near the true speed."""
    speed = 2.0
    proto = MovingDrives(speed)
    first_torque = 10  # spin_up_s = 0.01 at 1 kHz; the fakes count ticks from 1
    proto.incomplete_at = frozenset({first_torque + 1})
    proto.record_torque = True
    rec = Recorder(tmp_path / "late.mcap")
    _, out = run(proto, LateClock({first_torque + 1: 0.0155}), recorder=rec)
    assert out.status is JobStatus.COMPLETED, out  # type: ignore[attr-defined]
    assert out.missed_deadlines == 15  # type: ignore[attr-defined]
    assert proto.sent_torque_1[first_torque] == 0.0  # the extrapolated tick: no torque yet
    assert proto.sent_torque_1[first_torque + 1] != 0.0  # torque from the next one
    qd = read_recording(tmp_path / "late.mcap").ticks["qd"][:, 0]
    assert np.max(np.abs(qd[first_torque:] - speed)) < 0.5 * speed, qd[first_torque:][:5]


def test_overrun_budget_fault_and_safe_state_on_every_step() -> None:
    """Four late ticks in a row exceed max_consecutive_misses = 3: OVERRUN_BUDGET; the safe
    state tries every step although disable fails."""
    proto = FakeDrives()
    late = dict.fromkeys(range(20, 24), 0.0012)
    loop, out = run(proto, LateClock(late))
    assert out.status is JobStatus.FAULTED  # type: ignore[attr-defined]
    assert out.fault is FaultKind.OVERRUN_BUDGET  # type: ignore[attr-defined]
    assert "4 consecutive ticks" in out.reason  # type: ignore[attr-defined]
    assert proto.safe_calls == ["zero", "quick_stop", "disable"]
    assert loop.phase is Phase.DONE


def _late_every_200(first: int, count: int, late_s: float) -> dict[int, float]:
    """Wake-ups ``late_s`` late at every 200th loop iteration from ``first`` on (never two
    in a row: the consecutive budget stays out of it)."""
    return {first + 200 * i: late_s for i in range(count)}


def test_missed_periods_within_the_per_second_budget_complete_in_every_window() -> None:
    """20 missed periods (the budget, max_misses_per_s) in the first second of ticks and 20
    in the next: the count starts again with each one-second window, the job completes."""
    proto = FakeDrives()
    late = _late_every_200(100, 4, 0.0055) | _late_every_200(1150, 4, 0.0055)
    _, out = run(proto, LateClock(late), 2.0)
    assert out.status is JobStatus.COMPLETED, out  # type: ignore[attr-defined]
    assert out.missed_deadlines == 40  # type: ignore[attr-defined]


def test_missed_periods_over_the_per_second_budget_fault_at_the_tick_that_crosses_it() -> None:
    """Five wake-ups 5 periods late within one second: the fifth takes the window's count
    to 25 > 20 and faults OVERRUN_BUDGET at that tick."""
    proto = FakeDrives()
    loop, out = run(proto, LateClock(_late_every_200(100, 5, 0.0055)), 2.0)
    assert out.status is JobStatus.FAULTED, out  # type: ignore[attr-defined]
    assert out.fault is FaultKind.OVERRUN_BUDGET  # type: ignore[attr-defined]
    assert out.reason == "25 missed periods within 1 s (budget 20)"  # type: ignore[attr-defined]
    assert out.missed_deadlines == 25  # type: ignore[attr-defined]
    assert out.fault_tick == 900 - 1 + 25  # type: ignore[attr-defined]
    assert proto.ticks == 900  # the fault's tick is the last one
    assert loop.phase is Phase.DONE


def test_throttled_warning_counts() -> None:
    proto = FakeDrives()
    proto.incomplete_at = frozenset({40, 41, 60})
    loop, out = run(proto, LockstepClock())
    assert out.status is JobStatus.COMPLETED  # type: ignore[attr-defined]
    assert out.feedback_timeouts == 3  # type: ignore[attr-defined]
    assert loop.feedback_warning.hits == 3
    late_loop, _ = run(FakeDrives(), LateClock({10: 0.0015, 50: 0.0011}))
    assert late_loop.late_warning.hits == 2


def _stop_at(
    loop: TickLoop, stop: StopRequest, kind: StopKind, at_s: float, seen: list[Phase]
) -> Callable[[float], None]:
    def hook(t_s: float) -> None:
        if not seen or seen[-1] is not loop.phase:
            seen.append(loop.phase)
        if t_s >= at_s:
            stop.set(kind)

    return hook


def test_controlled_stop_moves_to_rest_then_ramps_down(tmp_path: Path) -> None:
    """A controlled stop during the run: the reference leaves the trajectory for the stop
    move (the return phase) to the rest posture, link 3 is stopped while the posture is
    held (the spin-down), then the torque scales to zero over RAMP_DOWN_TICKS, then servo
    off (disable: the dynamic brakes stop the arm); status STOPPED, no safe state (no zero
    torque at once, no quick stop); spin-up ticks carry zero torque."""
    proto = FakeDrives()
    proto.record_torque = True
    stop = StopRequest()
    seen: list[Phase] = []
    rec = Recorder(tmp_path / "s.mcap")
    site = default_site()
    loop = TickLoop(proto, site, LockstepClock())
    built = build_job(hold_job(site, 1.0), site, Q0)
    hook = _stop_at(loop, stop, StopKind.CONTROLLED, 0.05, seen)
    set_trajectory(built, HookTrajectory(built.trajectory, hook=hook))
    out = loop.run_job(built, stop, rec, spin_up_s=0.02)
    assert out.status is JobStatus.STOPPED
    assert out.reason == "stopped by the operator"
    assert seen == [Phase.RUN]  # the hook's trajectory is left at the stop
    assert proto.safe_calls == ["disable"]
    u = proto.sent_torque_1
    assert all(x == 0.0 for x in u[:20])  # spin-up
    ramp = u[-(RAMP_DOWN_TICKS + 1) :]
    assert ramp[-1] == 0.0
    r = read_recording(tmp_path / "s.mcap")
    assert r.status is RecordingStatus.STOPPED
    q_des = r.ticks["q_des"]
    t = r.ticks["t_s"]
    k_stop = int(np.flatnonzero(t >= 0.05 - 1e-9)[0])
    # the hold's target (Q0 + 0.5) is 0.5 rad from rest: a 0.5 s move, then the ramp
    assert q_des[k_stop, 0] == pytest.approx(Q0[0] + 0.5)
    spin_down = round(SPIN_DOWN_S / site.tick.period_s)
    assert len(u) - 1 - k_stop == round(0.5 / site.tick.period_s) + spin_down + RAMP_DOWN_TICKS + 1
    # the spin is stopped under control: at the end of the move, torque still on
    spin_off = proto.spin_off_at
    assert spin_off == len(u) - RAMP_DOWN_TICKS - 1 - spin_down  # the tick it is staged in
    assert all(x != 0.0 for x in u[spin_off : -(RAMP_DOWN_TICKS + 1)])
    assert np.max(np.abs(np.diff(q_des[k_stop:, 0]))) < 2.0 * site.tick.period_s  # < 2 rad/s
    assert (q_des[-1, 0], q_des[-1, 1]) == pytest.approx(REST_POSTURE_RAD)


def test_stop_now_zeroes_the_torque_at_its_tick_and_takes_the_safe_state(
    tmp_path: Path,
) -> None:
    proto = FakeDrives()
    proto.record_torque = True
    stop = StopRequest()
    seen: list[Phase] = []
    rec = Recorder(tmp_path / "n.mcap")
    site = default_site()
    loop = TickLoop(proto, site, LockstepClock())
    built = build_job(hold_job(site, 1.0), site, Q0)
    hook = _stop_at(loop, stop, StopKind.NOW, 0.05, seen)
    set_trajectory(built, HookTrajectory(built.trajectory, hook=hook))
    out = loop.run_job(built, stop, rec, spin_up_s=0.02)
    assert out.status is JobStatus.STOPPED
    assert out.reason == STOPPED_NOW_REASON
    assert out.fault is None
    assert proto.safe_calls == ["zero", "quick_stop", "disable"]
    u = proto.sent_torque_1
    t = read_recording(tmp_path / "n.mcap").ticks["t_s"]
    k_stop = int(np.flatnonzero(t >= 0.05 - 1e-9)[0])
    assert len(u) == k_stop + 1  # the stop's tick is the last
    assert u[-1] == 0.0
    assert u[-2] != 0.0
    assert out.safe_state_tick == k_stop
    assert read_recording(tmp_path / "n.mcap").status is RecordingStatus.STOPPED


class _EscalatingStop(StopRequest):
    """A controlled stop asked for at the loop's n-th poll, a stop now at its m-th."""

    def __init__(self, controlled_at: int, now_at: int) -> None:
        super().__init__()
        self.polls = 0
        self.controlled_at = controlled_at
        self.now_at = now_at

    def is_set(self) -> bool:
        self.polls += 1
        if self.polls == self.controlled_at:
            self.set(StopKind.CONTROLLED)
        if self.polls == self.now_at:
            self.set(StopKind.NOW)
        return super().is_set()


def test_a_stop_now_overrides_a_controlled_stop_in_progress() -> None:
    proto = FakeDrives()
    proto.record_torque = True
    site = default_site()
    loop = TickLoop(proto, site, LockstepClock())
    built = build_job(hold_job(site, 1.0), site, Q0)
    stop = _EscalatingStop(70, 170)  # 100 ticks into the 0.5 s move to rest
    out = loop.run_job(built, stop, None, spin_up_s=0.02)
    assert out.status is JobStatus.STOPPED
    assert out.reason == STOPPED_NOW_REASON
    assert out.safe_state_tick == 169
    assert proto.safe_calls == ["zero", "quick_stop", "disable"]
    assert proto.sent_torque_1[-1] == 0.0
    assert proto.sent_torque_1[-2] != 0.0


def test_recording_slot_contents(tmp_path: Path) -> None:
    proto = FakeDrives()
    proto.spin_rad_s = 62.0
    rec = Recorder(tmp_path / "c.mcap")
    run(proto, LockstepClock(), 0.05, recorder=rec)
    r = read_recording(tmp_path / "c.mcap")
    t = r.ticks
    n = len(t["tick"])
    assert t["q"][:, 0].tolist() == [Q0[0]] * n
    assert t["t_s"][0] == pytest.approx(-0.01)
    in_job = np.flatnonzero(t["t_s"] < 0.05)[-1]  # the hold job's last tick
    assert t["q_des"][in_job, 0] == pytest.approx(Q0[0] + 0.5)
    assert t["e"][in_job, 0] == pytest.approx(-0.5)
    # then the return to rest: the job ends with the arm brought to hanging
    assert (t["q_des"][-1, 0], t["q_des"][-1, 1]) == pytest.approx(REST_POSTURE_RAD)
    assert t["spin_rad_s"][5] == pytest.approx(62.0)
    assert t["statusword"].shape == (n, 3)
    assert r.status is RecordingStatus.COMPLETED


@pytest.mark.skipif(not Path(SCHEDSTAT_PATH).exists(), reason="no per-thread schedstat")
def test_recording_has_the_tick_threads_cpu_time_and_run_queue_wait(tmp_path: Path) -> None:
    """Per tick, cpu_us and run_wait_us are the tick thread's schedstat differences: finite,
    not negative, and together no more than the wall time the job took."""
    proto = FakeDrives()
    rec = Recorder(tmp_path / "w.mcap")
    start = time.monotonic()
    run(proto, LockstepClock(), 0.05, recorder=rec)
    wall_us = (time.monotonic() - start) * 1e6
    timing = read_recording(tmp_path / "w.mcap").timing
    cpu = timing["cpu_us"]
    wait = timing["run_wait_us"]
    assert len(cpu) == proto.ticks
    assert np.isfinite(cpu).all()
    assert np.isfinite(wait).all()
    assert (cpu >= 0.0).all()
    assert (wait >= 0.0).all()
    assert cpu.sum() > 0.0  # the loop did run on a CPU
    assert cpu.sum() + wait.sum() <= wall_us


def test_bus_error_on_send_faults_bus_error() -> None:
    proto = FakeDrives()
    proto.fail_send_at = 30
    _, out = run(proto, LockstepClock())
    assert out.fault is FaultKind.BUS_ERROR  # type: ignore[attr-defined]
    assert out.fault_tick == 29  # type: ignore[attr-defined]


def test_incomplete_feedback_predicts_position() -> None:
    """A missing TPDO within the budget: the joint is predicted from its filtered velocity,
    not frozen, and the job goes on."""
    proto = FakeDrives()
    proto.incomplete_at = frozenset({25})
    _, out = run(proto, LockstepClock())
    assert out.status is JobStatus.COMPLETED  # type: ignore[attr-defined]
    assert out.feedback_timeouts == 1  # type: ignore[attr-defined]


def _net_gc_allocations(ticks_s: float) -> int:
    proto = FakeDrives()
    site = site_no_gc_freeze()
    loop = TickLoop(proto, site, LockstepClock())
    built = build_job(hold_job(site, ticks_s), site, Q0)
    stop = threading.Event()
    gc.collect()
    gc.disable()
    try:
        before = gc.get_count()[0]
        loop.run_job(built, stop, None, spin_up_s=0.0)
        after = gc.get_count()[0]
    finally:
        gc.enable()
    return after - before


def test_no_gc_tracked_allocation_per_tick() -> None:
    """Net gc-tracked allocations of a whole job do not grow with its length (100 vs 2100
    ticks): the steady-state tick allocates no container."""
    short = _net_gc_allocations(0.1)
    long = _net_gc_allocations(2.1)
    assert long - short <= 5, (short, long)


@pytest.mark.parametrize("spin_s", [0.0, 0.0005])
def test_the_realtime_clock_never_wakes_before_the_deadline(spin_s: float) -> None:
    clock = RealtimeClock(spin_s=spin_s)
    clock.start()
    for k in range(1, 21):
        deadline = k * 0.001
        assert clock.wait_until(deadline) >= deadline


def test_the_realtime_clock_spin_spends_its_stretch_awake() -> None:
    """With a spin, the thread's CPU time over the waits covers the spun stretch of each
    (a sleep takes none). The margin (a quarter of it) holds on a loaded machine, where
    the spinning thread gets only part of a CPU."""
    ticks = 50
    cpu_s = {}
    for spin_s in (0.0, 0.0008):
        clock = RealtimeClock(spin_s=spin_s)
        clock.start()
        before = time.thread_time()
        for k in range(1, ticks + 1):
            clock.wait_until(k * 0.001)
        cpu_s[spin_s] = time.thread_time() - before
    assert cpu_s[0.0008] > cpu_s[0.0] + 0.25 * ticks * 0.0008


@pytest.mark.parametrize("spin_s", [-1e-6, 0.01])
def test_the_realtime_clock_refuses_an_absurd_spin(spin_s: float) -> None:
    with pytest.raises(ValueError, match="spin_s"):
        RealtimeClock(spin_s=spin_s)


def test_the_tick_spins_only_pinned_to_its_own_cpu() -> None:
    site = default_site()
    before = os.sched_getaffinity(0)
    cpus = sorted(before)
    spin = dataclasses.replace(site.realtime, spin_wait_us=100.0, cpu_affinity=(cpus[-1],))
    assert tick_spin_s(dataclasses.replace(spin, cpu_affinity=())) == 0.0  # not pinned
    assert tick_spin_s(dataclasses.replace(spin, spin_wait_us=0.0)) == 0.0
    if len(cpus) < 2 or len(cpus) < (os.cpu_count() or 1):
        pytest.skip("needs every CPU of the machine, two or more")
    assert tick_spin_s(spin) == 0.0  # this thread is not pinned yet
    os.sched_setaffinity(0, {cpus[-1]})
    try:
        assert tick_spin_s(spin) == pytest.approx(100e-6)
    finally:
        os.sched_setaffinity(0, before)
