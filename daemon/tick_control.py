"""The estimate-and-update stage of a tick: joint positions, link 3's speed, the control step.

Fresh feedback is used joint by joint. A joint whose feedback is missing (within the
feedback-timeout budget) is extrapolated from its last position with the held velocity,
for the controller only: the velocity filter is told the sample is missing and
differences the next measured sample against the last measured one
(:mod:`smdob.velocity_filter`). A sample of the previous SYNC that arrived after that tick
gave up on it (``feedback_late``) is used at its own sampling instant, dt ago, and
extrapolated over dt for the controller (:class:`JointFeedback`). Link 3's speed is
differenced over measured samples only (:class:`SpinSpeed`).

Then, by phase (:class:`~daemon.tick_phases.JobPhases`): in spin-up only the velocity filter
runs (zero torque); at the first tick after it whose feedback is complete (never from an
extrapolated position) every state is re-initialised from the measurement
(:meth:`smdob.control_step.ControlStep.reset`) and torque starts; from then on
:meth:`~smdob.control_step.ControlStep.update` (eq. (4), the observer, the limits).

The protocol's joint indices come from the site: the controller's joints 1–2 are the site's
torque drives of joints 0 and 1, and the spinning link is its velocity drive. A tick with
complete feedback takes the short path (no call per joint). Built before the job; every
``update``/``run`` is tick-safe.
"""

from __future__ import annotations

import time

from daemon.tick_outcome import StageStatus
from daemon.tick_phases import JobPhases, Phase
from daemon.tick_state import TickState
from drivers.base import DriveProtocol
from smdob.control_step import ControlStep

_OK = StageStatus.OK
_DEGRADED = StageStatus.DEGRADED
_APPROACH = Phase.APPROACH


class JointFeedback:
    """A torque joint's position for a tick whose feedback is not complete."""

    __slots__ = ("_late", "_positions", "_received", "fresh", "index", "lag_s")

    def __init__(self, protocol: DriveProtocol, index: int) -> None:
        self.index = index
        """The joint's index in the protocol's lists (its drive's ``joint_index``)."""
        self._positions = protocol.positions_rad
        self._received = protocol.feedback_received
        self._late = protocol.feedback_late
        self.fresh = True
        """Whether the position is a measurement (now or, with ``lag_s`` > 0, dt ago)."""
        self.lag_s = 0.0
        """How long ago the measurement behind the position was taken (s)."""

    def update(self, q_prev_rad: float, dt_s: float, v_held_rad_s: float) -> float:
        """The tick's position: measured, late and extrapolated over ``dt_s``, or
        extrapolated from ``q_prev_rad`` with the held velocity. Tick-safe."""
        i = self.index
        self.lag_s = 0.0
        if self._received[i]:
            self.fresh = True
            return self._positions[i]
        if self._late[i]:
            self.fresh = True
            self.lag_s = dt_s
            return self._positions[i] + v_held_rad_s * dt_s
        self.fresh = False
        return q_prev_rad + v_held_rad_s * dt_s


class SpinSpeed:
    """The measured speed of the spinning link (rad/s), differenced over measured samples."""

    __slots__ = ("_late", "_positions", "_received", "index", "q_prev_rad", "t_prev_s")

    def __init__(self, protocol: DriveProtocol, index: int, t_prev_s: float) -> None:
        self.index = index
        self._positions = protocol.positions_rad
        self._received = protocol.feedback_received
        self._late = protocol.feedback_late
        self.q_prev_rad = protocol.positions_rad[index]
        """The last measured position (rad) and its job time (s)."""
        self.t_prev_s = t_prev_s

    def speed(self, speed_rad_s: float, t_s: float) -> float:
        """The speed from the sample measured at job time ``t_s`` (``speed_rad_s``, the
        previous estimate, if no time has passed since the last one). Tick-safe."""
        dt = t_s - self.t_prev_s
        if dt > 0.0:
            q = self._positions[self.index]
            speed_rad_s = (q - self.q_prev_rad) / dt
            self.q_prev_rad = q
            self.t_prev_s = t_s
        return speed_rad_s

    def update(self, speed_rad_s: float, t_job_s: float, dt_s: float) -> float:
        """For a tick whose feedback is not complete: difference this tick's sample, or the
        late one of dt ago, or keep ``speed_rad_s``. Tick-safe."""
        i = self.index
        if self._received[i]:
            return self.speed(speed_rad_s, t_job_s)
        if self._late[i]:
            return self.speed(speed_rad_s, t_job_s - dt_s)
        return speed_rad_s


