"""Every safety fault of the daemon, driven through the emulator's fault injection, on the
virtual bus and on vcan0 (``tools/run-vcan-suite`` runs the ``socketcan`` variants inside
user-mode-linux).

Each test runs the daemon's real master and tick loop (lockstep, except the overrun
budget) against the emulated arm, places a fault at a known job tick (see
``fault_harness``), and asserts: the job FAULTED with the fault's kind and a reason naming
it; the tick at which the fault was detected, within the bound stated per test; zero
torque at the emulated drives from the next SYNC after that tick, and their CiA 402 state
quick stop / disabled afterwards (when the master cannot talk any more, the drives' own
RPDO watchdog must stop them instead); a readable recording with status faulted, the
reason, and every tick up to the fault; then, after ``fault_reset()`` and ``enable()``, a
second job in the same session completes.
"""

from __future__ import annotations

import dataclasses
import functools
import math
import subprocess
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest
from fault_harness import (
    STOPPED_STATES,
    EnobufsBus,
    FaultRun,
    HookTrajectory,
    Rig,
    StallOnce,
    enobufs_rig,
    job_tick_of_time,
    make_site,
    rig,
    run,
    set_trajectory,
    step_job,
)

from daemon.config import TickClock
from daemon.config_job import parse_job
from daemon.job_build import BuiltJob
from daemon.recording_layout import RecordingStatus
from daemon.tick_loop import SPIN_UP_S, FaultKind, JobStatus
from drivers.cia402.objects import Cia402State, cob_tpdo1
from sim_bus.faults import (
    BusOff,
    CorruptPayload,
    Direction,
    DriveFaultAt,
    DropFrames,
    StopHeartbeat,
    Window,
)
from smdob_hil.co_schedule import shared_cpu
from smdob_hil.embedded import lockstep_emulator_thread

BUSES = [
    pytest.param("virtual", id="virtual"),
    pytest.param("socketcan", id="vcan0", marks=pytest.mark.socketcan),
]
T = 0.001
INJECT = 600
"""Job tick of the injection: 100 ticks into the step (spin-up is 500 ticks)."""
RPDO_TIMEOUT_TICKS = 20
"""The drives' RPDO watchdog (site rpdo_timeout_ms = 20 at 1 kHz)."""


@pytest.fixture(params=BUSES)
def bus_kind(request: pytest.FixtureRequest) -> str:
    kind: str = request.param
    return kind


@pytest.fixture
def arm(bus_kind: str, tmp_path: Path) -> Iterator[Rig]:
    with rig(bus_kind, tmp_path) as r:
        yield r


# --------------------------------------------------------------------------------------
# common assertions
# --------------------------------------------------------------------------------------


def assert_faulted(result: FaultRun, kind: FaultKind, *, min_tick: int, max_tick: int) -> int:
    """Status, kind, detection tick within [min_tick, max_tick], and the recording."""
    out = result.outcome
    assert out.status is JobStatus.FAULTED, out
    assert out.fault is kind, out
    assert out.fault_tick is not None
    assert min_tick <= out.fault_tick <= max_tick, (out.fault_tick, min_tick, max_tick)
    assert out.safe_state_tick == out.fault_tick
    rec = result.recording
    assert rec.status is RecordingStatus.FAULTED
    assert rec.reason == out.reason
    assert not rec.truncated
    ticks = rec.ticks["tick"]
    assert len(ticks) == out.ticks
    assert ticks[-1] == out.fault_tick
    return out.fault_tick


def assert_contiguous(result: FaultRun) -> None:
    """Lockstep: every sample 0 … fault tick was recorded, none skipped."""
    ticks = result.recording.ticks["tick"]
    np.testing.assert_array_equal(ticks, np.arange(len(ticks)))


def assert_master_stopped_arm(result: FaultRun, fault_tick: int) -> None:
    """Zero torque from the SYNC after the fault tick on; the drives stopped afterwards."""
    before = result.sync(min(fault_tick, result.inject_tick or fault_tick) - 1)
    assert before.tau_nm[0] != 0.0, "the test needs torque before the fault"
    zero_from = result.torque_zero_from()
    assert zero_from is not None
    assert zero_from <= result.s0 + fault_tick + 1, (zero_from, result.s0 + fault_tick)
    assert all(s in STOPPED_STATES for s in result.final_states), result.final_states
    for record in result.log:
        if record.index > result.s0 + fault_tick + 1:
            assert Cia402State.OPERATION_ENABLED not in record.states[:2], record


