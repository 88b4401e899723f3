"""After either stop, after every injected fault and after a job's normal end, the emulated
arm is at rest within 2 s and the next job starts and completes (issue 11, item 1); from
the arm held raised 1 rad, a stop now and the faults miss the 2 s (docs/MODEL.md §12), and
that miss is asserted with its bound.

The daemon itself (``service_harness``: the service, its idle loop and its recovery, in
lockstep against the in-process emulator) runs a 1 rad step of both joints; in its run
phase the test injects a fault into the emulator or asks for a stop, as an operator would
(``smdob stop``, ``smdob stop --now``). The emulator's truth (every SYNC's true joint
speeds of all three links, and the drives' states) is logged from then on.

*At rest* means every link's true speed |q̇1|, |q̇2|, |q̇3| (the emulator's, not the
daemon's estimate; q̇3 is link 3's speed relative to link 2) below 0.05 rad/s. It is
asserted for every SYNC from 2 s after the arm was released, in emulated time, until 1 s
after the later of that and the daemon's enabling the drives again (so the between-jobs
state is at rest too, not only the braking). *Released* is the first SYNC at which no
drive is in operation enabled: for a stop now and a fault, within a few ms of the fault's
detection, when the master quick-stops and disables the drives (or, for a node gone
bus-off, when the drives' own RPDO watchdog does); for a controlled stop, at its end,
when the torque has been ramped off after the move to rest and the drives are disabled.
Then a next job must complete.

Emulated time moves only with SYNCs in lockstep, so a loaded machine slows the test down
but does not change what it measures; the daemon's rest detection differences positions
over the SYNCs it sent, not over the wall clock.
"""

from __future__ import annotations

import math
import threading
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path

import pytest
from fault_harness import FaultRun, Rig, rig, run, step_job, stopped_step
from rest_harness import CASES, measure
from service_harness import Harness, running_service, wait_for, write_job

from daemon import client
from daemon.stop_request import StopKind
from daemon.tick_loop import SPIN_UP_S
from daemon.tick_outcome import JobStatus
from drivers.cia402.objects import Cia402State, cob_tpdo1
from hilcore.errors import DriveFault
from sim_bus.drive import QUICK_STOP_DECEL_REV_S2, SPIN_STOPPED_RAD_S
from sim_bus.emulator import ArmEmulator, TruthSample
from sim_bus.faults import (
    BusOff,
    CorruptPayload,
    Direction,
    DriveFaultAt,
    DropFrames,
    FaultSpec,
    StopHeartbeat,
    Window,
)

REST_RAD_S = 0.05
"""Issue 11's rest: every link slower than this."""
REST_WITHIN_S = 2.0
"""Issue 11's target: at rest this long after the arm is released."""
HOLD_AFTER_ENABLE_S = 1.0
"""How long (emulated) the arm is watched after the drives are enabled again."""
RELEASE_AT_S = 0.1
"""Job time at which each injected fault is to end the job (the step is under way, the arm
moving fast): injected that long after the job's spin-up would end, less the fault's
detection delay."""

FAULTS: dict[str, tuple[float, Callable[[float], list[FaultSpec]]]] = {
    "emcy_joint2": (0.0, lambda t: [DriveFaultAt(node=2, at_s=t, emcy_code=0x2310)]),
    "emcy_spin_drive": (0.0, lambda t: [DriveFaultAt(node=3, at_s=t, emcy_code=0x5441)]),
    "statusword_fault": (
        0.0,
        lambda t: [CorruptPayload(cob_tpdo1(2), b"\x08", None, Window(t, count=1), Direction.TX)],
    ),
    "heartbeat_lost": (0.2, lambda t: [StopHeartbeat(node=2, window=Window(t, t + 0.5))]),
    "feedback_timeout": (
        0.0,
        lambda t: [DropFrames(cob_tpdo1(1), Window(t, t + 0.05), Direction.TX)],
    ),
    "bus_off_one_node": (0.0, lambda t: [BusOff(node=1, window=Window(t, t + 0.1))]),
    "bus_off_all_nodes": (
        0.0,
        lambda t: [BusOff(node=n, window=Window(t, t + 0.06)) for n in (1, 2, 3)],
    ),
}
"""The injected faults (those of tests/test_daemon_faults.py and bench/soak.py that end a
job through the emulator's fault injection), by name: the fault's detection delay (s; a
lost heartbeat is seen 150-250 ms after the last one) and its specs, given the emulator
time at which they start."""


