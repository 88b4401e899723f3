"""The stops and faults of issue 11's rest target, run through the daemon's master and tick
loop with the fault harness, and measured in the emulator's truth (shared by
tests/test_rest_after_stop.py and bench/rest_after_stop.py).

The fault tests' job (a 1 rad step of both joints, nominal controller, no observer) on the
embedded site in lockstep: stopped 0.1 s into the step (``smdob stop``, ``smdob stop
--now``), or faulted by an injection placed so that it is detected 0.1 s into the step, or
(``*_raised``) either, with the arm held at the step's target, 1 rad up, 1.0 s into it; and
(``normal_end``) a 1.5 s step run to its end. Then what the service does
(:mod:`daemon.recovery`: wait for rest over the SYNCs sent, fault reset, enable) and 1 s
more of idle exchanges with the drives enabled at zero torque.

*Released*: the first SYNC after the stop or fault at which no drive is in operation
enabled (for a controlled stop and a normal end: its end, when the torque is off and the
drives are disabled). *At rest*: every link's true |q̇| (the emulator's, per SYNC) below
:data:`daemon.recovery.REST_SPEED_RAD_S`.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass

from fault_harness import FaultAt, FaultRun, Rig, run, step_job, stopped_step

from daemon.recovery import REST_SPEED_RAD_S, reset_and_enable, wait_for_rest
from daemon.stop_request import StopKind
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

RUN_TICK = 500
"""Job tick of t = 0 (after the 0.5 s spin-up; the step needs no approach)."""
AT_TICK = RUN_TICK + 100
"""0.1 s into the step."""
HOLD_AFTER_ENABLE_S = 1.0

Case = Callable[[Rig], FaultRun]


def _fault(faults: Sequence[FaultAt], duration_s: float = 0.5) -> Case:
    return lambda arm: run(arm, step_job(arm.site, duration_s), faults)


def _emcy(node: int) -> Callable[[int], list[FaultAt]]:
    return lambda tick: [(tick, lambda t: DriveFaultAt(node, t, 0x2310))]


def _statusword_fault(tick: int) -> list[FaultAt]:
    return [
        (
            tick,
            lambda t: CorruptPayload(cob_tpdo1(2), b"\x08", None, Window(t, count=1), Direction.TX),
        )
    ]


def _heartbeat_lost(tick: int) -> list[FaultAt]:
    return [(tick - 200, lambda t: StopHeartbeat(2, Window(t, t + 0.5)))]  # seen 150-250 ms on


def _feedback_timeout(tick: int) -> list[FaultAt]:
    return [(tick, lambda t: DropFrames(cob_tpdo1(1), Window(t, t + 0.05), Direction.TX))]


def _bus_off(nodes: tuple[int, ...], window_s: float) -> Callable[[int], list[FaultAt]]:
    def faults(tick: int) -> list[FaultAt]:
        return [(tick, _bus_off_spec(n, window_s)) for n in nodes]

    return faults


def _bus_off_spec(node: int, window_s: float) -> Callable[[float], BusOff]:
    return lambda t: BusOff(node, Window(t, t + window_s))


FAULTS: dict[str, Callable[[int], list[FaultAt]]] = {
    "emcy_joint2": _emcy(2),
    "emcy_spin_drive": _emcy(3),
    "statusword_fault": _statusword_fault,
    "heartbeat_lost": _heartbeat_lost,
    "feedback_timeout": _feedback_timeout,
    "bus_off_one_node": _bus_off((1,), 0.1),
    "bus_off_all_nodes": _bus_off((1, 2, 3), 0.06),
}
"""The injected faults of tests/test_rest_after_stop.py, given the job tick at which each
is to be detected."""


def make_cases(raised_at_s: float = 1.0) -> dict[str, Case]:
    """Every case by name: released 0.1 s into the step, at the normal end of a 1.5 s step
    (the drives disabled once the torque is ramped off at the rest posture), or
    (``*_raised``) ``raised_at_s`` into it, the arm held at the step's target (1.0 s: it
    has settled there; link 3 turns once per 0.1 s, so 1.00-1.09 s release it at every
    phase)."""
    raised_tick = RUN_TICK + round(raised_at_s * 1000.0)  # the embedded site's 1 kHz
    return {
        "stop_controlled": lambda arm: stopped_step(arm, StopKind.CONTROLLED, 0.1),
        "stop_now": lambda arm: stopped_step(arm, StopKind.NOW, 0.1),
        **{name: _fault(faults(AT_TICK)) for name, faults in FAULTS.items()},
        "normal_end": _fault([], 1.5),
        "stop_controlled_raised": lambda arm: stopped_step(arm, StopKind.CONTROLLED, raised_at_s),
        "stop_now_raised": lambda arm: stopped_step(arm, StopKind.NOW, raised_at_s),
        **{f"{name}_raised": _fault(faults(raised_tick), 1.5) for name, faults in FAULTS.items()},
    }


CASES: dict[str, Case] = make_cases()
"""The cases of :func:`make_cases` with the raised ones released 1.0 s into the step."""


def _idle_for(arm: Rig) -> Callable[[float], None]:
    proto = arm.sess.drives.protocol

    def idle_for(seconds: float) -> None:
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            proto.service_idle(time.monotonic())
            time.sleep(arm.period_s / 2)
            if proto.events_pending:
                proto.poll_events()

    return idle_for


@dataclass(frozen=True)
class RestFigures:
    """One run of a case, in the drives' (emulated) time."""

    settle_s: float
    """From the release to the last SYNC at which some link moved at REST_SPEED_RAD_S or
    more (0: at rest from the release on)."""
    peak_arm_rad_s: float
    """The largest |q̇1|, |q̇2| from the release on, before the drives were enabled (link 3
    left out: it is still spinning down at the release of a stop now or a fault)."""
    waited_s: float | None
    """The wait for rest before the drives were enabled again (None: it timed out)."""
    after_enable_rad_s: float
    """The largest |q̇| of any link in the second after the drives were enabled."""


def measure(arm: Rig, case: Case) -> RestFigures:
    """Run ``case`` once, then what the service does (wait for rest, fault reset, enable)
    and 1 s of idle exchanges; the figures from the emulator's truth."""
    result = case(arm)
    proto = arm.sess.drives.protocol
    idle_for = _idle_for(arm)
    arm.control.clear_faults()
    waited = wait_for_rest(proto, range(proto.n_joints), idle_for, period_s=arm.period_s)
    reset_and_enable(proto, idle_for)
    enabled = arm.control.sync_count()
    n = round(HOLD_AFTER_ENABLE_S / arm.period_s)
    while arm.control.sync_count() < enabled + n:
        idle_for(0.05)
    log = arm.control.log(result.s0)
    released = next(r.index for r in log if Cia402State.OPERATION_ENABLED not in r.states)
    last_moving = released
    peak = 0.0
    after_enable = 0.0
    for r in log:
        speed = max(abs(v) for v in r.qd_rad_s)
        if released <= r.index < enabled:
            peak = max(peak, abs(r.qd_rad_s[0]), abs(r.qd_rad_s[1]))
        if r.index >= released and speed >= REST_SPEED_RAD_S:
            last_moving = r.index + 1
        if enabled <= r.index < enabled + n:
            after_enable = max(after_enable, speed)
    settle_s = (last_moving - released) * arm.period_s
    return RestFigures(settle_s, peak, waited, after_enable)