def assert_second_job_completes(arm: Rig) -> None:
    """The daemon keeps running: after the fault is cleared the next job completes, and it
    starts from the measured state (observer and commands re-initialised)."""
    arm.control.clear_faults()
    arm.recover()
    again = run(arm, step_job(arm.site, 0.2, name="after_fault"))
    assert again.outcome.status is JobStatus.COMPLETED, again.outcome
    assert again.recording.status is RecordingStatus.COMPLETED
    ticks = again.recording.ticks
    first_run = round(SPIN_UP_S / arm.period_s)
    assert ticks["u"][first_run - 1, 0] == 0.0  # spin-up: no torque
    truth0 = again.sync(0).q_rad
    assert abs(ticks["q"][0, 0] - truth0[0]) < 1e-3
    assert abs(ticks["q"][0, 1] - truth0[1]) < 1e-3


# --------------------------------------------------------------------------------------
# the faults
# --------------------------------------------------------------------------------------


def test_feedback_timeout(arm: Rig) -> None:
    """Node 1's TPDO1 dropped for 10 ticks: the budget (3) is exceeded at the 4th missing
    tick, so the fault tick is exactly INJECT + 3. While within the budget the loop predicts
    joint 1 from its last measurement (the recorded q stays close to the truth)."""
    budget = arm.site.overrun.max_feedback_timeouts
    drop = DropFrames(cob_tpdo1(1), Window(0.0), Direction.TX)
    result = run(
        arm,
        step_job(arm.site),
        [(INJECT, lambda t: dataclasses.replace(drop, window=Window(t, t + 10 * T)))],
    )
    tick = assert_faulted(
        result, FaultKind.FEEDBACK_TIMEOUT, min_tick=INJECT + budget, max_tick=INJECT + budget
    )
    assert f"{budget + 1} consecutive ticks" in result.outcome.reason
    assert result.outcome.feedback_timeouts == budget + 1
    assert_contiguous(result)
    q = result.recording.ticks["q"]
    for k in range(INJECT, tick + 1):
        assert abs(q[k, 0] - result.sync(k).q_rad[0]) < 2e-3, k
    assert q[INJECT, 0] != q[INJECT - 1, 0]  # predicted, not frozen
    assert_master_stopped_arm(result, tick)
    assert_second_job_completes(arm)


def test_emcy_drive_fault(arm: Rig) -> None:
    """Drive 2 raises EMCY 0x2310 at INJECT: detected in the same tick (bound 0)."""
    result = run(arm, step_job(arm.site), [(INJECT, lambda t: DriveFaultAt(2, t, 0x2310))])
    tick = assert_faulted(result, FaultKind.DRIVE_FAULT, min_tick=INJECT, max_tick=INJECT)
    assert "node 2" in result.outcome.reason
    assert "0x2310" in result.outcome.reason
    assert_contiguous(result)
    assert_master_stopped_arm(result, tick)
    assert result.final_states[1] is Cia402State.FAULT
    assert_second_job_completes(arm)


def test_statusword_fault(arm: Rig) -> None:
    """One TPDO1 of drive 2 arrives with the fault bit (3) of its statusword set: detected
    in that tick (bound 0), and the master stops the (otherwise healthy) drives."""
    corrupt = CorruptPayload(cob_tpdo1(2), b"\x08", None, Window(0.0), Direction.TX)
    result = run(
        arm,
        step_job(arm.site),
        [(INJECT, lambda t: dataclasses.replace(corrupt, window=Window(t, count=1)))],
    )
    tick = assert_faulted(result, FaultKind.DRIVE_FAULT, min_tick=INJECT, max_tick=INJECT)
    assert "node 2: statusword fault" in result.outcome.reason
    assert_contiguous(result)
    assert_master_stopped_arm(result, tick)
    assert result.final_states[1] is Cia402State.SWITCH_ON_DISABLED
    assert_second_job_completes(arm)


