"""Bringing the drives back after a fault, a stop now or a controlled stop, before the next job.

After a fault (or ``smdob stop --now``) the drives are quick-stopped and disabled; after a
controlled stop, and after a job's normal end, they are disabled once the arm is back at
rest under control and the torque is ramped off. Disabled, the joints are
braked by the motors' dynamic brakes (docs/MODEL.md §12), and the spin link, stopped on
its drive's quick stop ramp, by its own. Before the next job the daemon
(:mod:`daemon.service`):

1. waits for rest (:func:`wait_for_rest`): every joint (the spin link's too), measured
   through the idle exchanges, slower than :data:`ENABLE_SPEED_RAD_S` in every window of
   :data:`REST_SAMPLE_S` for :data:`REST_HOLD_S`, at most :data:`REST_WAIT_S`. Enabling a
   drive at zero torque takes its dynamic brake away, and a hanging arm enabled at zero
   torque is undamped: whatever motion is left when the drives are enabled stays. So the
   drives are enabled only once the arm is well below the rest target
   (:data:`REST_SPEED_RAD_S`);
2. resets the faults and enables the drives (:func:`reset_and_enable`), up to
   :data:`RECOVERY_ATTEMPTS` times, waiting :data:`RECOVERY_BACKOFF_S` between attempts
   while the drives stay supervised.

After a normal end there is no fault to reset: the daemon waits for rest the same way and
enables the drives, but gives the wait up as soon as a job is queued (``give_up``): that
job's start enables them (:class:`daemon.tick_loop.TickLoop`), so that it starts at once.

``idle_for(seconds)`` is the caller's supervision (``service_idle`` for that long). A
speed is differenced over the SYNCs the master sent in the window (``syncs_sent`` times
the period, when the protocol counts them), not over the wall clock: in lockstep the
drives' time moves only with SYNCs, and a loaded machine sends fewer of them per second
than the wall clock suggests, which would make the arm look slower than it is. The
messages are for operators: what failed and what was tried, no class names. Blocking;
not for the tick.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Sequence
from typing import Final

from drivers.base import DriveProtocol, DriveState
from hilcore.errors import DaemonError, SmdobError

REST_SPEED_RAD_S: Final = 0.05
"""A joint slower than this is at rest: the target after a stop or a fault (issue 11),
reached within 2 s (docs/BENCHMARKS.md, "After a stop")."""
ENABLE_SPEED_RAD_S: Final = 0.01
"""The drives are enabled again only once every joint is slower than this: the motion
left then stays (no damping at zero torque), five times below :data:`REST_SPEED_RAD_S`."""
REST_SAMPLE_S: Final = 0.1
"""The window over which a joint's speed is measured while waiting for rest (one encoder
count of 65 536 per revolution is 0.001 rad/s over it)."""
REST_HOLD_S: Final = 0.5
"""How long every window must stay below :data:`ENABLE_SPEED_RAD_S`: longer than half a
swing of the hanging arm (about 0.8 s), so that a turning point is not taken for rest."""
REST_WAIT_S: Final = 6.0
"""Longest wait for rest; then the faults are reset anyway, and the daemon logs that the
arm still moved."""
RECOVERY_ATTEMPTS: Final = 3
RECOVERY_BACKOFF_S: Final = (0.2, 0.5)
"""Wait before the second and the third attempt of fault reset and enable."""


class RecoveryFailed(DaemonError):
    """Fault reset and enable did not bring every drive to operation enabled."""


def _syncs_sent(protocol: DriveProtocol) -> int | None:
    """The protocol's count of SYNCs sent, if it keeps one (the CiA 402 master does)."""
    count = getattr(protocol, "syncs_sent", None)
    return count if isinstance(count, int) else None


def _window(
    protocol: DriveProtocol,
    joint_indices: Sequence[int],
    idle_for: Callable[[float], None],
    window_s: float,
    period_s: float | None,
) -> tuple[list[float], float]:
    """The joints' speeds (rad/s) over one window of idle exchanges, and the window's
    length (s) they were differenced over (see :func:`joint_speeds_rad_s`)."""
    q0 = [protocol.positions_rad[i] for i in joint_indices]
    s0 = _syncs_sent(protocol)
    t0 = time.monotonic()
    idle_for(window_s)
    dt = time.monotonic() - t0
    s1 = _syncs_sent(protocol)
    if period_s is not None and s0 is not None and s1 is not None and s1 > s0:
        dt = (s1 - s0) * period_s
    dt = max(dt, 1e-6)
    speeds = [
        abs(protocol.positions_rad[i] - q) / dt for i, q in zip(joint_indices, q0, strict=True)
    ]
    return speeds, dt


def joint_speeds_rad_s(
    protocol: DriveProtocol,
    joint_indices: Sequence[int],
    idle_for: Callable[[float], None],
    window_s: float = REST_SAMPLE_S,
    period_s: float | None = None,
) -> list[float]:
    """The joints' speeds (rad/s), differenced over ``window_s`` of idle exchanges: over
    the SYNCs sent meanwhile times ``period_s`` when both are known, else over the wall
    clock's time."""
    return _window(protocol, joint_indices, idle_for, window_s, period_s)[0]


def wait_for_rest(
    protocol: DriveProtocol,
    joint_indices: Sequence[int],
    idle_for: Callable[[float], None],
    *,
    timeout_s: float = REST_WAIT_S,
    speed_rad_s: float = ENABLE_SPEED_RAD_S,
    hold_s: float = REST_HOLD_S,
    period_s: float | None = None,
    give_up: Callable[[], bool] | None = None,
) -> float | None:
    """Supervise until every joint of ``joint_indices`` has been slower than
    ``speed_rad_s`` in every window for ``hold_s``; returns the seconds waited, or None if
    the arm still moved after ``timeout_s`` or ``give_up()`` (asked before every window)
    turned true. All three are of the drives' time (see :func:`joint_speeds_rad_s`;
    ``period_s`` is the SYNC period): in lockstep on a loaded machine the wall clock runs
    ahead of it."""
    waited = 0.0
    still_s = 0.0
    while give_up is None or not give_up():
        speeds, dt = _window(protocol, joint_indices, idle_for, REST_SAMPLE_S, period_s)
        still_s = still_s + dt if max(speeds) < speed_rad_s else 0.0
        waited += dt
        if still_s >= hold_s - 1e-9:
            return waited
        if waited >= timeout_s:
            return None
    return None


def reset_and_enable(
    protocol: DriveProtocol,
    idle_for: Callable[[float], None],
    *,
    attempts: int = RECOVERY_ATTEMPTS,
    backoff_s: Sequence[float] = RECOVERY_BACKOFF_S,
) -> int:
    """Fault reset, then enable, until every drive is enabled; returns the attempts taken.

    Raises :class:`RecoveryFailed` naming what each attempt left behind.
    """
    failures: list[str] = []
    for attempt in range(attempts):
        if attempt:
            idle_for(backoff_s[min(attempt - 1, len(backoff_s) - 1)])
        try:
            protocol.fault_reset()
            protocol.enable()
        except (SmdobError, OSError) as exc:
            failures.append(f"attempt {attempt + 1}: {exc}")
            continue
        states = protocol.states
        if all(s is DriveState.ENABLED for s in states):
            return attempt + 1
        failures.append(
            f"attempt {attempt + 1}: drive states after enable: "
            + ", ".join(s.value for s in states)
        )
    raise RecoveryFailed(
        f"the drives could not be recovered after {attempts} fault resets: " + "; ".join(failures)
    )