@dataclass
class TruthLog:
    """Every SYNC's (time, true |q̇| of the three links, drive states)."""

    t_s: list[float] = field(default_factory=list)
    speed_rad_s: list[tuple[float, float, float]] = field(default_factory=list)
    states: list[tuple[Cia402State, ...]] = field(default_factory=list)
    tau_nm: list[tuple[float, float]] = field(default_factory=list)
    lock: threading.Lock = field(default_factory=threading.Lock)

    def attach(self, emulator: ArmEmulator) -> None:
        """Log from now on (chained behind the recorder's /truth sink during jobs)."""

        def sink(sample: TruthSample) -> None:
            qd1, qd2, qd3 = sample.qd_rad_s
            speed = (abs(qd1), abs(qd2), abs(qd3))
            states = tuple(d.state for d in emulator.drives)
            with self.lock:
                self.t_s.append(sample.t_s)
                self.speed_rad_s.append(speed)
                self.states.append(states)
                self.tau_nm.append((sample.tau_nm[0], sample.tau_nm[1]))

        with emulator.lock:
            emulator.on_sync_truth = sink

    def last_t_s(self) -> float:
        with self.lock:
            return self.t_s[-1] if self.t_s else -1.0

    def released_s(self, after_s: float) -> float:
        """The first SYNC after ``after_s`` at which no drive is in operation enabled."""
        with self.lock:
            for t, states in zip(self.t_s, self.states, strict=True):
                if t >= after_s and Cia402State.OPERATION_ENABLED not in states:
                    return t
        raise AssertionError("the drives were never all out of operation enabled")

    def moving(self, from_s: float, to_s: float) -> list[tuple[float, tuple[float, ...]]]:
        """(t, speeds) of every SYNC in [from_s, to_s] at which some link was not at rest."""
        with self.lock:
            return [
                (t, tuple(round(v, 4) for v in speeds))
                for t, speeds in zip(self.t_s, self.speed_rad_s, strict=True)
                if from_s <= t <= to_s and max(speeds) >= REST_RAD_S
            ]

    def torque_from_s(self, after_s: float) -> float | None:
        """The first SYNC after ``after_s`` with torque on joints 1-2 (the run's start)."""
        with self.lock:
            for t, tau in zip(self.t_s, self.tau_nm, strict=True):
                if t >= after_s and tau != (0.0, 0.0):
                    return t
        return None

    def last_torque_s(self, after_s: float) -> float:
        """The last SYNC after ``after_s`` with torque on joints 1-2 (a job's end)."""
        with self.lock:
            return max(
                t
                for t, tau in zip(self.t_s, self.tau_nm, strict=True)
                if t >= after_s and tau != (0.0, 0.0)
            )

    def enabled_again_s(self, after_s: float) -> float | None:
        """The first SYNC after ``after_s`` at which every drive is in operation enabled."""
        with self.lock:
            for t, states in zip(self.t_s, self.states, strict=True):
                if t >= after_s and all(s is Cia402State.OPERATION_ENABLED for s in states):
                    return t
        return None

    def settled_s(self, released_s: float, to_s: float) -> float:
        """Seconds from ``released_s`` to the last SYNC (up to ``to_s``) not at rest."""
        late = self.moving(released_s, to_s)
        return (late[-1][0] - released_s) if late else 0.0


def _emulator(h: Harness) -> ArmEmulator:
    emulator = h.sessions[-1].emulator
    assert emulator is not None
    return emulator


def _in_phase(h: Harness, phase: str) -> bool:
    current = client.status(h.socket)["current_job"]
    return (
        isinstance(current, dict)
        and current.get("phase") == phase
        and isinstance(current.get("tick"), int)
        and int(current["tick"]) > 0
    )


def _recoveries(h: Harness) -> int:
    count = client.status(h.socket)["recoveries"]
    assert isinstance(count, int)
    return count


def _idle_again(h: Harness, recoveries_before: int) -> bool:
    status = client.status(h.socket)
    return status["state"] == "idle" and _recoveries(h) > recoveries_before


def _run_starts_in_s(h: Harness) -> float:
    """Emulated seconds from now to the running job's run phase (seen in its spin-up)."""
    current = client.status(h.socket)["current_job"]
    assert isinstance(current, dict)
    tick = current["tick"]
    assert isinstance(tick, int)
    return SPIN_UP_S - tick * h.service.site.tick.period_s