class ControlStage:
    """Estimate the joints' state, then run the phase's control update."""

    __slots__ = (
        "_i1",
        "_i2",
        "_period",
        "_phases",
        "_positions",
        "_realtime",
        "_t_first",
        "joint1",
        "joint2",
        "spin",
        "step",
    )

    def __init__(
        self,
        step: ControlStep,
        phases: JobPhases,
        joint1: JointFeedback,
        joint2: JointFeedback,
        spin: SpinSpeed,
        *,
        period_s: float,
        t_first_s: float,
        realtime: bool,
        protocol: DriveProtocol,
    ) -> None:
        self.step = step
        self._phases = phases
        self.joint1 = joint1
        self.joint2 = joint2
        self.spin = spin
        self._i1 = joint1.index
        self._i2 = joint2.index
        self._positions = protocol.positions_rad
        self._period = period_s
        self._t_first = t_first_s
        self._realtime = realtime

    def run(self, state: TickState) -> StageStatus:
        """Job time, positions, speed, then the filter (spin-up) or the control step.

        Leaves this tick's positions in ``state.q1, q2``, link 3's speed in
        ``state.spin_rad_s`` and the unscaled command in ``state.u1, u2``. Tick-safe.
        """
        state.t_update_s = time.perf_counter()
        period = self._period
        t_job = self._t_first + (state.t_sync_s if self._realtime else state.k * period)
        dt = t_job - state.t_job_s
        if dt <= 0.0:
            dt = period
        state.t_job_s = t_job
        state.dt_s = dt
        step = self.step
        flt = step.filter
        if state.complete:
            positions = self._positions
            q1 = positions[self._i1]
            q2 = positions[self._i2]
            fresh1 = fresh2 = True
            lag1 = lag2 = 0.0
            state.spin_rad_s = self.spin.speed(state.spin_rad_s, t_job)
            status = _OK
        else:
            j1 = self.joint1
            j2 = self.joint2
            q1 = j1.update(state.q1, dt, flt.v1)
            q2 = j2.update(state.q2, dt, flt.v2)
            fresh1, lag1 = j1.fresh, j1.lag_s
            fresh2, lag2 = j2.fresh, j2.lag_s
            state.spin_rad_s = self.spin.update(state.spin_rad_s, t_job, dt)
            status = _DEGRADED
        state.q1 = q1
        state.q2 = q2
        phases = self._phases
        if state.k < phases.n_spin or not (phases.torque_on or state.complete):
            # Spin-up; or its end with incomplete feedback: torque starts at the first
            # tick after it whose feedback is complete, so that the control step is
            # re-initialised from a measurement, never from an extrapolation.
            flt.update(q1, q2, dt, fresh1, fresh2, lag1, lag2)
            state.u1 = state.u2 = 0.0
            return _DEGRADED
        if not phases.torque_on:
            # torque from now on: every state re-initialised from the measurement
            phases.start_torque()
            step.reset(q1, q2, flt.v1, flt.v2)
            step.update(t_job, q1, q2, period)
        else:
            step.update(t_job, q1, q2, dt, fresh1, fresh2, lag1, lag2)
            if phases.phase is _APPROACH:
                phases.at_job_time(t_job)
        state.u1 = step.u_cmd1
        state.u2 = step.u_cmd2
        return status