def test_lost_heartbeat(arm: Rig) -> None:
    """Drive 2 stops its heartbeat (100 ms period) at INJECT; the master allows 250 ms, so
    the loss is detected 150 … 251 ticks after the injection."""
    timeout = arm.site.protocol.drive_heartbeat_timeout_ms
    period = arm.site.protocol.drive_heartbeat_ms
    result = run(
        arm,
        step_job(arm.site, 0.5),
        [(INJECT - 50, lambda t: StopHeartbeat(2, Window(t, t + 0.3)))],
    )
    inject = INJECT - 50
    tick = assert_faulted(
        result,
        FaultKind.HEARTBEAT_LOST,
        min_tick=inject + timeout - period,
        max_tick=inject + timeout + 1,
    )
    assert "node 2" in result.outcome.reason
    assert "heartbeat" in result.outcome.reason
    assert_contiguous(result)
    assert_master_stopped_arm(result, tick)
    assert_second_job_completes(arm)


def test_non_finite(arm: Rig) -> None:
    """A trajectory that turns NaN at t = 0.1 s: detected in that tick (bound 0)."""
    t_nan = 0.1

    def wrap(built: BuiltJob, _period_s: float) -> None:
        set_trajectory(built, HookTrajectory(built.trajectory, nan_from_s=t_nan - T / 2))

    result = run(arm, step_job(arm.site), wrap=wrap)
    at = job_tick_of_time(arm.site, SPIN_UP_S, 0.0, t_nan)
    tick = assert_faulted(result, FaultKind.NON_FINITE, min_tick=at, max_tick=at)
    assert "non-finite" in result.outcome.reason
    assert result.recording.ticks["u"][-1, 0] == 0.0  # what was sent: zero, not NaN
    assert math.isfinite(result.recording.ticks["u"][-2, 0])
    assert_contiguous(result)
    result.inject_tick = at
    assert_master_stopped_arm(result, tick)
    assert_second_job_completes(arm)


def test_position_limit(bus_kind: str, tmp_path: Path) -> None:
    """A site whose joint 2 may not pass 0.4 rad, and a step to 1 rad: the fault comes at
    the tick whose sample first exceeds the limit (bound +1 for the encoder's rounding).
    The emulated drives keep the normal site's limits: a drive holding the same limit
    would see the same sample and, as often as not, raise its EMCY first."""
    base = make_site(bus_kind)
    nodes = [
        dataclasses.replace(n, position_max_rad=0.4) if n.joint_index == 1 else n
        for n in base.nodes
    ]
    site = make_site(bus_kind, nodes=nodes)
    job = step_job(base)  # the job file is valid for the normal site, not this one
    with rig(bus_kind, tmp_path, site, drive_limits=base) as arm:
        result = run(arm, job)
        crossing = next(r.index for r in result.log if r.q_rad[1] > 0.4) - result.s0
        tick = assert_faulted(result, FaultKind.LIMIT, min_tick=crossing, max_tick=crossing + 1)
        assert "position limit" in result.outcome.reason
        assert result.recording.ticks["q"][-1, 1] > 0.4
        assert result.recording.ticks["q"][-2, 1] <= 0.4
        assert_contiguous(result)
        result.inject_tick = crossing
        assert_master_stopped_arm(result, tick)
        # No second job here: the arm is beyond the site's limit, where the daemon's own
        # check would fault the next job at its first tick.


def _bus_off(node: int, t_s: float) -> BusOff:
    return BusOff(node, Window(t_s, t_s + 0.06))