@dataclass
class StepRun:
    """The 1 rad step submitted to a running service whose emulator's truth is logged."""

    h: Harness
    emulator: ArmEmulator
    truth: TruthLog
    submitted_s: float
    """Emulator time just before the submission."""
    job_id: str


@contextmanager
def _step_submitted(tmp_path: Path, duration_s: float) -> Iterator[StepRun]:
    """A service on the embedded site, its truth logged, the 1 rad step submitted."""
    with running_service(tmp_path) as h:
        emulator = _emulator(h)
        truth = TruthLog()
        truth.attach(emulator)
        with emulator.lock:
            submitted_s = emulator.now_s
        step = write_job(tmp_path, "step", duration_s, q_target=("-pi/2 + 1", "1"))
        yield StepRun(h, emulator, truth, submitted_s, h.submit_job(step))


def _stop_or_fault(
    tmp_path: Path, act: Callable[[Harness, ArmEmulator], None], phase: str = "run"
) -> None:
    """Run the step, ``act`` once it is seen in ``phase``, then check rest and the next
    job."""
    with _step_submitted(tmp_path, 1.0) as run_:
        h, emulator, truth, submitted_s = run_.h, run_.emulator, run_.truth, run_.submitted_s
        job_id = run_.job_id
        wait_for(lambda: _in_phase(h, phase), 60.0, f"the step's {phase} phase")
        recoveries = _recoveries(h)
        with emulator.lock:
            acted_s = emulator.now_s
        act(h, emulator)
        record = h.wait_job_done(job_id, timeout_s=60.0)
        assert record["state"] in ("faulted", "stopped"), record
        wait_for(lambda: _idle_again(h, recoveries), 60.0, "the drives recovered, idle")
        with emulator.lock:
            enabled_s = emulator.now_s
        emulator.faults.clear()
        _assert_at_rest_then_next_job(
            h, tmp_path, truth, truth.released_s(acted_s), enabled_s, submitted_s
        )


def _assert_at_rest_then_next_job(
    h: Harness,
    tmp_path: Path,
    truth: TruthLog,
    released: float,
    enabled_s: float,
    submitted_s: float,
) -> None:
    """Every link at rest from 2 s after ``released`` until 1 s after the later of that
    and ``enabled_s`` (when the drives were seen enabled again); then a next job
    completes."""
    # watched at least 1 s past the 2 s, and 1 s past the drives' enable
    end = max(enabled_s, released + REST_WITHIN_S) + HOLD_AFTER_ENABLE_S
    wait_for(lambda: truth.last_t_s() >= end, 60.0, "idle SYNCs")
    moving = truth.moving(released + REST_WITHIN_S, end)
    run_s = truth.torque_from_s(submitted_s)
    assert not moving, (
        f"not at rest 2 s after the release at t = {released:.3f} s "
        f"(torque on from t = {run_s}): "
        f"{len(moving)} SYNCs up to t = {end:.3f} s with a link at >= {REST_RAD_S} rad/s, "
        f"the first {moving[:2]}, the largest {max(max(v) for _, v in moving):.3f} rad/s; "
        f"at rest {truth.settled_s(released, end):.3f} s after the release"
    )
    assert enabled_s > released  # the drives were enabled again (recovered) meanwhile
    again = client.submit(h.socket, write_job(tmp_path, "next", 0.3))
    after = h.wait_job_done(str(again["job"]["id"]), timeout_s=60.0)  # type: ignore[index]
    assert after["state"] == "completed", after


@pytest.mark.parametrize("kind", list(FAULTS))
def test_after_each_fault_the_arm_is_at_rest_within_2_s_and_the_next_job_runs(
    kind: str, tmp_path: Path
) -> None:
    detection_s, specs = FAULTS[kind]

    def inject(h: Harness, emulator: ArmEmulator) -> None:
        lead_s = _run_starts_in_s(h)
        with emulator.lock:
            start = emulator.now_s + lead_s + RELEASE_AT_S - detection_s
        for spec in specs(start):
            emulator.faults.add(spec)

    _stop_or_fault(tmp_path, inject, "spin_up")


