"""A feedback gap in real time: the emulator stalls mid-step, then finds a backlog.

This is what the 1 kHz benchmark against an emulator in another process met on a shared
VM: the emulator's process is descheduled for tens of milliseconds while the master ticks
on. The master sees incomplete feedback (counted, within the budget) and extrapolates the
positions for the controller; the emulator then answers only the newest SYNC of its
backlog; the velocity filter differences that sample against the last measured one over
the whole gap. The job completes, and the velocity estimate after the gap stays within the
arm's true velocity (no spike from an extrapolation error, no velocity-limit fault).

Real time on the virtual bus only, for the reason given at REALTIME_BUSES in
tests/test_daemon_faults.py.
"""

from __future__ import annotations

import dataclasses
import threading
import time
from pathlib import Path

import numpy as np
from fault_harness import HookTrajectory, make_site, rig, set_trajectory

from daemon.config import SiteConfig, TickClock
from daemon.config_job import JobConfig, parse_job
from daemon.job_build import BuiltJob, build_job
from daemon.recording import Recorder
from daemon.recording_reader import read_recording
from daemon.tick_loop import JobStatus
from sim_bus.faults import StallEmulator
from smdob_hil.embedded import supervised

RATE_HZ = 200.0
STALL_S = 0.04
"""8 periods at 200 Hz: longer than the stalls the machine adds by itself."""
AT_JOB_S = 0.03
"""Early in the step's transient, where the arm accelerates hardest."""


def _small_step(site: SiteConfig) -> JobConfig:
    """A 0.3 rad step of both joints from the hanging posture (peak speeds of a few rad/s,
    well inside the drives' 20 rad/s limit even with the torque held over the stall)."""
    return parse_job(
        {
            "name": "gap_step",
            "duration_s": 0.4,
            "trajectory": {"kind": "step", "q0": ["-pi/2", 0], "q_target": ["-pi/2 + 0.3", 0.3]},
            "controller": {"k0": [10, 10], "k1": [0.02, 0.06]},
            "observer": {"kind": "none"},
        },
        "<feedback gap test>",
        site,
    )


class _StallEmulatorOnce:
    """Trajectory hook: installs the emulator stall at the first update at or after AT_JOB_S."""

    def __init__(self, add: object) -> None:
        self._add = add
        self.done = False

    def __call__(self, t_s: float) -> None:
        if not self.done and t_s >= AT_JOB_S:
            self.done = True
            add = self._add
            assert callable(add)
            add(StallEmulator(at_s=0.0, duration_s=STALL_S))  # fires at once


def test_emulator_stall_mid_step_counts_a_gap_and_no_velocity_spike(tmp_path: Path) -> None:
    site = make_site("virtual", clock=TickClock.REALTIME, rate_hz=RATE_HZ)
    site = dataclasses.replace(
        site,
        emulator={"timing": "realtime"},
        # The emulator shares this interpreter's GIL: a 20 ms RPDO watchdog (4 periods)
        # trips on the interpreter's own hiccups. The stall is not seen by the watchdog
        # anyway (the drives stall with it), so this does not hide what is tested.
        protocol=dataclasses.replace(site.protocol, rpdo_timeout_ms=200),
        overrun=dataclasses.replace(
            site.overrun,
            max_feedback_timeouts=50,
            max_misses_per_s=50,
            max_consecutive_misses=20,
        ),
    )
    with rig("virtual", tmp_path, site) as arm:
        hook = _StallEmulatorOnce(arm.control.add_fault)
        proto = arm.sess.protocol
        period = site.tick.period_s
        # The drives' RPDO watchdog runs on the wall clock here: keep them serviced while
        # the job is built and the recording opened, as smdob_hil.embedded.run_job does.
        end = time.monotonic() + 5 * period
        while time.monotonic() < end:
            proto.service_idle(time.monotonic())
            time.sleep(period / 4)
        q_now = (proto.positions_rad[0], proto.positions_rad[1])
        path = tmp_path / "gap.mcap"

        def prepare() -> tuple[BuiltJob, Recorder]:
            built = build_job(_small_step(site), site, q_now)
            set_trajectory(built, HookTrajectory(built.trajectory, hook=hook))
            return built, Recorder(path, {})

        built, recorder = supervised(proto, period, prepare)
        s0 = arm.control.sync_count()
        out = arm.sess.loop.run_job(built, threading.Event(), recorder, spin_up_s=0.1)
        log = arm.control.log(s0)
        emulator = arm.sess.emulator
        assert emulator is not None
        unanswered = emulator.stats.syncs_unanswered
        errors = arm.control.errors()
    assert hook.done
    assert out.status is JobStatus.COMPLETED, out
    assert errors == []
    gap_ticks = round(STALL_S * RATE_HZ)
    # the master saw the gap as incomplete feedback, and the emulator found a backlog
    assert out.feedback_timeouts >= gap_ticks - 4
    assert unanswered >= gap_ticks - 4
    # the estimate never exceeded the arm's true speed by more than the filter's ripple
    qd_est = np.abs(read_recording(path).ticks["qd"])
    qd_true = np.abs(np.array([r.qd_rad_s[:2] for r in log]))
    for joint in (0, 1):
        peak_true = float(qd_true[:, joint].max())
        assert peak_true > 0.5  # the step moved the joint
        assert float(qd_est[:, joint].max()) <= 1.15 * peak_true + 0.05, joint