def test_all_nodes_bus_off(arm: Rig) -> None:
    """Every drive goes bus-off for 60 ms at INJECT: the master sees missing feedback and
    faults at INJECT + 3; its zero torque cannot reach the drives, so their own RPDO
    watchdog (20 ms) must stop them: torque held until then, zero from at most
    INJECT + 21."""
    budget = arm.site.overrun.max_feedback_timeouts
    result = run(
        arm,
        step_job(arm.site),
        [(INJECT, functools.partial(_bus_off, n)) for n in (1, 2, 3)],
    )
    assert_faulted(
        result, FaultKind.FEEDBACK_TIMEOUT, min_tick=INJECT + budget, max_tick=INJECT + budget
    )
    assert_contiguous(result)
    start = result.s0 + INJECT
    assert result.sync(INJECT + budget + 2).tau_nm[0] != 0.0  # the master's zero never came
    for node in (1, 2):
        stopped = result.first_stopped(node)
        assert stopped is not None
        assert stopped <= start + RPDO_TIMEOUT_TICKS + 1, stopped
    zero_from = result.torque_zero_from()
    assert zero_from is not None
    assert zero_from <= start + RPDO_TIMEOUT_TICKS + 1
    assert all(s in STOPPED_STATES for s in result.final_states)
    assert_second_job_completes(arm)


def test_enobufs(tmp_path: Path) -> None:
    """From tick INJECT's RPDOs on every send fails with ENOBUFS; after 10 consecutive
    failures the master reports a dead bus: BUS_ERROR within 3 ticks. Nothing reaches the
    drives (the lockstep emulator's time stands still without SYNC); once time passes at
    the drives, their RPDO watchdog stops them. (Virtual bus only: the wrapper sits in
    python-can, the same on both buses; vcan0's own dead-link case is the link-down test.)."""
    with enobufs_rig(tmp_path) as arm:
        bus = arm.sess.drives.bus
        assert isinstance(bus, EnobufsBus)
        result = run(arm, step_job(arm.site), before=lambda _s0: bus.arm_after_syncs(INJECT + 1))
        tick = assert_faulted(result, FaultKind.BUS_ERROR, min_tick=INJECT, max_tick=INJECT + 3)
        assert "ENOBUFS" in result.outcome.reason
        assert bus.failures >= arm.site.protocol.enobufs_limit
        assert_contiguous(result)
        assert result.log[-1].index == result.s0 + INJECT  # no SYNC after the fault tick's
        assert result.final_states[:2] == (Cia402State.OPERATION_ENABLED,) * 2
        arm.advance_drive_time(RPDO_TIMEOUT_TICKS + 5)
        log = arm.control.log(result.s0 + tick)
        stopped = next(r.index for r in log if r.states[0] in STOPPED_STATES)
        assert stopped <= result.s0 + INJECT + RPDO_TIMEOUT_TICKS + 1
        assert all(r.tau_nm[:2] == (0.0, 0.0) for r in log if r.index >= stopped)
        bus.restore()
        assert_second_job_completes(arm)


@pytest.mark.socketcan
def test_vcan0_link_down(tmp_path: Path) -> None:
    """``ip link set vcan0 down`` during tick INJECT (inside UML): the master's send fails
    with ENETDOWN in that tick's write phase, so the fault tick is INJECT (bound 0). With
    the link back up, time passes at the drives and their RPDO watchdog stops them; then the
    next job completes."""
    t_down = (INJECT - round(SPIN_UP_S / T) - 0.5) * T  # half a period early: k·T rounding

    def down(_t: float) -> None:
        subprocess.run(["ip", "link", "set", "vcan0", "down"], check=True)

    def wrap(built: BuiltJob, _period_s: float) -> None:
        hook = StallOnce(t_down, 0.0)

        def once(t: float) -> None:
            if not hook.done and t >= t_down:
                hook.done = True
                down(t)

        set_trajectory(built, HookTrajectory(built.trajectory, hook=once))

    with rig("socketcan", tmp_path) as arm:
        try:
            result = run(arm, step_job(arm.site), wrap=wrap)
        finally:
            subprocess.run(["ip", "link", "set", "vcan0", "up"], check=True)
        tick = assert_faulted(result, FaultKind.BUS_ERROR, min_tick=INJECT, max_tick=INJECT)
        assert "Network is down" in result.outcome.reason
        assert_contiguous(result)
        assert result.log[-1].index == result.s0 + INJECT
        arm.advance_drive_time(RPDO_TIMEOUT_TICKS + 5)
        log = arm.control.log(result.s0 + tick)
        stopped = next(r.index for r in log if r.states[0] in STOPPED_STATES)
        assert stopped <= result.s0 + INJECT + RPDO_TIMEOUT_TICKS + 1
        assert arm.control.errors() == []
        assert_second_job_completes(arm)