def test_after_a_normal_end_the_arm_is_braked_to_rest_and_the_next_job_runs(
    tmp_path: Path,
) -> None:
    """The step run to its end: the drives are disabled once the torque is ramped off at
    the rest posture (servo off, as at a controlled stop's end), so that the dynamic
    brakes take out what motion the controller left; the daemon enables them again once
    the arm is at rest, without a recovery. Before, they stayed enabled at zero torque,
    and joint 2 swung on at 0.11 rad/s, undamped, 5 s after the end."""
    with _step_submitted(tmp_path, 1.5) as run_:
        h, truth, submitted_s = run_.h, run_.truth, run_.submitted_s
        record = h.wait_job_done(run_.job_id, timeout_s=60.0)
        assert record["state"] == "completed", record
        ended_s = truth.last_torque_s(submitted_s)
        released = truth.released_s(ended_s)
        assert released - ended_s < 0.1, (ended_s, released)  # disabled once the torque is off
        wait_for(
            lambda: truth.enabled_again_s(released) is not None, 60.0, "the drives enabled again"
        )
        enabled_s = truth.enabled_again_s(released)
        assert enabled_s is not None
        wait_for(lambda: client.status(h.socket)["state"] == "idle", 10.0, "idle")
        assert _recoveries(h) == 0  # no fault, nothing to recover
        _assert_at_rest_then_next_job(h, tmp_path, truth, released, enabled_s, submitted_s)


def test_a_job_submitted_while_the_arm_comes_to_rest_starts_at_once(tmp_path: Path) -> None:
    """After a normal end the daemon waits for rest before it enables the drives; a job
    submitted meanwhile ends that wait and starts within issue 11's 0.5 s (item 5), its
    start enabling the drives."""
    with running_service(tmp_path) as h:
        first = h.submit_job(write_job(tmp_path, "first", 0.3, q_target=("-pi/2 + 1", "1")))
        wait_for(
            lambda: "coming to rest" in str(client.status(h.socket)["reason"]),
            60.0,
            "the daemon waiting for rest after the first job",
        )
        second = h.submit_job(write_job(tmp_path, "second", 0.3))
        done = h.wait_job_done(second, timeout_s=60.0)
        assert done["state"] == "completed", done
        started, submitted = done["started_epoch_s"], done["submitted_epoch_s"]
        assert isinstance(started, float)
        assert isinstance(submitted, float)
        assert 0.0 <= started - submitted < 0.5, f"started {started - submitted:.3f} s late"
        assert h.job(first)["state"] == "completed"
        assert _recoveries(h) == 0


@pytest.mark.parametrize("now", [False, True], ids=["controlled", "now"])
def test_after_either_stop_the_arm_is_at_rest_within_2_s_and_the_next_job_runs(
    now: bool, tmp_path: Path
) -> None:
    def stop(h: Harness, _emulator: ArmEmulator) -> None:
        client.stop(h.socket, now=now)

    _stop_or_fault(tmp_path, stop)


# --------------------------------------------------------------------------------------
# from the raised posture (tests/rest_harness: the master, the tick loop and the recovery)
# --------------------------------------------------------------------------------------

RAISED_FALL_S = 2.6
"""Bound on the time to rest of the arm released at rest 1 rad up with its power stages
off (a stop now, every fault): braked by its motors' windings alone it takes 2.46 s
(docs/MODEL.md §12), so issue 11's 2 s is missed there; the bound catches a brake that
weakens or a drive that lets the arm swing on."""
RAISED_CASES = [name for name in CASES if name.endswith("_raised")]


@pytest.fixture(scope="module")
def raised_rig(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Rig]:
    """One rig for the raised cases: each ends with the drives recovered and enabled."""
    with rig("virtual", tmp_path_factory.mktemp("raised")) as arm:
        yield arm


@pytest.mark.parametrize("case", RAISED_CASES)
def test_from_the_raised_posture_the_arm_comes_to_rest_and_the_next_job_runs(
    case: str, raised_rig: Rig
) -> None:
    """Stopped or faulted 1.0 s into the step, the arm held at its target 1 rad up: a
    controlled stop brings it down under control (at rest within 2 s); a stop now or a
    fault drops it, braked, within :data:`RAISED_FALL_S`. Then the drives are enabled at
    rest and the next job completes."""
    arm = raised_rig
    figures = measure(arm, CASES[case])
    controlled = case.startswith("stop_controlled")
    bound = REST_WITHIN_S if controlled else RAISED_FALL_S
    assert figures.settle_s <= bound, figures
    if not controlled:
        assert figures.settle_s > REST_WITHIN_S, figures  # the miss, as documented
    assert figures.peak_arm_rad_s > REST_RAD_S, figures  # released in motion or falling
    assert figures.waited_s is not None, figures
    assert figures.after_enable_rad_s < REST_RAD_S, figures
    again = run(arm, step_job(arm.site, 0.2, name="after_raised"))
    assert again.outcome.status is JobStatus.COMPLETED, again.outcome


# --------------------------------------------------------------------------------------
# the spin drive's quick stop and fault reaction (the master's and the emulator's part)
# --------------------------------------------------------------------------------------

SPIN_DECEL_S = 2.0 * math.pi * 10.0 / (2.0 * math.pi * QUICK_STOP_DECEL_REV_S2)
"""10 rev/s to rest at the quick stop deceleration 0x6085 (0.2 s)."""


def _spin_log(result: FaultRun, from_index: int) -> list[tuple[int, float, Cia402State]]:
    return [(r.index, r.qd_rad_s[2], r.states[2]) for r in result.log if r.index >= from_index]


def _assert_spin_ramps_down(
    spin: list[tuple[int, float, Cia402State]], stopping: Cia402State, period_s: float
) -> None:
    """Link 3 decelerates in ``stopping`` at 0x6085 (about SPIN_DECEL_S), and the drive
    leaves that state only once link 3 is slower than SPIN_STOPPED_RAD_S."""
    first = next(i for i, (_, _, state) in enumerate(spin) if state is stopping)
    assert abs(spin[first][1]) > 50.0  # it was spinning when the stop began
    leave = next(i for i in range(first, len(spin)) if spin[i][2] is not stopping)
    assert abs(spin[leave - 1][1]) < SPIN_STOPPED_RAD_S + 1.0, spin[leave - 1]
    ramp_s = (spin[leave][0] - spin[first][0]) * period_s
    assert ramp_s == pytest.approx(SPIN_DECEL_S, abs=0.08), ramp_s
    half = first + round(0.5 * SPIN_DECEL_S / period_s)
    assert 15.0 < abs(spin[half][1]) < 50.0, spin[half]  # a ramp, not a step or a coast


def test_stop_now_lets_the_spin_drive_complete_its_quick_stop_ramp(tmp_path: Path) -> None:
    """The master's disable waits for the spin drive's quick stop (0x605A = 2) instead of
    cutting it short (link 3 coasted at 15 rad/s after a stop now before)."""
    with rig("virtual", tmp_path) as arm:
        result = stopped_step(arm, StopKind.NOW, 0.1)
        spin = _spin_log(result, result.s0)
        _assert_spin_ramps_down(spin, Cia402State.QUICK_STOP_ACTIVE, arm.period_s)
        assert result.final_states[2] is Cia402State.SWITCH_ON_DISABLED
        assert abs(spin[-1][1]) < 1.0


def test_a_fault_of_the_spin_drive_decelerates_link_3_before_the_fault_state(
    tmp_path: Path,
) -> None:
    """The spin drive's own fault: its fault reaction decelerates link 3 on the quick stop
    ramp, then it enters Fault."""
    with rig("virtual", tmp_path) as arm:
        result = run(arm, step_job(arm.site), [(600, lambda t: DriveFaultAt(3, t, 0x5441))])
        assert result.outcome.status.value == "faulted"
        spin = _spin_log(result, result.s0)
        _assert_spin_ramps_down(spin, Cia402State.FAULT_REACTION_ACTIVE, arm.period_s)
        assert result.final_states[2] is Cia402State.FAULT


def test_enabling_a_drive_in_fault_says_so_without_a_method_hint(tmp_path: Path) -> None:
    """What an operator reads when a drive is still in fault (issue 11, item 2: no class
    names or method hints): it said "call fault_reset() first"."""
    with rig("virtual", tmp_path) as arm:
        result = run(arm, step_job(arm.site), [(600, lambda t: DriveFaultAt(2, t, 0x2310))])
        assert result.final_states[1] is Cia402State.FAULT
        with pytest.raises(DriveFault) as info:
            arm.sess.drives.protocol.enable()
        text = str(info.value)
        assert text.startswith("node 2 (joint2) is in fault (statusword 0x"), text
        assert "cannot be enabled before its fault is reset" in text
        assert "()" not in text
        assert "fault_reset" not in text