# --------------------------------------------------------------------------------------
# overrun: real-time clock, one deliberate stall
# --------------------------------------------------------------------------------------

RT_RATE_HZ = 200.0
"""The real-time tests tick at 200 Hz: in-process, the emulator shares the interpreter
(and the GIL) with the loop, and 1 kHz would miss deadlines of its own on a busy 2-core
machine."""


STALL_AT_S = 0.1
"""Job time of the tick whose update phase the stall hook holds up."""
OUT_OF_THE_WAY = 1_000_000
"""A budget no run reaches: for the rule a test is not about."""
OVER_BUDGET_PER_S = 100
"""The per-second budget of the over-budget test: 100 of the 200 periods in a second.

On a loaded 2-core machine the process misses periods by itself (a wake-up or a TPDO held
up by the scheduler or the VM; seen: 55 in one second beside a CPU hog at load 5-10). For
the machine alone to exceed this budget before the injected stall, the process would have
to be held up for half a second within the first 0.2 s of the job; the lockstep tests do
not tolerate such a stall either (``LOCKSTEP_FEEDBACK_TIMEOUT_S``)."""


def _stalled_tick(t_s: np.ndarray) -> int:
    """Index of the recorded tick the stall hook held up: the first at or after STALL_AT_S.

    Not the largest gap of tick indices: on a loaded machine the process can be held up
    for longer by itself, elsewhere in the job (seen: 95 ms between a wake-up and its SYNC).
    """
    return int(np.argmax(t_s >= STALL_AT_S))


def _stalled_run(
    bus_kind: str, tmp_path: Path, stall_periods: int, max_misses_per_s: int
) -> tuple[FaultRun, int]:
    site = make_site(bus_kind, clock=TickClock.REALTIME, rate_hz=RT_RATE_HZ)
    # Only the per-second budget is in play (``max_misses_per_s``), and only in the stalled
    # job: the rule of consecutive late ticks and the feedback-timeout budget are out of
    # the way (both are tested exactly, in simulated time, in tests/test_tick_loop.py), and
    # every budget is in the job after it. A loaded machine (or user-mode-linux, whose
    # system calls cost 8-15 µs) delays wake-ups and TPDOs by itself, and a tick that wakes
    # late gives up on its feedback: those must not decide the outcome.
    free = dataclasses.replace(
        site,
        overrun=dataclasses.replace(
            site.overrun,
            max_feedback_timeouts=OUT_OF_THE_WAY,
            max_misses_per_s=OUT_OF_THE_WAY,
            max_consecutive_misses=OUT_OF_THE_WAY,
        ),
    )
    site = dataclasses.replace(
        free, overrun=dataclasses.replace(free.overrun, max_misses_per_s=max_misses_per_s)
    )
    period = site.tick.period_s
    spin_up = 0.1
    stall = StallOnce(STALL_AT_S, stall_periods * period + 0.3 * period)

    def wrap(built: BuiltJob, _period_s: float) -> None:
        set_trajectory(built, HookTrajectory(built.trajectory, hook=stall))

    # A 0.2 rad step: non-zero torques from the first tick, but not the 1 rad step's
    # saturated ones, so that a stall the machine adds by itself during the transient
    # (seen: 38 ms) does not throw the arm (the lockstep plant does not move while the
    # master is held up, the master's clock does) into a velocity-limit fault.
    # The tick and the lockstep emulator's threads on one CPU, as the daemon runs every job
    # of a session with an in-process emulator (smdob_hil.co_schedule): a loaded CPU then
    # holds both up, not the emulator alone, which would fall behind the real-time master.
    with (
        rig(bus_kind, tmp_path, site) as arm,
        shared_cpu(lockstep_emulator_thread(arm.sess.emulator)),
    ):
        result = run(arm, step_job(site, 0.4, amplitude_rad=0.2), wrap=wrap, spin_up_s=spin_up)
        arm.sess.drives.loop.site = free  # read at each job's start
        assert_second_job_completes_rt(arm, spin_up)
    assert stall.done
    return result, stall_periods


def assert_second_job_completes_rt(arm: Rig, spin_up_s: float) -> None:
    arm.recover()
    job = parse_job(
        {
            "name": "rt_again",
            "duration_s": 0.1,
            "trajectory": {"kind": "hold", "q": ["-pi/2", 0]},
            "controller": {"k0": [10, 10], "k1": [0.02, 0.06]},
            "observer": {"kind": "none"},
        },
        "<fault test>",
        arm.site,
    )
    again = run(arm, job, spin_up_s=spin_up_s)
    assert again.outcome.status is JobStatus.COMPLETED, again.outcome


REALTIME_BUSES = [pytest.param("virtual", id="virtual")]
"""The overrun tests need a real-time clock that means something. Under user-mode-linux,
where the vcan0 suite runs in CI, every system call costs 8-15 µs and a 200 Hz real-time
loop misses deadlines by itself (docs/VCAN.md: timing there is for function tests only),
so the overrun budget is tested on the virtual bus here and, deterministically, with a fake
clock in tests/test_tick_loop.py. The loop's timing code does not depend on the bus."""


@pytest.mark.parametrize("bus", REALTIME_BUSES)
def test_stall_skipped_and_counted(bus: str, tmp_path: Path) -> None:
    """A 6-period stall: the periods are skipped (the sample index jumps, no burst of
    catch-up ticks), counted, and the controller gets the true elapsed time; the job
    completes. The budget is out of the way here: whether a count is within it is decided
    exactly in tests/test_tick_loop.py, and over it in the next test."""
    result, periods = _stalled_run(bus, tmp_path, 6, OUT_OF_THE_WAY)
    out = result.outcome
    assert out.status is JobStatus.COMPLETED, out
    ticks = result.recording.ticks["tick"]
    gaps = np.diff(ticks)
    t = result.recording.ticks["t_s"]
    jump = _stalled_tick(t)
    # the stall starts inside tick k, after its deadline: tick k + 1 wakes about
    # `periods` periods late, so at least periods - 1 periods are skipped
    assert gaps[jump] >= periods
    assert out.missed_deadlines >= periods - 1
    # every skipped period counted, a late first tick's (sample index > 0) included
    assert out.missed_deadlines == int(ticks[0]) + int(np.sum(gaps - 1))
    # The true elapsed time, not one period: tick k's own wake-up lateness (up to a period
    # on a loaded machine) shortens the measured interval, hence periods - 1.
    assert t[jump + 1] - t[jump] >= (periods - 1) / RT_RATE_HZ
    assert len(ticks) == out.ticks


@pytest.mark.parametrize("bus", REALTIME_BUSES)
def test_stall_over_budget(bus: str, tmp_path: Path) -> None:
    """A 150-period stall (budget: 100 missed periods per second): OVERRUN_BUDGET at the
    first tick after the stall, zero torque from the next SYNC."""
    result, periods = _stalled_run(bus, tmp_path, 150, OVER_BUDGET_PER_S)
    out = result.outcome
    assert out.status is JobStatus.FAULTED, out
    assert out.fault is FaultKind.OVERRUN_BUDGET
    assert "missed periods within 1 s (budget 100)" in out.reason
    ticks = result.recording.ticks["tick"]
    assert ticks[-1] == out.fault_tick
    # detected at the first tick after the stall
    assert _stalled_tick(result.recording.ticks["t_s"]) == len(ticks) - 2
    assert ticks[-1] - ticks[-2] >= periods
    assert out.missed_deadlines >= periods - 1
    assert result.recording.status is RecordingStatus.FAULTED
    assert result.recording.ticks["u"][-1].tolist() == [0.0, 0.0]
    zero_from = result.torque_zero_from()
    assert zero_from is not None
    assert zero_from <= result.log[-1].index
    last_job_sync = next(
        r.index for r in reversed(result.log) if r.tau_nm[0] != 0.0 or r.tau_nm[1] != 0.0
    )
    assert zero_from == last_job_sync + 1
    assert all(s in STOPPED_STATES for s in result.final_states)
